"""ONNX export (dynamo exporter): graph contracts and ONNX Runtime parity on shapes other than the traced ones.

Parity is checked stage by stage. ShapeContext: ONNX Runtime's float32 atan2/log differ from torch's by an ulp,
so a pair within that of a bin edge may move to the neighbouring bin; the test allows only that (a row differing
by exactly one pair, in two adjacent bins) and at most 0.5 % of rows. SoftHistogram and the whole
SilhouetteDescriptor are then held to 1e-5 given the same shape contexts.
"""
from __future__ import annotations

import warnings

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from torchsil.descriptors.contour import outline_points_batch
from torchsil.descriptors.descriptor import SilhouetteDescriptor
from torchsil.descriptors.shape_context import R_OUTER

OPSET = 18  # pinned: the opset the deployment runtime is tested with

# the modules exported here and the input names they are traced with
EXPORTABLE = {"ShapeContext": ("points", "valid"), "SoftHistogram": ("sc", "valid"),
              "SilhouetteDescriptor": ("points", "valid")}


def _export(module, args, names, out_name, path):
    batch, n = torch.export.Dim("batch"), torch.export.Dim("n_points", min=2)
    dynamic = {name: {0: batch, 1: n} for name in names}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(module, args, dynamo=True, opset_version=OPSET, input_names=list(names),
                                    output_names=[out_name], dynamic_shapes=dynamic, verbose=False)
    program.save(str(path))
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


@pytest.fixture(scope="module")
def exported(tmp_path_factory, stick_batch):
    g = torch.Generator().manual_seed(0)
    folder = tmp_path_factory.mktemp("onnx")
    p, v, _ = outline_points_batch(stick_batch[:2], 120)
    centres = torch.rand(40, 60, generator=g) / 8
    desc = SilhouetteDescriptor(centres, sigma=0.08, n_neighbours=4, n_points=120).eval()
    sc_module, sh_module = desc.shape_context, desc.soft_histogram
    sessions = {
        "SilhouetteDescriptor": _export(desc, (p, v), EXPORTABLE["SilhouetteDescriptor"], "z",
                                        folder / "descriptor.onnx"),
        "ShapeContext": _export(sc_module, (p, v), EXPORTABLE["ShapeContext"], "sc", folder / "sc.onnx"),
        "SoftHistogram": _export(sh_module, (sc_module(p, v), v), EXPORTABLE["SoftHistogram"], "z",
                                 folder / "sh.onnx"),
    }
    return desc, sessions, folder


def _inputs(masks, batch, n):
    p, v, _ = outline_points_batch(masks[8:8 + batch], n)
    v[0, n - n // 10:] = False  # some padding
    return p, v


def test_graph_contract(exported):
    _, _, folder = exported
    model = onnx.load(str(folder / "descriptor.onnx"))
    onnx.checker.check_model(model)
    assert [i.name for i in model.graph.input] == ["points", "valid"]
    assert [o.name for o in model.graph.output] == ["z"]
    assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) == OPSET
    dims = [d.dim_param or d.dim_value for d in model.graph.input[0].type.tensor_type.shape.dim]
    assert isinstance(dims[0], str) and isinstance(dims[1], str) and dims[2] == 2  # dynamic batch and N


@pytest.mark.parametrize("batch,n", [(6, 120), (4, 333)])
def test_shape_context_parity(exported, stick_batch, batch, n):
    desc, sessions, _ = exported
    p, v = _inputs(stick_batch, batch, n)
    (sc,) = sessions["ShapeContext"].run(None, {"points": p.numpy(), "valid": v.numpy()})
    ref = desc.shape_context(p, v).numpy()
    diff = np.abs(sc - ref).max(-1) > 1e-6  # [B, N] rows that differ
    assert diff.mean() <= 0.005
    for b, i in zip(*np.nonzero(diff)):
        delta = sc[b, i] - ref[b, i]
        moved = np.nonzero(np.abs(delta) > 1e-6)[0]  # flat bins r·12 + a
        assert len(moved) == 2, moved
        (r0, a0), (r1, a1) = divmod(int(moved[0]), 12), divmod(int(moved[1]), 12)
        assert (r0 == r1 and (a0 - a1) % 12 in (1, 11)) or (a0 == a1 and abs(r0 - r1) == 1)
        pb, vb = p[b].double(), v[b]
        height = (pb[vb, 1].max() - pb[vb, 1].min()).item()
        near = ((pb - pb[i]).norm(dim=1) < R_OUTER * height) & vb
        one_pair = 1.0 / (int(near.sum()) - 1)  # one vote among the points in the region (self excluded)
        assert np.allclose(np.sort(delta[moved]), [-one_pair, one_pair], atol=1e-6)


@pytest.mark.parametrize("batch,n", [(6, 120), (3, 333), (1, 50)])
def test_soft_histogram_and_descriptor_parity(exported, stick_batch, batch, n):
    desc, sessions, _ = exported
    p, v = _inputs(stick_batch, batch, n)
    (sc,) = sessions["ShapeContext"].run(None, {"points": p.numpy(), "valid": v.numpy()})
    (z_sh,) = sessions["SoftHistogram"].run(None, {"sc": sc, "valid": v.numpy()})
    (z,) = sessions["SilhouetteDescriptor"].run(None, {"points": p.numpy(), "valid": v.numpy()})
    ref = desc.soft_histogram(torch.from_numpy(sc), v).numpy()  # torch's soft votes of ONNX Runtime's contexts
    assert z.shape == (batch, 40) and np.abs(z_sh - ref).max() < 1e-5 and np.abs(z - ref).max() < 1e-5
    # and against torch end to end: equal up to the rare single-pair bin moves above
    assert np.abs(z - desc(p, v).numpy()).max() < 1e-3
