"""ONNX Runtime vs torch eager: per-frame step latency (batch 1, one thread) and mask → pose frames per second.

    python benchmarks/bench_onnx.py --model runs/default/model.pt                 # exports to a temporary folder
    python benchmarks/bench_onnx.py --model runs/default/model.pt --onnx exports/default --frames 200
    python benchmarks/bench_onnx.py --model runs/default/model.pt --quick         # smoke run: 200 steps, 20 frames

Step latency (the tracker's per-frame work after the descriptor: dynamics, eq. 2, and the kernel correction,
eqs. 3-4), each the best of ``--repeats`` runs of ``--steps`` calls (torch: a fifth as many), the runs of all rows
interleaved (:func:`harness.measure`), wall clock and CPU time; the baseline of the ratios is
torch eager, timed in the same run:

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
first two poses, and with ``init="auto"``; frames per second including the outline sampling and the descriptor,
ONNX Runtime against torch in the same run.
"""
from __future__ import annotations

import json
import logging
import tempfile
import warnings
from pathlib import Path

import harness
import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import helper

from torchsil.deploy.onnx_export import export_onnx, export_traced_step
from torchsil.mocap.sources import load_motion
from torchsil.render.camera import Camera
from torchsil.render.dataset import SequenceSpec, build_silhouette_set
from torchsil.runtime.onnx_tracker import OnnxTracker, _BoundStep
from torchsil.runtime.outline import outline_points_array
from torchsil.tracking.model_io import load_model, read_model_file


def session_options(profile: bool = False, threads: int = 1) -> ort.SessionOptions:
    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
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
    cfg = payload.get("train_config") or {}
    motion = load_motion(cfg.get("test", "walker/turn_left1:x7"), fps=float(cfg.get("fps", 30.0)))
    size = int(cfg.get("image_size", 128))
    s = build_silhouette_set([SequenceSpec(motion, float(cfg.get("val_azimuth_deg", 0.0)))], codec,
                             camera=Camera(image_size=(size, size)), n_points=int(cfg.get("n_points", 400)),
                             use_cache=False, progress=False)
    return s.masks.numpy()[:frames], s.x[:frames].float()


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=7, quick="200 step calls per run, 2 runs, 20 pipeline frames")
    ap.add_argument("--model", type=Path, required=True, help="model.pt")
    ap.add_argument("--onnx", type=Path, help="an export of that model (default: export to a temporary folder)")
    ap.add_argument("--steps", type=int, default=3000, help="step calls per timing run")
    ap.add_argument("--frames", type=int, default=150, help="frames of the test sequence for the pipeline")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.repeats, args.frames = 200, 2, 20
    threads = harness.set_threads(args.threads[0])
    report = harness.Report("bench_onnx", args)
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    payload = read_model_file(args.model)
    tracker = load_model(args.model)
    onnx_dir = args.onnx
    if onnx_dir is None or not (onnx_dir / "meta.json").is_file():
        onnx_dir = onnx_dir or Path(tempfile.mkdtemp(prefix="torchsil_onnx_"))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            export_onnx(args.model, onnx_dir)
    trk = OnnxTracker(onnx_dir, threads=threads)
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

    eager = "torch eager Tracker.step"
    fns = {
        eager: lambda: tracker.step(*tx),
        "ORT session.run": lambda: sess.run(["x", "activity"], feeds),
        "ORT OnnxTracker.step": lambda: trk.step(x1, x2, z, e),
        "ORT IOBinding (track loop)": lambda: bound(x1, x2, z, e),
        "ORT IOBinding, traced reference graph": lambda: bound_traced(x1, x2, z, e),
        "ORT Identity graph (session cost)": lambda: ident.run(["b"], {"a": x1}),
        "ORT Identity graph, IOBinding": lambda: ident.run_with_iobinding(ident_io),
    }
    steps = {name: max(args.steps // 5, 100) if name.startswith("torch") else args.steps for name in fns}
    with torch.no_grad():
        rows = harness.measure(fns, repeats=args.repeats, number=steps, warmup=min(args.steps, 200))
    group = "step, batch 1 (µs per call; ratio: this / torch eager)"
    for name, t in rows.items():
        report.add(name, t.best * 1e6, "µs", group=group, baseline=None if name == eager else eager,
                   cpu_us=t.cpu_best * 1e6)
    prof_step = profile_us(onnx_dir / "tracker_step.onnx", feeds, ["x", "activity"], args.steps)
    prof_traced = profile_us(traced_path, feeds, ["x", "activity"], args.steps)
    pts, val, _ = outline_points_array(masks[:20], trk.config.n_points)
    prof_desc = profile_us(onnx_dir / "descriptor.onnx", {"points": pts[:1], "valid": val[:1]}, ["z"], 20)
    for name, (run, kernels, top) in (("tracker_step.onnx", prof_step), ("traced reference", prof_traced),
                                      ("descriptor.onnx", prof_desc)):
        report.note(f"profiler, {name}: model_run {run:.1f} µs, of which node kernels {kernels:.1f} µs "
                    f"({100 * kernels / run:.0f} %); top ops (µs/run): {top}")
    report.note(f"model {args.model}: m={m}, d={d}, p={p_} relevance vectors, "
                f"p_obs={trk.meta['num_relevance_observation']}; nodes: {nodes}")
    report.data.update(nodes=nodes, profile_step=prof_step, profile_traced=prof_traced, profile_descriptor=prof_desc)

    init = x_true[:2]
    with torch.no_grad():  # warm-up: first runs allocate
        tracker.track(masks[:8], init)
    trk.track(masks[:8], init.numpy())
    group = f"mask → pose, {len(masks)} frames (frames/s; ratio: ONNX / torch)"
    for name, init_ in (("given init", init), ("init='auto'", "auto")):
        with torch.no_grad():
            _, t_torch = harness.timed(tracker.track, masks, init_)
        _, t_onnx = harness.timed(trk.track, masks, init_ if isinstance(init_, str) else init_.numpy())
        report.add(f"torch track, {name}", len(masks) / t_torch, "frames/s", group=group)
        report.add(f"ONNX track, {name}", len(masks) / t_onnx, "frames/s", group=group,
                   baseline=f"torch track, {name}")
    with torch.no_grad():
        _, t_desc_torch = harness.timed(tracker.describe, masks)
    _, t_desc_onnx = harness.timed(trk.describe, masks)
    report.add("torch describe only (outline + descriptor)", len(masks) / t_desc_torch, "frames/s", group=group)
    report.add("ONNX describe only (outline + descriptor)", len(masks) / t_desc_onnx, "frames/s", group=group,
               baseline="torch describe only (outline + descriptor)")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
