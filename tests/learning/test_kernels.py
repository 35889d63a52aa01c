"""The one squared-distance function of the kernels: its direct and float64-expansion paths against each other and
against a loop, and the folded form the ONNX graphs evaluate."""
from __future__ import annotations

import pytest
import torch

from torchsil.learning.kernels import DIRECT_LIMIT, fold_centres, folded_log_kernel, squared_distances


def _loop(a: torch.Tensor, b: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """Σ_j w_j (a_ij − b_kj)², one pair at a time in float64."""
    a, b = a.double(), b.double()
    w = torch.ones(a.shape[1], dtype=torch.float64) if w is None else w.double()
    out = torch.zeros(a.shape[0], b.shape[0], dtype=torch.float64)
    for i in range(a.shape[0]):
        for k in range(b.shape[0]):
            out[i, k] = (w * (a[i] - b[k]) ** 2).sum()
    return out


@pytest.mark.parametrize("offset", [0.0, 60.0])  # 60: poses in degrees, where a float32 expansion cancels badly
def test_paths_agree_with_a_loop(dtype, offset):
    g = torch.Generator().manual_seed(0)
    a = (offset + 5 * torch.randn(9, 6, generator=g, dtype=torch.float64)).to(dtype)
    b = (offset + 5 * torch.randn(7, 6, generator=g, dtype=torch.float64)).to(dtype)
    ref = _loop(a, b)
    direct = squared_distances(a, b)
    expanded = squared_distances(a, b, direct_limit=0)
    assert direct.dtype == expanded.dtype == dtype and direct.shape == (9, 7)
    rtol = 1e-6 if dtype == torch.float32 else 1e-12
    for d in (direct, expanded):
        assert torch.allclose(d.double(), ref, rtol=rtol, atol=rtol * float(ref.max()))
    assert torch.allclose(direct.double(), expanded.double(), rtol=rtol, atol=rtol * float(ref.max()))


def test_switch_point_and_non_negative():
    a = torch.full((3, 4), 1e3)
    assert (squared_distances(a, a, direct_limit=0) >= 0).all()  # the expansion is clamped at 0
    assert torch.equal(squared_distances(a, a), torch.zeros(3, 3))  # direct: exact zeros for equal rows
    assert DIRECT_LIMIT >= 1 << 16  # tracking batches (a few rows against a few hundred centres) stay direct


def test_folded_log_kernel_is_minus_the_weighted_distance():
    g = torch.Generator().manual_seed(1)
    u = 20 * torch.randn(5, 4, generator=g, dtype=torch.float64)
    V = 20 * torch.randn(8, 4, generator=g, dtype=torch.float64)
    w = torch.rand(4, generator=g, dtype=torch.float64) + 0.1
    log_k = folded_log_kernel(u, *fold_centres(V, w))
    assert log_k.shape == (5, 8) and (log_k <= 0).all()
    assert torch.allclose(-log_k, _loop(u, V, w), rtol=1e-12, atol=1e-9)
    assert torch.allclose(-folded_log_kernel(u, *fold_centres(V)), _loop(u, V), rtol=1e-12, atol=1e-9)


def test_exceptions():
    with pytest.raises(ValueError, match="'b' must have shape"):
        squared_distances(torch.zeros(2, 3), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="'direct_limit' parameter"):
        squared_distances(torch.zeros(2, 3), torch.zeros(2, 3), direct_limit=-1)


def test_row_blocks_match_one_block_and_a_loop(monkeypatch):
    """The CPU expansion path runs in row blocks of _chunk_rows(P) (multiples of 64, a remainder last): the same
    numbers as one block of all rows, and as the loop. Regression guard for the blocked loop's bounds."""
    import torchsil.learning.kernels as K
    g = torch.Generator().manual_seed(3)
    a = 60.0 + 5 * torch.randn(300, 6, generator=g, dtype=torch.float64)  # 4 blocks of 64 and a remainder of 44
    b = 60.0 + 5 * torch.randn(40, 6, generator=g, dtype=torch.float64)
    monkeypatch.setattr(K, "CHUNK_ELEMENTS", 64 * 40)
    assert K._chunk_rows(40) == 64
    blocked = squared_distances(a, b, direct_limit=0)
    monkeypatch.setattr(K, "CHUNK_ELEMENTS", 1 << 30)
    assert K._chunk_rows(40) >= 300
    whole = squared_distances(a, b, direct_limit=0)
    assert blocked.shape == (300, 40)
    torch.testing.assert_close(blocked, whole, rtol=1e-13, atol=1e-10)
    torch.testing.assert_close(blocked, _loop(a, b), rtol=1e-12, atol=1e-9)
    assert K._chunk_rows(10 ** 9) == 64  # at least one 64-row block, however wide
