"""Training view grids against the test's headings (issue 10): the offline tracker's error for grids of training
views, fixed or swept (``TrainConfig.view_sweep``), with one model's descriptor and dynamics held fixed.

    OMP_NUM_THREADS=1 python studies/view_grids/view_grids.py --model runs/default/model.pt \
        --grids 8 8@22.5 12 12@15 16 --sweep 0 1

A grid ``N@OFFSET`` is N evenly spaced azimuths starting at OFFSET degrees (the default's is ``N@0``, the test's
azimuth). For each grid and sweep the default training motions are rendered (the render cache keeps them), described
with ``--model``'s descriptor, and the hypothesis model is fitted on them
(:func:`torchsil.learning.hypothesis_model.fit_hypothesis_model`, noise scales on the validation sequence, the
model's dynamics); the validation and test sequences are then tracked in the offline mode from an automatic start
(:func:`torchsil.runtime.sequence.track_offline`, K = 20). Only the examples change between rows, so the rows
show how much the test error depends on where the grid's views fall against the test's headings.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch
from tqdm.auto import tqdm

from torchsil.learning.hypothesis_model import fit_hypothesis_model
from torchsil.mocap.pose import angle_error
from torchsil.render.camera import Camera
from torchsil.render.dataset import SequenceSpec, build_silhouette_set
from torchsil.runtime.sequence import DEFAULT_HYPOTHESES, OFFLINE_REFINE, track_offline
from torchsil.tracking.model_io import load_model
from torchsil.training.config import TrainConfig
from torchsil.training.data import describe, load_data
from torchsil.training.domain_gap import training_specs


def parse_grid(text: str) -> list[float]:
    """``"N"`` or ``"N@OFFSET"`` → N evenly spaced azimuths (degrees) from OFFSET."""
    n, _, off = text.partition("@")
    try:
        n_views, offset = int(n), float(off or 0.0)
    except ValueError:
        raise SystemExit(f"--grids: expected N or N@OFFSET (e.g. 12@15), got {text!r}") from None
    if n_views < 1:
        raise SystemExit(f"--grids: N must be at least 1, got {text!r}")
    return [offset + 360.0 * i / n_views for i in range(n_views)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", required=True, help="a trained model.pt (its descriptor and dynamics are used)")
    p.add_argument("--grids", nargs="+", default=["8", "8@22.5", "12", "12@15", "16"])
    p.add_argument("--sweep", nargs="+", type=float, default=[0.0, 1.0], help="view_sweep values to compare")
    p.add_argument("--hypotheses", type=int, default=DEFAULT_HYPOTHESES)
    p.add_argument("--refine", type=int, default=OFFLINE_REFINE, help="iterations of the offline path's refinement")
    args = p.parse_args(argv)
    tracker = load_model(args.model)
    base = TrainConfig()
    data = load_data(base, progress=False)
    camera = Camera(image_size=(base.image_size, base.image_size))
    kw = dict(camera=camera, n_points=base.n_points, progress=False)
    val = build_silhouette_set([SequenceSpec(data.val, base.val_azimuth_deg)], data.codec, desc="val", **kw)
    test = build_silhouette_set([SequenceSpec(data.test, base.val_azimuth_deg)], data.codec, desc="test", **kw)
    z_val, z_test = describe(tracker.descriptor, val), describe(tracker.descriptor, test)
    rows = []
    jobs = [(g, s) for g in args.grids for s in args.sweep]
    for grid, sweep in tqdm(jobs, desc="grids", unit="grid"):
        t0 = time.perf_counter()
        views = parse_grid(grid)
        cfg = replace(base, view_sweep=sweep)
        train = build_silhouette_set(training_specs(cfg, data.train, views), data.codec, desc="train", **kw)
        keep = ~train.empty
        model, _ = fit_hypothesis_model(describe(tracker.descriptor, train)[keep], train.x[keep].float(), z_val,
                                        val.x.float(), data.codec, tracker.dynamics)
        tables = model.tables(tracker.dynamics)
        errs = {}
        for name, z, s in (("val", z_val, val), ("test", z_test, test)):
            zn = z.double().numpy()
            x, _ = track_offline(tables, zn, np.zeros(len(zn), bool), np.zeros((len(zn), s.x.shape[1])),
                                 hypotheses=args.hypotheses, refine=args.refine)
            errs[name] = angle_error(torch.as_tensor(x), s.x.double())
        rows.append((grid, sweep, len(train), errs["val"], errs["test"], time.perf_counter() - t0))
        tqdm.write(f"  {grid:>8} sweep {sweep:g}: val {errs['val']:.2f} deg, test {errs['test']:.2f} deg")
    print(f"\nOffline tracker (K = {args.hypotheses}, refine {args.refine}, automatic start), descriptor and dynamics "
          f"of {args.model}:")
    print("| grid | view sweep | training silhouettes | validation (°) | test (°) |")
    print("|---|---|---|---|---|")
    for grid, sweep, n, ev, et, _ in rows:
        print(f"| {grid} | {sweep:g} | {n:,} | {ev:.2f} | {et:.2f} |")
    for s in args.sweep:
        tests = [r[4] for r in rows if r[1] == s]
        print(f"view sweep {s:g}: test error over the grids {min(tests):.2f}-{max(tests):.2f} deg "
              f"(spread {max(tests) - min(tests):.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
