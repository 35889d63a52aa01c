"""The selection data of training: what every hyperparameter and every shipping decision is scored on.

``selection_split``   the validation windows and the held-out stretches of the training motions, and the training
                      data less the held-out frames → :class:`SelectionData` (of :class:`SelectionWindow`)
``held_out_frames``   which frames of one training motion are held out (the end of the motion, or of every cycle)
``val_window_starts`` the validation windows' start frames
``window_error``      the eq.-5 error of an estimate of one window (its first two frames given)
``selection_score``   the selection error of a competitor: mean(val-window mean, held-out-window mean)
``training_runs``     the training sequences cut where a row mask leaves frames out
``mask_runs``         the maximal runs of True in a mask

Why this data (issue 10). Hyperparameters used to be chosen on the closed-loop error over the validation sequence
alone, and a validation walk that does not turn did not warn of a joint model that fails on turns. The selection
data is now the validation windows AND held-out frames of the training motions: the last ``holdout_fraction``
(default 20 %) of every training motion, in all its rendered views (the views of a motion are one group: what is
held out of one view is held out of all), is left out of the regressor fits of the search and tracked closed-loop,
from its true first two poses, at ``holdout_views`` camera azimuths (windows of at most ``val_window`` frames). A
looping clip repeated with ``:xN`` holds out the last ``holdout_fraction`` of every cycle instead
(:func:`held_out_frames`): its last 20 % of frames would repeat poses of its earlier cycles, and a kNN peer would
then match them exactly. A trial's *selection error* is the mean of the validation windows' mean eq.-5 error and
the held-out windows' mean (the user's validation sequence weighs as much as all the hold-outs). The chosen setting
is then refitted on everything. Why held-out stretches and not leave-one-motion-out: one fit per trial instead of
one per motion (5x the search's cost on the default data, past the 10-minute budget), and a held-out stretch is
motion the fit has not seen, tracked exactly as at run time. Its limits: the dynamics (a linear model, λ by
validation) are fitted on all training frames; the held-out stretches of a short loop are short (on the default
DeepMimic clips, 5-8 frames per cycle: a one-step test more than a drift test, which the validation windows still
are); a motion unlike every other training motion (the only run) is not tested as a whole motion.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import torch
from torch import Tensor

from torchsil._checks import check_param
from torchsil.mocap.pose import angle_error
from torchsil.mocap.sources import parse_spec
from torchsil.training.config import TrainConfig, check_config
from torchsil.training.data import Features

__all__ = ["SelectionWindow", "SelectionData", "selection_split", "held_out_frames", "val_window_starts",
           "window_error", "selection_score", "training_runs", "mask_runs"]


@dataclass(frozen=True)
class SelectionWindow:
    """One stretch of the selection data, tracked from its true first two poses.

    ``group``: ``"val"`` (the validation sequence) or ``"holdout"`` (a held-out stretch of a training motion).

    Shape:
        z [T, d], x [T, m], T >= 3.
    """

    name: str
    group: str
    z: Tensor = field(repr=False)
    x: Tensor = field(repr=False)


@dataclass(frozen=True)
class SelectionData:
    """The selection data (module docstring): the windows, and the training data less the held-out frames.

    ``fit_xs`` / ``fit_zs``: the training sequences in pieces outside their held-out frames; ``fit_rows``:
    Tensor[N] bool over the training rows (``Features.x_train``), True where a row is in the selection split.
    """

    method: str
    windows: list[SelectionWindow]
    fit_xs: list[Tensor] = field(repr=False)
    fit_zs: list[Tensor] = field(repr=False)
    fit_rows: Tensor = field(repr=False)

    def describe(self) -> list[dict]:
        """One row per window: name, group, frames."""
        return [{"name": w.name, "group": w.group, "frames": int(w.x.shape[0])} for w in self.windows]


def window_error(x_est: Tensor, window: SelectionWindow) -> float:
    """The eq.-5 error of an estimate of a window; its first two frames are the true poses (as a tracker gets them)."""
    x_est = x_est.clone()
    x_est[:2] = window.x[:2].to(x_est)
    return angle_error(x_est, window.x.to(x_est))


def selection_score(windows: Sequence[SelectionWindow], errors: Sequence[float]) -> float:
    """The selection error: the mean of the validation windows' mean error and the held-out windows' mean error
    (either part alone when the other is empty)."""
    parts = []
    for group in ("val", "holdout"):
        e = [err for w, err in zip(windows, errors) if w.group == group]
        if e:
            parts.append(sum(e) / len(e))
    return float(sum(parts) / len(parts))


def _chunks(start: int, stop: int, width: int) -> list[tuple[int, int]]:
    """[start, stop) cut into pieces of at most ``width`` frames; a last piece under 3 frames joins the one before."""
    cuts = [(s, min(s + width, stop)) for s in range(start, stop, width)]
    if len(cuts) > 1 and cuts[-1][1] - cuts[-1][0] < 3:
        cuts[-2:] = [(cuts[-2][0], cuts[-1][1])]
    return cuts


def val_window_starts(n_val: int, config: TrainConfig) -> list[int]:
    """Start frames of the ``config.val_starts`` validation windows of ``config.val_window`` frames, evenly spread."""
    w = config.val_window
    return [int(s) for s in torch.linspace(0, n_val - w, config.val_starts).round().tolist()] if n_val > w else [0]


def mask_runs(mask: list[bool]) -> list[tuple[int, int]]:
    """The maximal runs [a, e) of True in ``mask``.

    Example:
        >>> mask_runs([True, True, False, True])
        [(0, 2), (3, 4)]
    """
    runs, a = [], None
    for t, m in enumerate(mask + [False]):
        if m and a is None:
            a = t
        elif not m and a is not None:
            runs.append((a, t))
            a = None
    return runs


def held_out_frames(n_frames: int, repeats: int, fraction: float) -> list[bool]:
    """Which frames of a training motion are held out: those whose phase in the motion's loop is in the last
    ``fraction`` of it (phase = (t mod P) / P, P = n_frames / repeats).

    ``repeats = 1`` (a motion file): the last ``fraction`` of the motion, one contiguous block. A looping clip
    repeated ``:xN`` holds out the same stretch of the loop in every repeat (the last ``fraction`` of each
    cycle), so that no repeat of a held-out pose stays in the fit.

    Example:
        >>> held_out_frames(10, 1, 0.2)
        [False, False, False, False, False, False, False, False, True, True]
        >>> held_out_frames(10, 2, 0.2)
        [False, False, False, False, True, False, False, False, False, True]
    """
    check_param("n_frames", n_frames, kind=int, low=0)
    check_param("repeats", repeats, kind=int, low=1)
    check_param("fraction", fraction, low=0.0, high=1.0)
    period = n_frames / repeats
    return [fraction > 0 and (t % period) / period >= 1.0 - fraction - 1e-9 for t in range(n_frames)]


def selection_split(config: TrainConfig, features: Features) -> SelectionData:
    """The selection data (module docstring): ``config.val_starts`` validation windows of ``config.val_window``
    frames, plus the held-out frames of every training motion (:func:`held_out_frames`: the last
    ``config.holdout_fraction`` of it, or of every cycle of a ``:xN`` loop) left out of the fits in all views and
    tracked at ``config.holdout_views`` of the ``config.views`` azimuths (each contiguous held-out stretch its
    own window, cut at ``val_window`` frames).

    The training sequences are motion-major (every view of motion 0, then of motion 1, ...), in the order of
    ``config.train``, as :func:`~torchsil.training.data.render_sets` makes them, repeated once per appearance
    group (the plain renders, then each ``config.appearance_copies`` copy: issue 15); every group holds the same
    frames out of the fits, and the held-out windows are tracked in the first group only (the plain renders,
    unless ``keep_plain=False``), like the validation and test renders. The joint fits take the
    training sequences cut into the contiguous pieces outside the held-out frames (pieces under 3 frames give
    no dynamics pairs and are left out of ``fit_xs``, still counted in ``fit_rows``); a held-out stretch under 3
    frames is held out but not tracked (no frame after the two given ones).

    Raises:
        ValueError: the training sequences are not ``views`` per motion of ``config.train`` (times the
            appearance groups).
    """
    check_config(config)
    f, V = features, config.views
    specs = [parse_spec(s) for s in config.train]
    groups = config.appearance_copies + (1 if config.keep_plain else 0)
    if len(f.xs_train) != groups * len(specs) * V:
        raise ValueError(f"'features' has {len(f.xs_train)} training sequences, not {V} views for each of the "
                         f"{len(specs)} motions of config.train in each of {groups} appearance group(s)")
    windows = _validation_windows(config, f)
    views = sorted({int(round(v)) for v in torch.linspace(0, V, config.holdout_views + 1)[:-1].tolist()})
    fit_xs, fit_zs, rows = [], [], []
    for g, (i, (src, repeats)) in ((g, m) for g in range(groups) for m in enumerate(specs)):
        first = (g * len(specs) + i) * V  # this motion's first sequence in appearance group g
        held = held_out_frames(len(f.xs_train[first]), repeats, config.holdout_fraction)
        kept = [(a, e) for a, e in mask_runs([not h for h in held]) if e - a >= 3]
        for v in range(V):
            x, z = f.xs_train[first + v], f.zs_train[first + v]
            fit_xs += [x[a:e] for a, e in kept]
            fit_zs += [z[a:e] for a, e in kept]
            rows.append(~torch.tensor(held, dtype=torch.bool, device=x.device))
            if g == 0 and v in views:
                windows += _holdout_windows(config, src, v, x, z, held)
    fit_rows = torch.cat(rows)
    if bool(fit_rows.any()) and not fit_xs:
        raise ValueError("holding out config.holdout_fraction of every motion leaves no training piece of 3 frames")
    has_holdout = any(wd.group == "holdout" for wd in windows)
    method = ("validation windows + held-out training frames: the last {:.0%} of every training motion (of every "
              "cycle of a ':xN' loop), in all its views, out of the fits, tracked closed-loop at {} azimuth(s); "
              "selection error = mean(val-window mean, held-out-window mean)"
              .format(config.holdout_fraction, len(views)) if has_holdout else "validation windows only")
    return SelectionData(method=method, windows=windows, fit_xs=fit_xs, fit_zs=fit_zs, fit_rows=fit_rows)


def _validation_windows(config: TrainConfig, f: Features) -> list[SelectionWindow]:
    """The ``config.val_starts`` windows of at most ``config.val_window`` frames of the validation sequence."""
    n_val, w = len(f.x_val), config.val_window
    return [SelectionWindow(f"val[{s}:{min(s + w, n_val)}]", "val", f.z_val[s:s + w], f.x_val[s:s + w])
            for s in val_window_starts(n_val, config)]


def _holdout_windows(config: TrainConfig, src: str, view: int, x: Tensor, z: Tensor, held: list[bool]
                     ) -> list[SelectionWindow]:
    """The windows of one view of a training motion: every held-out stretch of at least 3 frames, cut at
    ``config.val_window`` frames, named by the motion, the view's azimuth and the frames."""
    az = round(360.0 * view / config.views + config.val_azimuth_deg, 1)
    return [SelectionWindow(f"{src}@{az:g}deg[{c}:{d}]", "holdout", z[c:d], x[c:d])
            for a, e in mask_runs(held) if e - a >= 3 for c, d in _chunks(a, e, config.val_window)]


def training_runs(features: Features, rows: Tensor | None = None) -> list[Tensor]:
    """The true pose sequences of the training set (``features.xs_train``), cut where ``rows`` (Tensor[N] bool
    over the training rows, in sequence order) leaves frames out: every maximal run of consecutive kept frames
    (all frames when ``rows`` is None). Frames without a silhouette stay: their poses are still true."""
    if rows is None:
        return list(features.xs_train)
    keep = rows.detach().cpu().bool()
    n_rows = sum(int(s.shape[0]) for s in features.xs_train)
    if keep.numel() != n_rows:
        raise ValueError(f"'rows' must hold one flag per training row ({n_rows}), got {keep.numel()}")
    flags = keep.split([int(s.shape[0]) for s in features.xs_train])
    return [seq[a:e] for seq, f in zip(features.xs_train, flags) for a, e in mask_runs(f.tolist())]
