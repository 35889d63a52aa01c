"""The node-by-node step graph (torchsil.deploy.step_graph) against Tracker.step, a per-kernel float64 loop of paper
eqs. 2-4 and the traced reference graph (TrackerStepGraph), in every case its folding distinguishes: the kernel
reads x̂ or only z (β_x = 0), C ≠ 0 or C = 0, φ or the normalised basis, with or without the heading circle, with
or without the linear observation term L z; in float32 and float64."""
from __future__ import annotations

import copy
import warnings
from dataclasses import replace

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from test_export import _step_inputs, _step_reference
from torchsil.deploy.onnx_export import OPSET, export_traced_step
from torchsil.deploy.step_graph import fold_step, step_graph


def _variant(tracker, *, beta_x_zero: bool, c_zero: bool, normalise: bool, heading: bool, linear_z: bool = False,
             dtype=torch.float32):
    """The session tracker with some terms switched off (β_x = 0, C = 0), normalised, on its heading circle, with
    a linear observation term L z (random, as large as the kernel part's spread)."""
    t = copy.deepcopy(tracker).to(dtype)
    reg = t.regressor
    if linear_z:
        g = torch.Generator().manual_seed(11)
        reg.L.copy_(torch.randn(reg.L.shape, generator=g, dtype=torch.float64).to(dtype) * float(reg.D.std()))
    if beta_x_zero:
        reg.beta_x.zero_()
    if c_zero:
        reg.C.zero_()
    reg.normalise = normalise
    if heading:
        t.config = replace(t.config, heading_radius=t.codec.heading_scale)
    return t


def _session(proto) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads, so.log_severity_level = 1, 3
    return ort.InferenceSession(proto.SerializeToString(), so, providers=["CPUExecutionProvider"])


def _run(sess, x_prev, x_prev2, z, empty):
    return sess.run(["x", "activity"], {"x_prev": x_prev, "x_prev2": x_prev2, "z": z, "empty": empty})


CASES = [dict(beta_x_zero=b, c_zero=c, normalise=n, heading=h)
         for b in (False, True) for c in (False, True) for n in (False, True) for h in (False, True)]
# the linear observation term beside: the default model's structure, the full one (the loop applies) and C ≠ 0
CASES += [dict(beta_x_zero=b, c_zero=c, normalise=n, heading=h, linear_z=True)
          for b, c, n, h in ((True, True, True, True), (False, False, False, False), (True, False, True, False))]


def _case_id(case: dict) -> str:
    return "-".join(k for k, v in case.items() if v) or "full"


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_step_graph_matches_tracker_step_loop_and_traced_graph(tracker, observations, scene, case, tmp_path):
    t = _variant(tracker, **case)
    folded = fold_step(t)
    assert folded.kernel_reads_x == (not case["beta_x_zero"]) and folded.uses_c == (not case["c_zero"])
    assert folded.uses_linear_z == case.get("linear_z", False)
    proto = step_graph(folded, "float32", opset=OPSET)
    onnx.checker.check_model(proto, full_check=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traced = export_traced_step(t, tmp_path / "traced.onnx")
    assert len(proto.graph.node) < len(traced.graph.node)
    fast, ref_graph = _session(proto), _session(traced)
    for batch in (1, 5):
        x_prev, x_prev2, z, empty = _step_inputs(t, observations, scene, batch, seed=batch + 3)
        x, act = _run(fast, x_prev, x_prev2, z, empty)
        x_g, act_g = _run(ref_graph, x_prev, x_prev2, z, empty)
        with torch.no_grad():
            x_t, act_t = (v.numpy() for v in t.step(*map(torch.from_numpy, (x_prev, x_prev2, z, empty))))
        assert x.shape == (batch, t.pose_dim) and act.shape == (batch, t.regressor.num_relevance)
        assert x.dtype == np.float32 and act.dtype == np.float32
        assert act[~empty].sum() > 1e-3  # the kernels are active: eqs. 3-4 are exercised
        # float32 rounding only: the measured differences are ~1e-5 in x and ~1e-7 in activity
        for x_o, act_o in ((x_t, act_t), (x_g, act_g)):
            assert np.abs(x - x_o).max() < 1e-3 and np.abs(act - act_o).max() < 1e-5
        if not case["heading"] and not case["normalise"]:  # the loop is eqs. 2-4 as written (no circle, φ)
            x_ref, act_ref = _step_reference(t, x_prev, x_prev2, z, empty)
            assert np.abs(x - x_ref).max() < 1e-3 and np.abs(act - act_ref).max() < 1e-5
        assert (act[empty] == 0).all() and np.abs(x[empty] - x_t[empty]).max(initial=0.0) < 1e-4  # coasting rows
        if case["heading"]:
            radius = np.hypot(x[:, 0], x[:, 1])
            assert np.allclose(radius, t.config.heading_radius, rtol=1e-5)


def test_step_graph_float64_is_tracker_step_to_rounding(tracker, observations, scene):
    """In float64 the graph and Tracker.step agree to ~1e-12: the float32 differences are rounding, not logic."""
    for case in (CASES[0], CASES[15], dict(beta_x_zero=True, c_zero=True, normalise=True, heading=True),
                 dict(beta_x_zero=False, c_zero=False, normalise=True, heading=True, linear_z=True)):
        t = _variant(tracker, dtype=torch.float64, **case)
        proto = step_graph(fold_step(t), "float64", opset=OPSET)
        onnx.checker.check_model(proto, full_check=True)
        inputs = [a.astype(np.float64) if a.dtype != bool else a
                  for a in _step_inputs(t, observations, scene, 6, seed=2)]
        x, act = _run(_session(proto), *inputs)
        with torch.no_grad():
            x_t, act_t = (v.numpy() for v in t.step(*map(torch.from_numpy, inputs)))
        assert x.dtype == np.float64
        assert np.abs(x - x_t).max() < 1e-9 and np.abs(act - act_t).max() < 1e-12, _case_id(case)


def test_step_graph_node_count_and_contract(tracker):
    """The default model's structure (β_x = 0, C = 0, normalised, heading circle, linear observation term) folds to
    19 nodes (18 without the linear term, 13-23 over the cases), and every case keeps the contract: inputs x_prev, x_prev2, z, empty; outputs x, activity; one dynamic batch axis."""
    counts = {}
    for case in CASES:
        proto = step_graph(fold_step(_variant(tracker, **case)), "float32", opset=OPSET)
        counts[_case_id(case)] = len(proto.graph.node)
        ins, outs = ([(v.name, [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]) for v in values]
                     for values in (proto.graph.input, proto.graph.output))
        m, d, p = tracker.pose_dim, tracker.regressor.obs_dim, tracker.regressor.num_relevance
        assert ins == [("x_prev", ["batch", m]), ("x_prev2", ["batch", m]), ("z", ["batch", d]), ("empty", ["batch"])]
        assert outs == [("x", ["batch", m]), ("activity", ["batch", p])]
        assert [o.version for o in proto.opset_import] == [OPSET]
    assert counts["beta_x_zero-c_zero-normalise-heading"] == 18
    assert counts["beta_x_zero-c_zero-normalise-heading-linear_z"] == 19  # one Concat [basis, z] more
    assert counts["beta_x_zero-c_zero"] == 13 and counts["normalise-heading"] == 23
    assert counts["linear_z"] == counts["full"]  # the Concat [basis, x̂_c] takes z too
    assert min(counts.values()) == 13 and max(counts.values()) == 23


def test_heading_circle_at_its_edges(tracker, observations, scene):
    """The graph's r·LpNormalization(pair) against torch's pair·(r / max(‖pair‖, 1e-6)): a zero pair stays 0 in
    both and a pair of length ≥ 1e-6 lands on the circle in both; a nonzero pair shorter than 1e-6 is the one
    difference (torch shrinks it to r·‖pair‖/1e-6, the graph puts it on the circle), in length only: the direction,
    and so the decoded heading, is the same (the module docstring)."""
    from torchsil.learning.dynamics import Dynamics

    t = _variant(tracker, beta_x_zero=False, c_zero=True, normalise=False, heading=True)
    m = t.pose_dim
    t.dynamics = Dynamics(torch.zeros(m, m), torch.zeros(m, m))  # x̂ = 2 x_prev − x_prev2, exact for equal pairs
    fast = _session(step_graph(fold_step(t), "float32", opset=OPSET))
    x_prev, x_prev2, z, _ = _step_inputs(t, observations, scene, 4, seed=9)
    pairs = np.array([[0.0, 0.0], [3e-6, -4e-6], [2e-7, 0.0], [30.0, 40.0]], np.float32)  # x̂'s heading pairs
    x_prev[:, :2] = x_prev2[:, :2] = pairs
    empty = np.ones(4, bool)  # the rows coast: x = x̂ on its circle
    x, _ = _run(fast, x_prev, x_prev2, z, empty)
    with torch.no_grad():
        x_t = t.step(*map(torch.from_numpy, (x_prev, x_prev2, z, empty)))[0].numpy()
    r = t.config.heading_radius
    radius, radius_t = np.hypot(*x[:, :2].T), np.hypot(*x_t[:, :2].T)
    assert (x[0, :2] == 0).all() and (x_t[0, :2] == 0).all()  # zero pair: 0 in both
    assert np.allclose(x[[1, 3], :2], x_t[[1, 3], :2], rtol=1e-5) and np.allclose(radius[[1, 3]], r, rtol=1e-5)
    assert np.isclose(radius[2], r, rtol=1e-5) and np.isclose(radius_t[2], r * 2e-7 / 1e-6, rtol=1e-5)
    assert np.allclose(x[2, :2] / radius[2], x_t[2, :2] / radius_t[2], rtol=1e-6)  # the same direction
    assert np.abs(x[:, 2:] - x_t[:, 2:]).max() < 1e-4  # the rest of the pose agrees


def test_two_dimensional_pose_on_its_circle():
    """m = 2 (the pose is the heading pair): no Split, the circle is the whole output; against numpy."""
    from torchsil.deploy.step_graph import FoldedStep

    g = np.random.default_rng(0)
    m, d, p, r = 2, 3, 4, 2.0
    z_k = g.random((p, d))
    mu = z_k.mean(0)
    beta = 1.5
    folded = FoldedStep(M=np.vstack([2 * np.eye(m), -np.eye(m)]), mu=mu, G=2 * beta * (z_k - mu).T,
                        c=-beta * ((z_k - mu) ** 2).sum(1), omega=np.full((d, 1), beta), H=g.normal(size=(p, m)),
                        bias=g.normal(size=m), kernel_reads_x=False, uses_c=False, uses_linear_z=False,
                        normalise=False, heading_radius=r)
    proto = step_graph(folded, "float64", opset=OPSET)
    onnx.checker.check_model(proto, full_check=True)
    x_prev, x_prev2, z = g.normal(size=(3, m)), g.normal(size=(3, m)), g.random((3, d))
    empty = np.array([False, True, False])
    x, act = _run(_session(proto), x_prev, x_prev2, z, empty)
    phi = np.exp(-beta * ((z[:, None] - z_k[None]) ** 2).sum(-1))
    y = np.where(empty[:, None], 2 * x_prev - x_prev2, phi @ folded.H + folded.bias)
    x_ref = y * (r / np.linalg.norm(y, axis=1, keepdims=True))
    assert np.abs(x - x_ref).max() < 1e-12 and np.abs(act - np.where(empty[:, None], 0, phi)).max() < 1e-12


def test_fold_step_errors(tracker):
    with pytest.raises(TypeError, match="'tracker' must be a torchsil Tracker"):
        fold_step(tracker.regressor)
    t = copy.deepcopy(tracker)
    t.regressor = t.observation_regressor
    with pytest.raises(ValueError, match="must not be observation_only"):
        fold_step(t)
    with pytest.raises(ValueError, match="'dtype' must be float32 or float64"):
        step_graph(fold_step(tracker), "float16")
    with pytest.raises(ValueError, match="'opset' must be an int >= 13"):
        step_graph(fold_step(tracker), opset=11)
