"""The tracking modes (issue 10) of a trained model on the default test sequence: error, heading RMS, frames/s.

Run (bounded, one thread; the machine is shared):

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=. timeout 1500 python benchmarks/tracking_modes.py \
        --model /work/runs/baseline/model.pt

The data and descriptors are ``benchmarks/tracking_study.py``'s (the training pipeline's default train /
validation / test sets, z cached). The hypothesis model is fitted here as the pipeline should
(:func:`torchsil.learning.hypothesis_model.fit_hypothesis_model` on the non-empty training pairs, noise scales on
the validation sequence), with all examples or a random subset (``--examples``), and attached to the model's
Tracker; every row runs :meth:`Tracker.track_observations` (frames/s: the whole call, candidates included, over
the test frames). Rows without "true init" start on their own (``init="auto"``).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from tracking_study import heading_rms, load_study_data
from torchsil.learning.hypothesis_model import fit_hypothesis_model
from torchsil.mocap.pose import angle_error

F32 = torch.float32


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="/work/runs/baseline/model.pt")
    ap.add_argument("--cache", default=str(Path.home() / ".cache" / "torchsil"))
    ap.add_argument("--examples", type=int, nargs="*", default=[2000, 4000, 0],
                    help="subset sizes of the training examples to compare (0: all)")
    args = ap.parse_args()
    torch.manual_seed(0)
    codec, train, val, test, tracker, zs = load_study_data(args.model, args.cache)
    if tracker is None:
        raise SystemExit(f"--model {args.model!r}: no model file")
    keep = ~train.empty
    z_train, x_train = zs["train"][keep], train.x.to(F32)[keep]
    z_test, x_test = zs["test"], test.x.to(F32)
    empty_test = test.empty
    init = x_test[:2]
    rows = []

    def run(name, **kw):
        t0 = time.perf_counter()
        res = tracker.track_observations(z_test, empty_test, **kw)
        dt = time.perf_counter() - t0
        x = res.x.double()
        rows.append((name, angle_error(x, x_test.double()), heading_rms(x, x_test.double()), len(z_test) / dt))
        print(f"  {name}: {rows[-1][1]:.2f} deg ({dt:.1f} s)", flush=True)

    run("single, true init", init=init, mode="single")
    run("single, auto init", init="auto", mode="single")
    sizes = [n if n > 0 else int(keep.sum()) for n in args.examples]
    for n in sizes:
        t0 = time.perf_counter()
        model, diag = fit_hypothesis_model(z_train, x_train, zs["val"], val.x.to(F32), codec, tracker.dynamics,
                                           max_examples=n, seed=0)
        print(f"hypothesis model, {n} examples: fitted in {time.perf_counter() - t0:.1f} s, {diag}", flush=True)
        tracker.hypothesis_model = model
        full = n == max(sizes)
        for K in ((10, 20, 40) if full else (20,)):
            run(f"offline K={K}, {n} examples", mode="offline", hypotheses=K)
        if full:
            run("offline K=20, true init", init=init, mode="offline", hypotheses=20)
            for K in (20, 100):
                run(f"online K={K} (lag 10), {n} examples", mode="online", hypotheses=K)
            run("online K=20 (lag 10), true init", init=init, mode="online", hypotheses=20)
    print(f"\ndefault test sequence ({len(z_test)} frames), model {args.model}\n")
    print(f"| {'mode':<36} | eq.-5 error (deg) | heading RMS (deg) | frames/s |")
    print("|---|---|---|---|")
    for name, e, h, fps in rows:
        print(f"| {name:<36} | {e:.2f} | {h:.1f} | {fps:.0f} |")


if __name__ == "__main__":
    main()
