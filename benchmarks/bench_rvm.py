"""KernelRVR (bridge training, paper fig. 4) side by side with other RVM regressors.

    python benchmarks/bench_rvm.py --threads 2        # about 3 minutes on 2 cores, more on one
    python benchmarks/bench_rvm.py --draws 3 --peer-outputs 2 --emrvr-outputs 0 --json /tmp/rvm.json
    python benchmarks/bench_rvm.py --quick            # smoke run: 2 draws, A&T at 400 examples, one sparse problem

Peers, used where they install and import (``pip install fastrvm sklearn-rvm``, e.g. ``pip install --target
/tmp/peers fastrvm`` and ``PYTHONPATH=/tmp/peers``), otherwise listed as skipped:
- ``fastrvm.RVR``: Tipping & Faul's fast marginal-likelihood RVM (C++ SparseBayes), single output;
- ``sklearn_rvm.EMRVR``: the original EM re-estimation RVM (Tipping 2001), single output.

Problems:
1. Tipping's sinc (JMLR 2001, table): 100 points uniform in [-10, 10], y = sin|x|/|x| + N(0, 0.1^2); RMS against
   the noise-free sinc on 1,000 points, averaged over draws. Gaussian kernel exp(-0.1 (x - x')^2) for everyone.
2. An A&T-shaped problem (paper §5): 2,000 training examples of 100-D histogram-like inputs (soft histograms that
   sum to 1) and 55 outputs in degrees, generated from a latent gait phase and heading; 1,000 test examples.
   Gaussian kernel with gamma = 1 / (100 * Var(z)) ("scale") for everyone. KernelRVR fits all 55 outputs
   at once with one shared relevance set; the single-output peers fit one model per output, on the first
   ``--peer-outputs`` outputs only (a full run of 55 would take about an hour for EMRVR); their vectors are
   counted as the union over the outputs they fitted (and the mean per output), their time as measured and
   extrapolated linearly to 55 outputs. Errors are RMS in degrees, averaged over the outputs in that row.
3. Defaults on generated sparse problems (:func:`sparse_problem`): the tracker-shaped one (1,000 histogram-like
   100-D inputs, 55 outputs from 40 true centres plus noise 5 % of the target's sd, kernel width set so that the
   median kernel value is 1/20) that ``nu = M sigma2 / 2`` with the ridge noise estimate did not prune (1,000 of
   1,000 kept), and variations it was not tuned on (other output counts, noise, input dimension, centre count,
   inputs with a latent structure), plus a 1-D Friedman-like curve. KernelRVR with every default except gamma;
   RMS against the noise-free target, as a fraction of the target's sd; fastrvm on the first outputs.

The baseline of every table, fitted in the same run on the same draws: ``ridge, full basis`` (step 0 of the bridge
algorithm alone, ``nu = 0``: every training point kept); each error and fit time is also given as a ratio to it.
KernelRVR uses ``nu = 'auto'`` (``nu = sigma2 M (1 + ln M) / 2`` with sigma2 re-estimated from the sparse fits) and
the bias column always kept. Peer times for 55 outputs are extrapolated linearly from the outputs they fitted.
The tables and their reading: docs/studies/rvm_benchmark.md.
"""
from __future__ import annotations

import math
import warnings

import harness
import numpy as np
import torch

from torchsil.learning.rvr import KernelRVR


def sinc_draw(seed: int, n: int = 100, noise: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-10, 10, n)
    return x[:, None], np.sinc(x / np.pi) + noise * rng.standard_normal(n)


def at_problem(n: int, seed: int, m: int = 55, d: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """(z [n, d] soft histograms, x [n, m] degrees) from a latent (gait phase, heading) on a torus."""
    rng = np.random.default_rng(seed)
    ph, hd = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    lat = np.stack([np.cos(ph), np.sin(ph), np.cos(hd), np.sin(hd), np.cos(2 * ph), np.sin(2 * ph)], 1)
    fixed = np.random.default_rng(1234)  # the same "body" for train and test
    Wx, Wz = 10.0 * fixed.standard_normal((6, m)), 1.5 * fixed.standard_normal((6, d))
    x = lat @ Wx + 2.0 * rng.standard_normal((n, m))
    logits = lat @ Wz + 0.3 * rng.standard_normal((n, d))
    z = np.exp(logits - logits.max(1, keepdims=True))
    return z / z.sum(1, keepdims=True), x


def sparse_problem(n: int, seed: int, m: int = 55, d: int = 100, centres: int = 40, noise: float = 0.05,
                   latent: bool = False):
    """(Z [n, d], Y [n, m], Z_test [n, d], F_test [n, m] noise free, gamma, sd): Y = K(Z, C) W + noise.

    Inputs are soft histograms (softmax of Gaussian logits; with ``latent``, logits from a 6-D gait-like
    latent as :func:`at_problem`), the ``centres`` rows C are drawn from the training inputs, W ~ N(0, 1),
    gamma makes the median kernel value between training inputs 1/20, the noise sd is ``noise`` times the
    sd of the noise-free targets.
    """
    rng = np.random.default_rng(seed)
    Wz = 1.5 * rng.standard_normal((6, d))

    def draw(k):
        ph, hd = rng.uniform(0, 2 * np.pi, k), rng.uniform(0, 2 * np.pi, k)
        lat = np.stack([np.cos(ph), np.sin(ph), np.cos(hd), np.sin(hd), np.cos(2 * ph), np.sin(2 * ph)], 1)
        logits = lat @ Wz + 0.3 * rng.standard_normal((k, d)) if latent else rng.standard_normal((k, d))
        z = np.exp(logits - logits.max(1, keepdims=True))
        return z / z.sum(1, keepdims=True)

    Z, Zt = draw(n), draw(n)
    C = Z[rng.choice(n, centres, replace=False)]
    sq = ((Z[:, None] - Z[None]) ** 2).sum(-1)
    gamma = math.log(20.0) / float(np.median(sq[np.triu_indices(n, 1)]))
    W = rng.standard_normal((centres, m))
    F, Ft = (np.exp(-gamma * ((A[:, None] - C[None]) ** 2).sum(-1)) @ W for A in (Z, Zt))
    sd = float(F.std())
    return Z, F + noise * sd * rng.standard_normal(F.shape), Zt, Ft, gamma, sd


def friedman_1d(n: int, seed: int, noise: float = 0.3):
    """A 1-D Friedman-like curve 10 sin(pi x) + 20 (x - 0.5)^2 on [0, 1], noise ``noise`` x its sd; test grid."""
    rng = np.random.default_rng(seed)
    f = lambda x: 10 * np.sin(np.pi * x) + 20 * (x - 0.5) ** 2  # noqa: E731
    x, xt = rng.uniform(0, 1, n), np.linspace(0, 1, 1000)
    sd = float(f(x).std())
    return x[:, None], f(x) + noise * sd * rng.standard_normal(n), xt[:, None], f(xt)[:, None], 20.0, sd


SPARSE_PROBLEMS = {  # name: (generator, kwargs, true centres or None)
    "tracker-shaped: 1000 x 100-D, 55 outputs, 40 centres, noise 5 %": (sparse_problem, dict(n=1000, seed=0), 40),
    "10 outputs": (sparse_problem, dict(n=1000, seed=1, m=10), 40),
    "3 outputs": (sparse_problem, dict(n=1000, seed=5, m=3), 40),
    "noise 20 %, 50-D": (sparse_problem, dict(n=1000, seed=2, d=50, noise=0.2), 40),
    "600 inputs, 60 centres": (sparse_problem, dict(n=600, seed=6, centres=60), 60),
    "latent-structured inputs": (sparse_problem, dict(n=1000, seed=3, latent=True), 40),
    "Friedman-like 1-D, 200 points, noise 30 %": (friedman_1d, dict(n=200, seed=4), None),
}


def bench_sparse(report: harness.Report, peers: dict, peer_outputs: int, problems: dict) -> None:
    group = "generated sparse problems: RMS vs the noise-free target / target sd"
    for name, (make, kw, true_k) in problems.items():
        Z, Y, Zt, Ft, gamma, sd = make(**kw)
        Y2 = Y if Y.ndim == 2 else Y[:, None]
        Zt_ = torch.as_tensor(Zt)
        ridge, t_ridge = harness.timed(KernelRVR(gamma=gamma, nu=0.0).fit, torch.as_tensor(Z), torch.as_tensor(Y2))
        m, t = harness.timed(KernelRVR(gamma=gamma).fit, torch.as_tensor(Z), torch.as_tensor(Y2))
        err = float(np.sqrt(np.mean((m.predict(Zt_).numpy() - Ft) ** 2)))
        err_ridge = float(np.sqrt(np.mean((ridge.predict(Zt_).numpy() - Ft) ** 2)))
        report.add(f"{name}: ridge, full basis", err_ridge / sd, "RMS / sd", group=group, n=len(Z), outputs=Y2.shape[1],
                   kept=ridge.relevance_.numel(), fit_s=t_ridge)
        peer = ""
        make_peer = peers.get("fastrvm RVR")
        if make_peer is not None and peer_outputs > 0:
            k = min(peer_outputs, Y2.shape[1])
            errs, union = [], set()
            for j in range(k):
                p = _fit_peer(make_peer(gamma), Z, Y2[:, j])
                errs.append(float(np.sqrt(np.mean((p.predict(Zt) - Ft[:, j]) ** 2))))
                union |= set(np.asarray(p.relevance_).tolist())
            mine = float(np.sqrt(np.mean((m.predict(Zt_).numpy()[:, :k] - Ft[:, :k]) ** 2)))
            peer = (f"first {k}: fastrvm {float(np.sqrt(np.mean(np.square(errs)))) / sd:.4f} ({len(union)} "
                    f"vectors), KernelRVR {mine / sd:.4f}")
        report.add(f"{name}: KernelRVR", err / sd, "RMS / sd", group=group, baseline=f"{name}: ridge, full basis",
                   n=len(Z), outputs=Y2.shape[1], true_centres=true_k or "", kept=m.relevance_.numel(), fit_s=t,
                   noise_rounds=len(m.noise_path_), fastrvm=peer)
        print(f"{name}: {m.relevance_.numel()} kept, RMS / sd {err / sd:.4f} {peer}", flush=True)


def _peers() -> tuple[dict, list[str]]:
    peers, skipped = {}, []
    try:
        from fastrvm import RVR

        peers["fastrvm RVR"] = lambda gamma: RVR(kernel="rbf", gamma=gamma, fit_intercept=True)
    except Exception as e:  # not installed, or its extension does not load
        skipped.append(f"fastrvm ({type(e).__name__}: {e})")
    try:
        from sklearn_rvm import EMRVR

        peers["sklearn-rvm EMRVR"] = lambda gamma: EMRVR(kernel="rbf", gamma=gamma)
    except Exception as e:
        skipped.append(f"sklearn-rvm ({type(e).__name__}: {e})")
    return peers, skipped


def _fit_peer(model, X, y):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(X, y)  # sklearn-rvm's fit returns None, so keep the object
    return model


def bench_sinc(report: harness.Report, draws: int, peers: dict) -> None:
    xt = np.linspace(-10, 10, 1000)[:, None]
    yt = np.sinc(xt[:, 0] / np.pi)
    rows = {name: dict(err=[], vec=[], t=[]) for name in ["ridge, full basis", "KernelRVR (bridge)", *peers]}
    X, y = sinc_draw(10_000)  # warm-up: first-call costs (imports, thread pools) are not fit time
    KernelRVR(gamma=0.1).fit(X, y)
    for make in peers.values():
        _fit_peer(make(0.1), X, y)
    for seed in range(draws):
        X, y = sinc_draw(seed)
        for name in rows:
            if name == "KernelRVR (bridge)":
                m, t = harness.timed(KernelRVR(gamma=0.1).fit, X, y)
                vec = m.relevance_.numel()
            elif name == "ridge, full basis":
                m, t = harness.timed(KernelRVR(gamma=0.1, nu=0.0).fit, X, y)
                vec = m.relevance_.numel()
            else:
                m, t = harness.timed(_fit_peer, peers[name](0.1), X, y)
                vec = len(m.relevance_)
            rows[name]["err"].append(float(np.sqrt(np.mean((np.asarray(m.predict(xt)) - yt) ** 2))))
            rows[name]["vec"].append(vec)
            rows[name]["t"].append(t)
    group = f"Tipping's sinc (100 points, noise 0.1, {draws} draws): RMS vs the true sinc on 1,000 points"
    for name, r in rows.items():
        report.add(name, float(np.mean(r["err"])), "RMS", group=group,
                   baseline=None if name == "ridge, full basis" else "ridge, full basis",
                   sd_over_draws=float(np.std(r["err"])), vectors=float(np.mean(r["vec"])),
                   fit_s=float(np.mean(r["t"])))
    report.note("Tipping 2001 (published, sinc): RVM 0.0326 RMS with 6.7 vectors, SVM 0.0378 with 45.2.")


def bench_at(report: harness.Report, peer_outputs: int, emrvr_outputs: int, peers: dict, n_train: int) -> None:
    Z, X = at_problem(n_train, 0)
    Zt, Xt = at_problem(n_train // 2, 1)
    gamma = 1.0 / (Z.shape[1] * Z.var())
    group = (f"A&T-shaped problem ({n_train:,} x 100-D histograms -> 55 outputs in degrees; {n_train // 2:,} test): "
             f"RMS ° over the first {peer_outputs} outputs")
    for name, nu in (("ridge, full basis", 0.0), ("KernelRVR (bridge)", "auto")):
        m, t = harness.timed(KernelRVR(gamma=gamma, nu=nu).fit, torch.as_tensor(Z, dtype=torch.float32),
                             torch.as_tensor(X, dtype=torch.float32))
        err = np.sqrt(np.mean((m.predict(torch.as_tensor(Zt, dtype=torch.float32)).numpy() - Xt) ** 2, 0))  # [55]
        note = f"{m.n_iter_} iterations" + ("" if m.converged_ or nu == 0.0 else ", max_iter")
        report.add(name, float(err[:peer_outputs].mean()), "RMS °", group=group,
                   baseline=None if nu == 0.0 else "ridge, full basis", outputs="55 (joint)",
                   rms_all_55=float(err.mean()), vectors=m.relevance_.numel(), fit_s=t, fit_s_55_outputs=t, note=note)
    for name, make in peers.items():
        k = emrvr_outputs if "EMRVR" in name else peer_outputs
        if k == 0:
            continue
        errs, union, per = [], set(), []

        def fit_all():
            for j in range(k):
                m = _fit_peer(make(gamma), Z, X[:, j])
                errs.append(float(np.sqrt(np.mean((m.predict(Zt) - Xt[:, j]) ** 2))))
                union.update(np.asarray(m.relevance_).tolist())
                per.append(len(m.relevance_))

        _, t = harness.timed(fit_all)
        report.add(name, float(np.mean(errs)), "RMS °", group=group, baseline="ridge, full basis",
                   outputs=f"first {k}, one model each", rms_all_55=float("nan"), vectors=len(union),
                   fit_s=t, fit_s_55_outputs=t * 55 / k,
                   note="" if k == peer_outputs else f"only {k} output(s): compare with care")


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=1, quick="2 sinc draws, the A&T problem at 400 examples, one generated "
                        "sparse problem, no EMRVR (a smoke run; the figures are not the release's)")
    ap.add_argument("--draws", type=int, default=10, help="sinc draws to average")
    ap.add_argument("--at-examples", type=int, default=2000, help="training examples of the A&T-shaped problem")
    ap.add_argument("--peer-outputs", type=int, default=5, help="A&T outputs fitted by fastrvm (one model each)")
    ap.add_argument("--emrvr-outputs", type=int, default=1, help="A&T outputs fitted by EMRVR (~75 s each)")
    ap.add_argument("--sparse-peer-outputs", type=int, default=2,
                    help="outputs fastrvm fits on each generated sparse problem (0: none; slow on 1,000 points)")
    args = ap.parse_args(argv)
    problems = SPARSE_PROBLEMS
    if args.quick:
        args.draws, args.at_examples, args.peer_outputs, args.emrvr_outputs = 2, 400, 2, 0
        args.sparse_peer_outputs = 0
        problems = dict(list(SPARSE_PROBLEMS.items())[-1:])  # the 1-D curve: 200 points
    harness.set_threads(args.threads[0])
    report = harness.Report("bench_rvm", args)
    peers, skipped = _peers()
    bench_sinc(report, args.draws, peers)
    print("sinc done", flush=True)
    bench_at(report, args.peer_outputs, args.emrvr_outputs, peers, args.at_examples)
    print("A&T done", flush=True)
    bench_sparse(report, peers, args.sparse_peer_outputs, problems)
    report.note("Peers skipped: " + ("; ".join(skipped) if skipped else "none"))
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
