"""Cost of the peers stage of training: each peer's fit on N x d -> m pairs, one thread, against a ridge fit.

    python benchmarks/bench_peers.py                     # N = 10000, d = 100, m = 31, cap 120 epochs
    python benchmarks/bench_peers.py --rows 20000 --max-epochs 300
    python benchmarks/bench_peers.py --quick             # smoke run: N = 1000, cap 5 epochs

The pairs are synthetic (z uniform in [0, 1]^d, x = 30 tanh(z W) with a random W), so the MLP's early stopping
ends where it ends on such data; the cap (``--max-epochs``, training's ``peer_mlp_max_epochs``) bounds the worst
case, and the script prints the time per epoch, so worst case = cap x time per epoch. The baseline measured in the
same run is the ridge peer's fit (8 dense solves), and every time is also printed as a ratio to it. Each fit runs
``--repeats`` times (default 1: the MLP's fit takes a while), interleaved; the best is reported.
"""
from __future__ import annotations

import harness
import torch

from torchsil.learning.peers import fit_knn, fit_mlp, fit_ridge


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=1, quick="N = 1000, cap 5 epochs")
    ap.add_argument("--rows", type=int, default=10000)
    ap.add_argument("--dim", type=int, default=100)
    ap.add_argument("--out-dim", type=int, default=31)
    ap.add_argument("--max-epochs", type=int, default=120)
    args = ap.parse_args(argv)
    if args.quick:
        args.rows, args.max_epochs, args.repeats = 1000, 5, 1
    harness.set_threads(args.threads[0])
    report = harness.Report("bench_peers", args)
    g = torch.Generator().manual_seed(0)
    W = torch.randn(args.dim, args.out_dim, generator=g) / args.dim ** 0.5
    z = torch.rand(args.rows, args.dim, generator=g)
    zv = torch.rand(300, args.dim, generator=g)
    x, xv = 30 * torch.tanh(z @ W), 30 * torch.tanh(zv @ W)
    epochs = {}

    def knn():
        model, _ = fit_knn(z, x)
        model.predict(zv)

    def mlp():
        _, info = fit_mlp(z, x, zv, xv, max_epochs=args.max_epochs)
        epochs.update(info)

    t = harness.measure({"ridge fit": lambda: fit_ridge(z, x, zv, xv), "knn fit + 300 queries": knn, "mlp fit": mlp},
                        repeats=args.repeats, warmup=0)
    report.add("ridge fit", t["ridge fit"].best, "s")
    report.add("knn fit + 300 queries", t["knn fit + 300 queries"].best, "s", baseline="ridge fit")
    per_epoch = t["mlp fit"].best / epochs["epochs"]
    report.add("mlp fit", t["mlp fit"].best, "s", baseline="ridge fit", epochs=epochs["epochs"],
               best_epoch=epochs["best_epoch"], s_per_epoch=per_epoch)
    report.add(f"mlp worst case ({args.max_epochs} epochs)", per_epoch * args.max_epochs, "s", baseline="ridge fit")
    report.note(f"pairs {args.rows} x {args.dim} -> {args.out_dim}, {args.threads[0]} thread(s)")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
