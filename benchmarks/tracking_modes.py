"""The tracking modes of a trained model on its test sequence: eq.-5 error, heading RMS, frames per second.

    python benchmarks/tracking_modes.py --model runs/default/model.pt
    python benchmarks/tracking_modes.py --model runs/default/model.pt --examples 2000 0 --json /tmp/modes.json
    python benchmarks/tracking_modes.py --model runs/default/model.pt --quick   # smoke run: 4 rows, 500 examples

The data are the model's own (its ``train_config``: the training, validation and test sets rendered as training
rendered them, :func:`torchsil.training.data.render_sets`, from the dataset cache), described by the model's
descriptor. The hypothesis model is fitted here as the pipeline fits it
(:func:`torchsil.learning.hypothesis_model.fit_hypothesis_model` on the non-empty training pairs, noise scales on
the validation sequence), with all examples or a random subset (``--examples``), and attached to the model's
Tracker; every row runs :meth:`Tracker.track_observations` (frames/s: the whole call, candidates included, over
the test frames). Rows without "true init" start on their own (``init="auto"``). The baseline of the ratios is
the single-hypothesis tracker from the true first two poses, in the same run. Tables and reading:
docs/studies/tracking_study.md ("The tracking modes in the trackers").
"""
from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import harness
import torch

from torchsil.learning.hypothesis_model import fit_hypothesis_model
from torchsil.mocap.pose import angle_error
from torchsil.tracking.model_io import load_model, read_model_file
from torchsil.training.config import TrainConfig
from torchsil.training.data import describe, load_data, render_sets
from torchsil.training.evaluation import heading_rms

F32 = torch.float32
BASELINE = "single, true init"


def model_config(payload: dict) -> TrainConfig:
    """The TrainConfig a model was trained with (its ``train_config``; lists back to tuples, unknown keys dropped)."""
    saved = payload.get("train_config") or {}
    known = {f.name for f in fields(TrainConfig)}
    return TrainConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items() if k in known})


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=1, quick="single (true and auto init) and offline K = 10 with 500 examples")
    ap.add_argument("--model", type=Path, required=True, help="a trained model.pt")
    ap.add_argument("--examples", type=int, nargs="*", default=[2000, 4000, 0],
                    help="subset sizes of the training examples to compare (0: all)")
    args = ap.parse_args(argv)
    if not args.model.is_file():
        raise SystemExit(f"--model {args.model}: no such file")
    harness.set_threads(args.threads[0])
    report = harness.Report("tracking_modes", args)
    torch.manual_seed(0)
    tracker = load_model(args.model)
    cfg = model_config(read_model_file(args.model))
    data = load_data(cfg, progress=False)
    renders = render_sets(cfg, data, progress=False)
    with torch.no_grad():
        z_train, z_val, z_test = (describe(tracker.descriptor, s) for s in (renders.train, renders.val, renders.test))
    keep = ~renders.train.empty
    z_train, x_train = z_train[keep], renders.train.x.to(F32)[keep]
    x_test = renders.test.x.double()
    empty_test = renders.test.empty
    init = x_test[:2].to(F32)
    group = f"test sequence {cfg.test} ({len(z_test)} frames), model {args.model}"

    def run(name, **kw):
        res, dt = harness.timed(tracker.track_observations, z_test, empty_test, **kw)
        x = res.x.double()
        report.add(name, angle_error(x, x_test), "° (eq. 5)", group=group, baseline=None if name == BASELINE
                   else BASELINE, heading_rms=heading_rms(x, x_test), frames_per_s=len(z_test) / dt)
        print(f"  {name}: {angle_error(x, x_test):.2f} deg ({dt:.1f} s)", flush=True)

    run(BASELINE, init=init, mode="single")
    run("single, auto init", init="auto", mode="single")
    sizes = [n if n > 0 else int(keep.sum()) for n in ([500] if args.quick else args.examples)]
    for n in sizes:
        (model, diag), t_fit = harness.timed(fit_hypothesis_model, z_train, x_train, z_val, renders.val.x.to(F32),
                                             data.codec, tracker.dynamics, max_examples=n, seed=0)
        print(f"hypothesis model, {n} examples: fitted in {t_fit:.1f} s, {diag}", flush=True)
        tracker.hypothesis_model = model
        if args.quick:
            run(f"offline K=10, {n} examples", mode="offline", hypotheses=10)
            continue
        full = n == max(sizes)
        for K in ((10, 20, 40) if full else (20,)):
            run(f"offline K={K}, {n} examples", mode="offline", hypotheses=K)
        if full:
            run("offline K=20, true init", init=init, mode="offline", hypotheses=20)
            for K in (20, 100):
                run(f"online K={K} (lag 10), {n} examples", mode="online", hypotheses=K)
            run("online K=20 (lag 10), true init", init=init, mode="online", hypotheses=20)
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
