"""Training pairs (METHOD.md §4), kernel widths, and fit_regressor on an ambiguous synthetic problem."""
from __future__ import annotations


import pytest
import torch

from torchsil.learning.dynamics import Dynamics, fit_dynamics
from torchsil.learning.regressor_fit import (fit_regressor, kernel_widths_from_data, local_scatter_neighbours,
                                    make_training_pairs, trajectory_tangents)

_G = torch.Generator().manual_seed(1234)
_WZ = torch.randn(2, 10, generator=_G, dtype=torch.float64) * 2.0


def ambiguous_sequence(T: int, phase0: float, speed: float) -> tuple[torch.Tensor, torch.Tensor]:
    """x = (10 cos f, 10 sin f, 5 sin 2f), z = softmax(W (cos 2f, sin 2f)): phases f and f + pi look the same,
    like a silhouette seen from the front and from the back, but their poses differ."""
    f = phase0 + speed * torch.arange(T, dtype=torch.float64)
    x = torch.stack([10 * f.cos(), 10 * f.sin(), 5 * (2 * f).sin()], 1)
    z = torch.softmax(torch.stack([(2 * f).cos(), (2 * f).sin()], 1) @ _WZ, 1)
    return x, z


def _zero_dynamics(m: int) -> Dynamics:
    return Dynamics(torch.zeros(m, m, dtype=torch.float64), torch.zeros(m, m, dtype=torch.float64))


def test_pairs_shapes_and_blocks(device, dtype):
    seqs = [ambiguous_sequence(T, 0.3 * i, 0.1) for i, T in enumerate((20, 31))]
    xs = [x.to(device, dtype) for x, _ in seqs]
    zs = [z.to(device, dtype) for _, z in seqs]
    dyn = _zero_dynamics(3)
    extra = [x + 1.0 for x in xs]
    extra[0][:2] = float("nan")  # e.g. the two given start frames: skipped
    xh, z, x = make_training_pairs(xs, zs, dyn, n_jitter=2, extra_x_hat=extra)
    n = (18 + 29) + 2 * (20 + 31) + (18 + 31)
    assert xh.shape == (n, 3) and z.shape == (n, 10) and x.shape == (n, 3)
    assert xh.dtype == dtype and xh.device.type == device.type
    # block 1: constant-velocity predictions from the true previous poses
    torch.testing.assert_close(xh[:18], 2 * xs[0][1:-1] - xs[0][:-2])
    torch.testing.assert_close(x[:18], xs[0][2:])
    torch.testing.assert_close(z[18:47], zs[1][2:])
    # block 2: jittered copies keep the true (z, x)
    torch.testing.assert_close(x[47:98], torch.cat(xs))
    torch.testing.assert_close(z[98:149], torch.cat(zs))
    # block 3: extras without their non-finite rows
    torch.testing.assert_close(xh[-49:], torch.cat([extra[0][2:], extra[1]]))
    # same seed, same pairs
    again = make_training_pairs(xs, zs, dyn, n_jitter=2, extra_x_hat=extra)[0]
    torch.testing.assert_close(again, xh, equal_nan=True)


def test_tangents_match_loop():
    x, _ = ambiguous_sequence(9, 0.0, 0.2)
    tau = trajectory_tangents([x, x[:1]])
    assert tau.shape == (10, 3) and bool((tau[-1] == 0).all())
    for t in range(9):
        a, b = max(t - 1, 0), min(t + 1, 8)
        torch.testing.assert_close(tau[t], (x[b] - x[a]) / (b - a))


def test_jitter_follows_the_tangent():
    x, z = ambiguous_sequence(40, 0.0, 0.1)
    tau = trajectory_tangents([x])
    # no local scatter: every offset lies on the tangent line, with std tangent_scale (in frames of motion)
    xh, _, xt = make_training_pairs([x], [z], _zero_dynamics(3), n_jitter=200, jitter_scale=0.0,
                                    tangent_scale=2.0, seed=1)
    off = (xh[38:] - xt[38:]).reshape(200, 40, 3)  # [copy, frame, m]
    coef = (off * tau).sum(-1) / (tau * tau).sum(-1)  # projection on the tangent
    torch.testing.assert_close(off, coef[..., None] * tau, atol=1e-9, rtol=0)
    assert abs(float(coef.std()) - 2.0) < 0.1
    # with local scatter as well, the spread along the tangent still dominates the spread across it
    xh, _, xt = make_training_pairs([x], [z], _zero_dynamics(3), n_jitter=50, jitter_scale=1.0,
                                    tangent_scale=3.0, n_neighbors=4, seed=2)
    off = (xh[38:] - xt[38:]).reshape(50, 40, 3)
    unit = tau / tau.norm(dim=-1, keepdim=True)
    along = (off * unit).sum(-1)
    across = (off - along[..., None] * unit).norm(dim=-1)
    assert float(along.pow(2).mean()) > 4 * float(across.pow(2).mean())


def test_local_scatter_neighbours_match_loop():
    g = torch.Generator().manual_seed(0)
    X = torch.randn(30, 4, generator=g, dtype=torch.float64)
    nb = local_scatter_neighbours(X, 5, chunk=7)
    for i in range(30):
        d = [(float(((X[i] - X[j]) ** 2).sum()), j) for j in range(30) if j != i]
        assert sorted(nb[i].tolist()) == sorted(j for _, j in sorted(d)[:5])


def test_kernel_widths_match_loop_and_ignore_duplicates():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(25, 3, generator=g, dtype=torch.float64)
    z = torch.rand(25, 6, generator=g, dtype=torch.float64)
    x2, z2 = torch.cat([x, x[:10]]), torch.cat([z, z[:10]])  # duplicated examples must not give d = 0
    bx, bz = kernel_widths_from_data(x2, z2)
    for beta, v in ((bx, x), (bz, z)):
        nn = [min(float(((v[i] - v[j]) ** 2).sum()) for j in range(25) if j != i) for i in range(25)]
        nn = nn + nn[:10]
        assert beta == pytest.approx(1.0 / float(torch.tensor(nn).median()), rel=1e-6)
    with pytest.raises(ValueError, match="'z'"):
        kernel_widths_from_data(x, z[:-1])


def _ambiguous_training():
    train = [ambiguous_sequence(150, p, s) for p, s in ((0.0, 0.09), (1.0, 0.11), (2.0, 0.1))]
    xs, zs = [x for x, _ in train], [z for _, z in train]
    dyn, _ = fit_dynamics(xs, lam=1e-6)
    return xs, zs, dyn


def test_joint_regressor_resolves_the_ambiguity():
    """Paper §4.2: z alone cannot tell f from f + pi; the x_hat key selects the branch, and the tangent jitter
    teaches the model to undo a phase lag of x_hat (here 2 frames behind the truth)."""
    xs, zs, dyn = _ambiguous_training()
    xh, z, x = make_training_pairs(xs, zs, dyn, n_jitter=3, tangent_scale=3.0)
    xt, zt = ambiguous_sequence(120, 0.5, 0.105)
    lagged, _ = ambiguous_sequence(120, 0.5 - 2 * 0.105, 0.105)
    lag_rms = float(((lagged - xt) ** 2).mean().sqrt())
    rms = {}
    # widths: the x-kernel must span the jitter (~3 units) yet separate the two branches (~20 units apart);
    # the nearest-neighbour rule gives beta_x ~ 100 on this densely sampled curve, far too narrow here
    for name, kw in (("joint", dict(C="learned")), ("obs", dict(observation_only=True))):
        mod, info = fit_regressor(xh, z, x, beta_x=0.002, beta_z=300.0, nu=0.1, **kw)
        assert info["n_relevance"] < 0.5 * info["n_candidates"]
        pred, act = mod(lagged, zt)
        assert act.shape == (120, info["n_relevance"])
        rms[name] = float(((pred - xt) ** 2).mean().sqrt())
    assert rms["obs"] > 4.0  # the observation-only regressor averages the two branches
    assert rms["joint"] < 0.25 * lag_rms  # lag corrected
    assert rms["joint"] < 0.05 * rms["obs"]


def test_fit_regressor_modes():
    xs, zs, dyn = _ambiguous_training()
    xh, z, x = make_training_pairs(xs, zs, dyn, n_jitter=1)
    common = dict(beta_x=0.01, beta_z=5.0, nu=1.0, max_iter=20)
    mod, info = fit_regressor(xh, z, x, C="identity", **common)
    torch.testing.assert_close(mod.C, torch.eye(3, dtype=torch.float64))
    mod, info = fit_regressor(xh, z, x, C=0.98, centres=100, seed=3, **common)
    torch.testing.assert_close(mod.C, 0.98 * torch.eye(3, dtype=torch.float64))
    assert info["n_candidates"] == 100 and info["C_mode"] == "s=0.98"
    mod, info = fit_regressor(xh, z, x, C="learned", beta_x=torch.full((3,), 0.01, dtype=torch.float64),
                              beta_z=5.0, nu=1.0, max_iter=20)
    assert mod.beta_x.shape == (3,) and info["C_mode"] == "learned"
    pred, _ = mod(xh, z)
    assert float(((pred - x) ** 2).mean().sqrt()) == pytest.approx(info["train_rms"])
    assert info["train_rms"] < 1.0
    # the relevance vectors are training examples
    pool = torch.cat([x, z], 1)
    rv = torch.cat([mod.x_k, mod.z_k], 1)
    assert all(bool((pool == r).all(1).any()) for r in rv)
    mod, info = fit_regressor(xh, z, x, observation_only=True, C="identity", **common)
    assert mod.observation_only and bool((mod.C == 0).all()) and info["C_mode"] == "zero"


def test_fit_regressor_exception():
    x = torch.randn(10, 3, dtype=torch.float64)
    z = torch.rand(10, 4, dtype=torch.float64)
    with pytest.raises(ValueError, match="'z'"):
        fit_regressor(x, z[:-1], x, beta_x=1.0, beta_z=1.0, nu=1.0)
    with pytest.raises(ValueError, match="'C'"):
        fit_regressor(x, z, x, beta_x=1.0, beta_z=1.0, nu=1.0, C="full")
    with pytest.raises(ValueError, match="'C'"):
        fit_regressor(x, z, x, beta_x=1.0, beta_z=1.0, nu=1.0, C=1.5)
    with pytest.raises(ValueError, match="'centres'"):
        fit_regressor(x, z, x, beta_x=1.0, beta_z=1.0, nu=1.0, centres=0)
    with pytest.raises(ValueError, match="'beta_x'"):
        fit_regressor(x, z, x, beta_x=torch.ones(2), beta_z=1.0, nu=1.0)
    with pytest.raises(ValueError, match="'dynamics'"):
        make_training_pairs([x], [z], _zero_dynamics(2))
    with pytest.raises(ValueError, match="'z_seqs\\[0\\]'"):
        make_training_pairs([x], [z[:-1]], _zero_dynamics(3))
    with pytest.raises(ValueError, match="'extra_x_hat'"):
        make_training_pairs([x], [z], _zero_dynamics(3), extra_x_hat=[x, x])


def test_pairs_leave_the_callers_dynamics_alone():
    """Regression guard: an earlier version called dynamics.to(dtype) and so converted the caller's model."""
    x, z = ambiguous_sequence(12, 0.0, 0.1)
    dyn = _zero_dynamics(3)  # float64
    make_training_pairs([x.float()], [z.float()], dyn)
    assert dyn.A.dtype == torch.float64


def test_fit_regressor_normalised_refits_on_the_kept_set():
    """With normalise=True the returned module reproduces the weights' own least-squares fit on its basis."""
    from torchsil.learning.regressor_fit import fit_regressor
    g = torch.Generator().manual_seed(2)
    n, m, d = 300, 2, 3
    z = torch.rand(n, d, generator=g, dtype=torch.float64)
    x = torch.stack([torch.sin(4 * z[:, 0]), z[:, 1] ** 2], 1) * 10
    x_hat = x + 0.5 * torch.randn(n, m, generator=g, dtype=torch.float64)
    reg, info = fit_regressor(x_hat, z, x, beta_x=0.01, beta_z=10.0, nu=1.0, C=0.0, centres=80, normalise=True)
    assert reg.normalise and 0 < reg.num_relevance <= 80
    pred, act = reg(x_hat, z)
    assert float((pred - x).pow(2).mean().sqrt()) == pytest.approx(info["train_rms"], rel=1e-6)
    assert info["train_rms"] < 0.5 * float(x.std())


def test_fit_regressor_rounds_reach_the_bridge_fixed_point_of_the_module_basis():
    """rounds > 1 reruns the bridge on the basis normalised over the surviving columns until it keeps them all: a
    bridge fit on the returned module's own basis (normalised over its relevance set) then prunes nothing."""
    from torchsil.learning.bridge import fit_bridge
    from torchsil.learning.regressor import kernel_basis, kernel_log_activity
    g = torch.Generator().manual_seed(5)
    n, m, d = 400, 2, 3
    z = torch.rand(n, d, generator=g, dtype=torch.float64)
    x = torch.stack([torch.sin(4 * z[:, 0]), z[:, 1] ** 2], 1) * 10
    x_hat = x + 0.5 * torch.randn(n, m, generator=g, dtype=torch.float64)
    kw = dict(beta_x=0.01, beta_z=10.0, nu=1.0, C=0.0, centres=120, normalise=True)  # 6 rounds: 40 -> 33 kept
    one, info1 = fit_regressor(x_hat, z, x, **kw)
    many, info = fit_regressor(x_hat, z, x, rounds=10, **kw)
    assert [r["round"] for r in info1["rounds"]] == [0]
    rows = info["rounds"]
    assert rows[0] == info1["rounds"][0]  # round 0 is the single-round fit
    assert all(b["n_offered"] == a["n_kept"] for a, b in zip(rows, rows[1:]))
    assert 0 < many.num_relevance <= one.num_relevance
    assert rows[-1]["n_kept"] == rows[-1]["n_offered"] == many.num_relevance  # converged, not cut off
    # the fixed point, checked from outside with the plain bridge on the module's basis
    basis = kernel_basis(kernel_log_activity(x_hat, z, many.x_k, many.z_k, many.beta_x, many.beta_z), True)
    Phi = torch.cat([basis, torch.ones(n, 1, dtype=basis.dtype)], 1)
    keep = torch.zeros(Phi.shape[1], dtype=torch.bool)
    keep[-1] = True
    res = fit_bridge(Phi, x, 1.0, always_keep=keep)
    assert res.keep.numel() == Phi.shape[1]
    pred, _ = many(x_hat, z)
    assert float((pred - x).pow(2).mean().sqrt()) == pytest.approx(info["train_rms"], rel=1e-6)
    with pytest.raises(ValueError, match="'rounds'"):
        fit_regressor(x_hat, z, x, rounds=0, **kw)


@pytest.mark.parametrize("normalise", [False, True])
def test_shared_design_gives_the_same_fits(normalise):
    """A cross-validation grid through one kernel_design (its log-activations, and round 0's Gram matrix kept
    for the next fit of the same C form) gives exactly the fits that build everything themselves."""
    from torchsil.learning.regressor_fit import kernel_design
    xs, zs, dyn = _ambiguous_training()
    xh, z, x = make_training_pairs(xs, zs, dyn, n_jitter=1)
    bx = torch.full((3,), 0.01, dtype=torch.float64)
    design = kernel_design(xh, z, x, beta_x=bx, beta_z=5.0, centres=150, seed=2)
    assert design.log_phi.shape == (x.shape[0], 150) and not design.grams
    for C, nu, lin in [(0.0, 1.0, False), (0.0, 10.0, False), ("learned", 1.0, False), (0.5, 3.0, False),
                       ("learned", 10.0, False), (0.0, 3.0, True), ("learned", 3.0, True)]:
        kw = dict(beta_x=bx, beta_z=5.0, nu=nu, C=C, centres=150, seed=2, normalise=normalise, max_iter=20,
                  linear_z=lin)
        alone, info_a = fit_regressor(xh, z, x, **kw)
        shared, info_s = fit_regressor(xh, z, x, design=design, **kw)
        assert info_a["n_relevance"] == info_s["n_relevance"] and info_a["n_iter"] == info_s["n_iter"]
        for name, buf in alone.named_buffers():
            torch.testing.assert_close(dict(shared.named_buffers())[name], buf, rtol=1e-12, atol=1e-12, msg=name)
    # one Gram per C form and linear term
    assert set(design.grams) == {(False, normalise, False), (True, normalise, False), (False, normalise, True),
                                 (True, normalise, True)}


def test_shared_design_is_checked_against_the_fit():
    from torchsil.learning.regressor_fit import kernel_design
    xs, zs, dyn = _ambiguous_training()
    xh, z, x = make_training_pairs(xs, zs, dyn, n_jitter=1)
    design = kernel_design(xh, z, x, beta_x=0.01, beta_z=5.0, centres=50, seed=0)
    kw = dict(beta_x=0.01, beta_z=5.0, nu=1.0, C=0.0, centres=50, seed=0)
    with pytest.raises(ValueError, match="other training pairs"):
        fit_regressor(xh, z, x + 1.0, design=design, **kw)
    with pytest.raises(ValueError, match="beta_x"):
        fit_regressor(xh, z, x, design=design, **dict(kw, beta_x=0.02))
    with pytest.raises(ValueError, match="beta_z=5.0, not 6.0"):
        fit_regressor(xh, z, x, design=design, **dict(kw, beta_z=6.0))
    with pytest.raises(ValueError, match="seed"):
        fit_regressor(xh, z, x, design=design, **dict(kw, seed=1))
    with pytest.raises(ValueError, match="observation_only"):
        fit_regressor(xh, z, x, design=design, observation_only=True, **kw)
    with pytest.raises(ValueError, match="'centres'"):
        kernel_design(xh, z, x, beta_x=0.01, beta_z=5.0, centres=0)


def _linear_plus_bump(n=400, m=3, d=6, seed=4):
    """x = A z + b + a narrow bump: a map that is mostly linear in z, with a local part only kernels can carry."""
    g = torch.Generator().manual_seed(seed)
    z = torch.rand(n, d, generator=g, dtype=torch.float64)
    A = 10 * torch.randn(m, d, generator=g, dtype=torch.float64)
    bump = torch.exp(-20 * ((z[:, :2] - 0.5) ** 2).sum(1, keepdim=True))  # [n, 1]
    x = z @ A.T + 2.0 + 3 * bump * torch.ones(1, m, dtype=torch.float64)
    return z, x, A


@pytest.mark.parametrize("normalise", [False, True])
def test_linear_z_matches_a_dense_least_squares_on_the_kept_set(normalise):
    """The module's [kernels, L z, bias] are the ridge solution on [basis of the kept centres, z - mean z, 1]
    (solved densely here, one normal-equation system), and L z is evaluated by forward."""
    from torchsil.learning.regressor import kernel_basis, kernel_log_activity
    z, x, _ = _linear_plus_bump()
    ridge = 1e-3
    x_hat = torch.zeros_like(x)
    reg, info = fit_regressor(x_hat, z, x, beta_x=0.0, beta_z=5.0, nu=3.0, C=0.0, observation_only=True,
                              centres=120, normalise=normalise, linear_z=True, ridge=ridge)
    assert reg.uses_linear_z and info["linear_z"] and 0 < reg.num_relevance < 120
    log_phi = kernel_log_activity(None, z, None, reg.z_k, None, reg.beta_z, True)
    F = torch.cat([kernel_basis(log_phi, normalise), z - z.mean(0), torch.ones(len(z), 1, dtype=z.dtype)], 1)
    pred, _ = reg(x_hat, z)
    assert float((pred - x).pow(2).mean().sqrt()) == pytest.approx(info["train_rms"], rel=1e-9)
    if normalise:  # the refit on the kept set is exactly this dense solve
        G = F.T @ F
        W = torch.linalg.solve(G + ridge * torch.diag(G.diagonal()), F.T @ x)
        torch.testing.assert_close(pred, F @ W, rtol=1e-9, atol=1e-9)
    else:  # the bridge's own weights: at least as good a fit as the dense ridge on the same columns allows, +5 %
        W = torch.linalg.lstsq(F, x).solution
        assert info["train_rms"] <= 1.05 * float((F @ W - x).pow(2).mean().sqrt()) + 1e-3


def test_linear_z_keeps_fewer_kernels_on_a_mostly_linear_map():
    """Where the map is linear in z but for a local bump, the linear term takes the linear part: the bridge keeps
    fewer kernels for a better fit, and L is close to the true slope."""
    z, x, A = _linear_plus_bump()
    x_hat = torch.zeros_like(x)
    kw = dict(beta_x=0.0, beta_z=5.0, nu=3.0, C=0.0, observation_only=True, centres=200, normalise=True)
    plain, info_p = fit_regressor(x_hat, z, x, **kw)
    lin, info_l = fit_regressor(x_hat, z, x, linear_z=True, **kw)
    assert not plain.uses_linear_z and bool((plain.L == 0).all())
    assert lin.num_relevance < plain.num_relevance
    assert info_l["train_rms"] < info_p["train_rms"]
    assert float((lin.L - A).norm() / A.norm()) < 0.2
