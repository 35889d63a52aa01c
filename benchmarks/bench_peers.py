"""Cost of the peers stage of training: each peer's fit on N x d -> m pairs, one thread, against a ridge fit.

Run from the repository root:

    PYTHONPATH=. python benchmarks/bench_peers.py                     # N = 10000, d = 100, m = 31, cap 120 epochs
    PYTHONPATH=. python benchmarks/bench_peers.py --rows 20000 --max-epochs 300

The pairs are synthetic (z uniform in [0, 1]^d, x = 30 tanh(z W) with a random W), so the MLP's early stopping
ends where it ends on such data; the cap (``--max-epochs``, training's ``peer_mlp_max_epochs``) bounds the worst
case, and the script prints the time per epoch, so worst case = cap x time per epoch. The baseline measured in the
same run is the ridge peer's fit (8 dense solves), and every time is also printed as a ratio to it.
"""
from __future__ import annotations

import argparse
import time

import torch

from torchsil.learning.peers import fit_knn, fit_mlp, fit_ridge


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=10000)
    p.add_argument("--dim", type=int, default=100)
    p.add_argument("--out-dim", type=int, default=31)
    p.add_argument("--max-epochs", type=int, default=120)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    W = torch.randn(args.dim, args.out_dim, generator=g) / args.dim ** 0.5
    z = torch.rand(args.rows, args.dim, generator=g)
    zv = torch.rand(300, args.dim, generator=g)
    x, xv = 30 * torch.tanh(z @ W), 30 * torch.tanh(zv @ W)

    t = time.perf_counter()
    fit_ridge(z, x, zv, xv)
    ridge = time.perf_counter() - t
    t = time.perf_counter()
    knn, _ = fit_knn(z, x)
    knn.predict(zv)
    knn_s = time.perf_counter() - t
    t = time.perf_counter()
    _, info = fit_mlp(z, x, zv, xv, max_epochs=args.max_epochs)
    mlp = time.perf_counter() - t
    per_epoch = mlp / info["epochs"]
    print(f"pairs {args.rows} x {args.dim} -> {args.out_dim}, {args.threads} thread(s)")
    print(f"ridge fit (baseline)      {ridge:8.2f} s   1.00x")
    print(f"knn fit + 300 queries     {knn_s:8.2f} s   {knn_s / ridge:.2f}x")
    print(f"mlp fit                   {mlp:8.2f} s   {mlp / ridge:.2f}x   ({info['epochs']} epochs, best "
          f"{info['best_epoch']}, {per_epoch:.3f} s/epoch; cap {args.max_epochs}: worst case "
          f"{per_epoch * args.max_epochs:.0f} s)")


if __name__ == "__main__":
    main()
