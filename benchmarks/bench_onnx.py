"""ONNX Runtime vs torch eager: per-frame step latency (batch 1, one thread) and mask → pose frames per second.

    python benchmarks/bench_onnx.py --model runs/default/model.pt                 # exports to a temporary folder
    python benchmarks/bench_onnx.py --model runs/default/model.pt --onnx exports/default --frames 200

Step latency (the tracker's per-frame work after the descriptor: dynamics, eq. 2, and the kernel correction,
eqs. 3-4), each the best of ``--repeats`` runs of ``--steps`` calls (torch: a fifth as many), the runs of all rows
interleaved, wall clock and the calling thread's CPU time:

* ``torch eager``: ``Tracker.step`` under ``torch.no_grad`` with ``torch.set_num_threads(1)``;
* ``ORT session.run``: a feed dict through ``InferenceSession.run``;
* ``ORT OnnxTracker.step``: the same with the runtime's argument checks;
* ``ORT IOBinding``: preallocated, pointer-bound buffers (the loop inside ``OnnxTracker.track``), on the exported
  ``tracker_step.onnx`` (written node by node, :mod:`torchsil.deploy.step_graph`) and, in the same run, on the
  traced reference graph of the same step (:func:`torchsil.deploy.onnx_export.export_traced_step`, what
  ``tracker_step.onnx`` was before: 40 nodes, 34 after ONNX Runtime's fusions, against 18 for the default model);
* ``ORT Identity graph``: a one-node graph of the same input size, through ``run`` and through IOBinding: the
  session's fixed cost per call;
* ``ORT kernels``: the sum of the step graph's node times from ONNX Runtime's profiler (the rest is overhead;
  profiling inflates both, so only their ratio means something).

Pipeline: masks of the model's test sequence (rendered as in training) → ``track(masks, init)`` with the true
first two poses, and with ``init="auto"``; frames per second including the outline sampling and the descriptor.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import helper


def best_of(fns: dict, steps: dict, repeats: int) -> dict[str, tuple[float, float]]:
    """{name: (wall µs, thread-CPU µs) per call}: for each callable the best of ``repeats`` runs of ``steps[name]``
    calls after a warm-up, the runs interleaved (round r times every callable once) so that a change in the
    machine's load falls on all rows alike."""
    for name, fn in fns.items():
        for _ in range(min(steps[name], 200)):
            fn()
    wall = dict.fromkeys(fns, float("inf"))
    cpu = dict.fromkeys(fns, float("inf"))
    for _ in range(repeats):
        for name, fn in fns.items():
            n = steps[name]
            t0, c0 = time.perf_counter(), time.thread_time()
            for _ in range(n):
                fn()
            wall[name] = min(wall[name], (time.perf_counter() - t0) / n)
            cpu[name] = min(cpu[name], (time.thread_time() - c0) / n)
    return {name: (wall[name] * 1e6, cpu[name] * 1e6) for name in fns}


def session_options(profile: bool = False) -> ort.SessionOptions:
    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = 1, 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    if profile:
        so.enable_profiling = True
        so.profile_file_prefix = str(Path(tempfile.mkdtemp()) / "ort_profile")
    return so


def profile_us(graph: Path, feeds: dict, outputs: list[str], runs: int) -> tuple[float, float, list]:
    """ONNX Runtime's profiler: (mean model_run µs, mean sum of node kernel times µs, [(op, µs per run)] top 5).

    Profiling times every node, so both totals are inflated; their ratio says how much of a run is kernels.
    """
    import collections

    sess = ort.InferenceSession(str(graph), session_options(profile=True), providers=["CPUExecutionProvider"])
    for _ in range(runs):
        sess.run(outputs, feeds)
    events = json.loads(Path(sess.end_profiling()).read_text())
    run = [e["dur"] for e in events if e.get("name") == "model_run"][1:]  # the first run allocates
    ops = collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            ops[e["args"]["op_name"]] += e["dur"] / runs
    return float(np.mean(run)), float(sum(ops.values())), [(k, round(v, 1)) for k, v in ops.most_common(5)]


def identity_session(m: int) -> ort.InferenceSession:
    g = helper.make_graph([helper.make_node("Identity", ["a"], ["b"])], "identity",
                          [helper.make_tensor_value_info("a", onnx.TensorProto.FLOAT, [1, m])],
                          [helper.make_tensor_value_info("b", onnx.TensorProto.FLOAT, [1, m])])
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 18)])
    return ort.InferenceSession(model.SerializeToString(), session_options(), providers=["CPUExecutionProvider"])


def test_masks(payload: dict, codec, frames: int) -> tuple[np.ndarray, torch.Tensor]:
    """The model's test sequence rendered as in training (camera, image size, n_points), first ``frames``."""
    from torchsil.render.camera import Camera
    from torchsil.mocap.sources import load_motion
    from torchsil.render.dataset import SequenceSpec, build_silhouette_set

    cfg = payload.get("train_config") or {}
    motion = load_motion(cfg.get("test", "walker/turn_left1:x7"), fps=float(cfg.get("fps", 30.0)))
    size = int(cfg.get("image_size", 128))
    s = build_silhouette_set([SequenceSpec(motion, float(cfg.get("val_azimuth_deg", 0.0)))], codec,
                             camera=Camera(image_size=(size, size)), n_points=int(cfg.get("n_points", 400)),
                             use_cache=False, progress=False)
    return s.masks.numpy()[:frames], s.x[:frames].float()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="model.pt")
    p.add_argument("--onnx", type=Path, help="an export of that model (default: export to a temporary folder)")
    p.add_argument("--steps", type=int, default=3000, help="step calls per timing run")
    p.add_argument("--repeats", type=int, default=7, help="timing runs (the best is reported)")
    p.add_argument("--frames", type=int, default=150, help="frames of the test sequence for the pipeline")
    p.add_argument("--json", type=Path, help="also write the numbers here")
    args = p.parse_args(argv)

    from torchsil.deploy.onnx_export import export_onnx, export_traced_step
    from torchsil.tracking.model_io import load_model, read_model_file
    from torchsil.runtime.onnx_tracker import OnnxTracker, _BoundStep

    torch.set_num_threads(1)
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    payload = read_model_file(args.model)
    tracker = load_model(args.model)
    onnx_dir = args.onnx
    if onnx_dir is None or not (onnx_dir / "meta.json").is_file():
        onnx_dir = onnx_dir or Path(tempfile.mkdtemp(prefix="torchsil_onnx_"))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            export_onnx(args.model, onnx_dir)
    trk = OnnxTracker(onnx_dir, threads=1)
    m, d, p_ = trk.pose_dim, trk.obs_dim, trk.num_relevance

    masks, x_true = test_masks(payload, tracker.codec, args.frames)
    with torch.no_grad():
        z_all, _ = tracker.describe(masks)
    # a realistic state: two consecutive true poses and a real descriptor
    x1, x2, z = x_true[1:2].numpy(), x_true[0:1].numpy(), z_all[2:3].numpy()
    e = np.zeros(1, bool)
    feeds = {"x_prev": x1, "x_prev2": x2, "z": z, "empty": e}
    tx = [torch.from_numpy(a) for a in (x1, x2, z, e)]
    sess = trk.sessions["tracker_step"]
    bound = _BoundStep(sess, m, d, p_, trk.dtype)
    traced_path = Path(tempfile.mkdtemp(prefix="torchsil_traced_")) / "tracker_step_traced.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_traced_step(tracker, traced_path)
    traced = ort.InferenceSession(str(traced_path), session_options(), providers=["CPUExecutionProvider"])
    bound_traced = _BoundStep(traced, m, d, p_, trk.dtype)
    ident = identity_session(m)
    ident_out = np.zeros((1, m), np.float32)
    ident_io = ident.io_binding()
    ident_io.bind_input("a", "cpu", 0, x1.dtype, list(x1.shape), x1.ctypes.data)
    ident_io.bind_output("b", "cpu", 0, ident_out.dtype, list(ident_out.shape), ident_out.ctypes.data)
    nodes = {"tracker_step.onnx": len(onnx.load(str(onnx_dir / "tracker_step.onnx")).graph.node),
             "traced reference": len(onnx.load(str(traced_path)).graph.node)}

    fns = {
        "torch eager Tracker.step": lambda: tracker.step(*tx),
        "ORT session.run": lambda: sess.run(["x", "activity"], feeds),
        "ORT OnnxTracker.step": lambda: trk.step(x1, x2, z, e),
        "ORT IOBinding (track loop)": lambda: bound(x1, x2, z, e),
        "ORT IOBinding, traced reference graph": lambda: bound_traced(x1, x2, z, e),
        "ORT Identity graph (session cost)": lambda: ident.run(["b"], {"a": x1}),
        "ORT Identity graph, IOBinding": lambda: ident.run_with_iobinding(ident_io),
    }
    steps = {name: max(args.steps // 5, 100) if name.startswith("torch") else args.steps for name in fns}
    load = [os.getloadavg()[0]]
    with torch.no_grad():
        rows = best_of(fns, steps, args.repeats)
    load.append(os.getloadavg()[0])
    prof_step = profile_us(onnx_dir / "tracker_step.onnx", feeds, ["x", "activity"], args.steps)
    prof_traced = profile_us(traced_path, feeds, ["x", "activity"], args.steps)
    from torchsil.runtime.outline import outline_points_array

    pts, val, _ = outline_points_array(masks[:20], trk.config.n_points)
    prof_desc = profile_us(onnx_dir / "descriptor.onnx", {"points": pts[:1], "valid": val[:1]}, ["z"], 20)

    init = x_true[:2]
    with torch.no_grad():  # warm-up: first runs allocate
        tracker.track(masks[:8], init)
    trk.track(masks[:8], init.numpy())
    pipe = {}
    for name, init_ in (("given init", init), ("init='auto'", "auto")):
        with torch.no_grad():
            t0 = time.perf_counter()
            tracker.track(masks, init_)
            t_torch = time.perf_counter() - t0
        t0 = time.perf_counter()
        trk.track(masks, init_ if isinstance(init_, str) else init_.numpy())
        t_onnx = time.perf_counter() - t0
        pipe[name] = (len(masks) / t_torch, len(masks) / t_onnx)
    t0 = time.perf_counter()
    with torch.no_grad():
        tracker.describe(masks)
    t_desc_torch = time.perf_counter() - t0
    t0 = time.perf_counter()
    trk.describe(masks)
    t_desc_onnx = time.perf_counter() - t0

    eager = rows["torch eager Tracker.step"][0]
    print(f"model {args.model}: m={m}, d={d}, p={p_} relevance vectors, p_obs={trk.meta['num_relevance_observation']}")
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"onnxruntime {ort.__version__}, 1 thread; load average (1 min) {load[0]:.2f} before the step timings, "
          f"{load[1]:.2f} after\n")
    print("| step, batch 1 | wall µs | CPU µs | eager / this (wall) |")
    print("|---|---:|---:|---:|")
    for name, (wall, cpu) in rows.items():
        print(f"| {name} | {wall:.1f} | {cpu:.1f} | {eager / wall:.1f}× |")
    print(f"\nnodes: {nodes}")
    for name, (run, kernels, top) in (("tracker_step.onnx", prof_step), ("traced reference", prof_traced),
                                      ("descriptor.onnx", prof_desc)):
        print(f"\nprofiler, {name}: model_run {run:.1f} µs, of which node kernels {kernels:.1f} µs "
              f"({100 * kernels / run:.0f} %); top ops (µs/run): {top}")
    print(f"\n| mask → pose, {len(masks)} frames | torch frames/s | ONNX frames/s |")
    print("|---|---:|---:|")
    for name, (ft, fo) in pipe.items():
        print(f"| track, {name} | {ft:.1f} | {fo:.1f} |")
    print(f"| describe only (outline + descriptor) | {len(masks) / t_desc_torch:.1f} | {len(masks) / t_desc_onnx:.1f} |")
    if args.json:
        args.json.write_text(json.dumps({"step_us": rows, "load_average": load, "nodes": nodes,
                                         "profile_step": prof_step, "profile_traced": prof_traced,
                                         "profile_descriptor": prof_desc,
                                         "pipeline_fps": pipe,
                                         "describe_fps": [len(masks) / t_desc_torch, len(masks) / t_desc_onnx]},
                                        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
