"""ONNX export: the graphs' contract (names, shapes, dtypes, opset, metadata), meta.json, the folded step graph
against Tracker.step and against a per-kernel loop of paper eqs. 2-4, and the export's errors (library and CLI)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from torchsil import __version__
from torchsil.deploy.onnx_export import OPSET, ObservationGraph, TrackerStepGraph, codec_to_json, export_onnx
from torchsil.tracking.model_io import ModelFormatError
from torchsil.mocap.pose import PoseCodec

REPO = Path(__file__).resolve().parents[2]


def _dims(value) -> list:
    return [d.dim_param or d.dim_value for d in value.type.tensor_type.shape.dim]


def _io(model) -> tuple[dict, dict]:
    ins = {v.name: (v.type.tensor_type.elem_type, _dims(v)) for v in model.graph.input}
    outs = {v.name: (v.type.tensor_type.elem_type, _dims(v)) for v in model.graph.output}
    return ins, outs


F32, BOOL = onnx.TensorProto.FLOAT, onnx.TensorProto.BOOL


def test_graph_contract(export_dir, tracker):
    m, d = tracker.pose_dim, tracker.regressor.obs_dim
    p, p_obs = tracker.regressor.num_relevance, tracker.observation_regressor.num_relevance
    expected = {
        "tracker_step.onnx": ({"x_prev": (F32, ["batch", m]), "x_prev2": (F32, ["batch", m]),
                               "z": (F32, ["batch", d]), "empty": (BOOL, ["batch"])},
                              {"x": (F32, ["batch", m]), "activity": (F32, ["batch", p])}),
        "observation.onnx": ({"z": (F32, ["batch", d])}, {"x": (F32, ["batch", m]), "activity": (F32, ["batch", p_obs])}),
        "descriptor.onnx": ({"points": (F32, ["batch", "n_points", 2]), "valid": (BOOL, ["batch", "n_points"])},
                            {"z": (F32, ["batch", tracker.descriptor.k])}),
    }
    for name, (ins, outs) in expected.items():
        model = onnx.load(str(export_dir / name))
        onnx.checker.check_model(model, full_check=True)
        assert _io(model) == (ins, outs), name
        assert list(ins) == [v.name for v in model.graph.input]  # input order is the documented one
        assert [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")] == [OPSET]
        props = {p.key: p.value for p in model.metadata_props}
        assert props["torchsil_version"] == __version__
        assert props["model_format"] == "torchsil-model/1"
        assert props["pose_dim"] == str(m)
        assert json.loads(props["angle_names"]) == list(tracker.codec.angle_names)
        assert props["graph"] == name.removesuffix(".onnx")


def test_meta_json(export_dir, tracker):
    meta = json.loads((export_dir / "meta.json").read_text())
    assert meta["format"] == "torchsil-onnx" and meta["format_version"] == 1
    assert meta["angle_names"] == list(tracker.codec.angle_names) and meta["pose_dim"] == tracker.pose_dim
    assert meta["fps"] == 25.0 and meta["dtype"] == "float32"
    assert meta["tracker_config"] == dict(vars(tracker.config))
    assert {k: meta["tracker_config"][k] for k in ("activity_floor", "patience", "auto_candidates", "n_points")} == {
        "activity_floor": 1e-4, "patience": 2, "auto_candidates": 4, "n_points": 120}
    assert meta["versions"]["opset"] == OPSET and meta["versions"]["torch"] == torch.__version__
    assert meta["versions"]["torchsil"] == __version__ and meta["versions"]["onnx"] == onnx.__version__
    # the codec is plain JSON and rebuilds the same codec
    back = PoseCodec.from_dict(meta["codec"])
    assert back.angle_names == tracker.codec.angle_names and back.channels == tracker.codec.channels
    assert torch.allclose(back.defaults, tracker.codec.defaults)
    assert back.skeleton == tracker.codec.skeleton
    assert meta["codec"] == json.loads(json.dumps(codec_to_json(tracker.codec)))


def _step_reference(tracker, x_prev, x_prev2, z, empty) -> tuple[np.ndarray, np.ndarray]:
    """Paper eqs. 2-4 one frame and one basis function at a time, in float64 (the slow, obviously right loop)."""
    A, B = tracker.dynamics.A.double().numpy(), tracker.dynamics.B.double().numpy()
    reg = tracker.regressor
    x_k, z_k, D, C, L = (t.double().numpy() for t in (reg.x_k, reg.z_k, reg.D, reg.C, reg.L))
    bias = reg.bias.double().numpy()
    beta_x = np.broadcast_to(reg.beta_x.double().numpy(), (x_k.shape[1],))
    beta_z = float(reg.beta_z)
    xs, acts = [], []
    for b in range(x_prev.shape[0]):
        x1, x2 = x_prev[b].astype(np.float64), x_prev2[b].astype(np.float64)
        x_hat = (np.eye(len(x1)) + A) @ (2 * x1 - x2) + B @ x1  # eq. 2
        phi = np.zeros(len(x_k))
        for k in range(len(x_k)):  # eq. 4
            phi[k] = np.exp(-np.sum(beta_x * (x_hat - x_k[k]) ** 2)) * np.exp(-beta_z * np.sum((z[b] - z_k[k]) ** 2))
        x = C @ x_hat + D @ phi + L @ z[b].astype(np.float64) + bias  # eq. 3 (+ the linear observation term)
        if empty[b]:
            x, phi = x_hat, np.zeros_like(phi)
        xs.append(x)
        acts.append(phi)
    return np.stack(xs), np.stack(acts)


def _step_inputs(tracker, observations, scene, batch, seed):
    """States near the training poses (so the kernels are active) and real descriptors, a few rows empty."""
    g = np.random.default_rng(seed)
    z_all, _ = observations
    x_true = scene["x_true"].numpy()
    rows = g.integers(2, len(x_true), batch)
    x_prev = (x_true[rows - 1] + g.normal(0, 1.0, (batch, x_true.shape[1]))).astype(np.float32)
    x_prev2 = (x_true[rows - 2] + g.normal(0, 1.0, (batch, x_true.shape[1]))).astype(np.float32)
    z = z_all.numpy()[rows]
    empty = np.zeros(batch, bool)
    empty[1::3] = True
    return x_prev, x_prev2, z, empty


@pytest.mark.parametrize("batch", [1, 5])  # exported with batch 2
def test_step_graph_matches_tracker_step_and_loop(onnx_tracker, tracker, observations, scene, batch):
    x_prev, x_prev2, z, empty = _step_inputs(tracker, observations, scene, batch, seed=batch)
    x, act = onnx_tracker.step(x_prev, x_prev2, z, empty)
    with torch.no_grad():
        x_t, act_t = tracker.step(*map(torch.from_numpy, (x_prev, x_prev2, z, empty)))
    x_ref, act_ref = _step_reference(tracker, x_prev, x_prev2, z, empty)
    assert x.shape == (batch, tracker.pose_dim) and act.shape == (batch, tracker.regressor.num_relevance)
    assert act[~empty].sum() > 1e-3  # the kernels are active: eqs. 3-4 are exercised, not only eq. 2
    assert np.abs(x - x_t.numpy()).max() < 1e-3 and np.abs(act - act_t.numpy()).max() < 1e-5
    assert np.abs(x - x_ref).max() < 1e-3 and np.abs(act - act_ref).max() < 1e-5
    assert np.abs(x[empty] - x_ref[empty]).max(initial=0.0) < 1e-4 and (act[empty] == 0).all()  # rows coast on x̂


@pytest.mark.parametrize("batch", [1, 7])
def test_observation_graph_matches_observe(onnx_tracker, tracker, observations, batch):
    assert tracker.observation_regressor.uses_linear_z  # the graph's [φ, z] @ [Dᵀ ; Lᵀ] is exercised
    z = observations[0].numpy()[3:3 + batch]
    x, act = onnx_tracker.observe(z)
    with torch.no_grad():
        x_t, act_t = tracker.observe(torch.from_numpy(z))
    assert x.shape == (batch, tracker.pose_dim) and act.shape == (batch, tracker.observation_regressor.num_relevance)
    assert np.abs(x - x_t.numpy()).max() < 1e-3 and np.abs(act - act_t.numpy()).max() < 1e-5


def test_wrappers_are_the_modules(tracker, observations, scene):
    """The export-only wrappers in torch equal Tracker.step / observe (the folding is exact algebra)."""
    x_prev, x_prev2, z, empty = map(torch.from_numpy, _step_inputs(tracker, observations, scene, 6, seed=11))
    with torch.no_grad():
        a = TrackerStepGraph(tracker)(x_prev, x_prev2, z, empty)
        b = tracker.step(x_prev, x_prev2, z, empty)
        c = ObservationGraph(tracker)(z)
        d = tracker.observe(z)
    for u, v in zip(a + c, b + d):
        assert torch.allclose(u, v, atol=1e-3, rtol=1e-5)


def test_step_wrapper_keeps_the_heading_on_its_circle(tracker, observations, scene):
    """With TrackerConfig.heading_radius > 0 the step rescales the (cos θ, sin θ) pair; the wrapper must too."""
    import copy
    from dataclasses import fields, replace

    if "heading_radius" not in {f.name for f in fields(tracker.config)}:
        pytest.skip("this Tracker has no heading_radius setting")
    t = copy.copy(tracker)
    t.config = replace(tracker.config, heading_radius=tracker.codec.heading_scale)
    x_prev, x_prev2, z, empty = map(torch.from_numpy, _step_inputs(tracker, observations, scene, 6, seed=5))
    with torch.no_grad():
        a, b = TrackerStepGraph(t)(x_prev, x_prev2, z, empty), t.step(x_prev, x_prev2, z, empty)
    assert torch.allclose(a[0][:, :2].norm(dim=1), torch.full((6,), t.codec.heading_scale))
    for u, v in zip(a, b):
        assert torch.allclose(u, v, atol=1e-3, rtol=1e-5)


def test_export_from_model_file(export_dir):
    """The session's export went through model.pt (as the CLI does): fps comes from the model's train_config."""
    assert sorted(p.name for p in export_dir.iterdir()) == ["descriptor.onnx", "meta.json", "observation.onnx",
                                                             "tracker_step.onnx"]
    assert json.loads((export_dir / "meta.json").read_text())["fps"] == 25.0


def test_export_errors(tmp_path):
    bad = tmp_path / "not_a_model.pt"
    bad.write_bytes(b"this is not a torch file")
    with pytest.raises(ModelFormatError, match="not a torchsil model"):
        export_onnx(bad, tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="no model file"):
        export_onnx(tmp_path / "missing.pt", tmp_path / "out")
    with pytest.raises(TypeError, match="'model'"):
        export_onnx(42, tmp_path / "out")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ModelFormatError, match="expected format"):
        export_onnx(tmp_path / "other.pt", tmp_path / "out")
    assert not (tmp_path / "out").exists()  # nothing written for a bad model


@pytest.mark.parametrize("content", [b"garbage", None])
def test_cli_errors_are_one_line_exit_2(tmp_path, content):
    model = tmp_path / "model.pt"
    if content is not None:
        model.write_bytes(content)
    proc = subprocess.run([sys.executable, str(REPO / "export" / "export_onnx.py"), "--model", str(model),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True, cwd=REPO,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(model) in lines[0] and lines[0].startswith("torchsil export: error:")
    assert ("not a torchsil model" if content else "does not exist") in lines[0]
