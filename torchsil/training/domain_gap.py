"""Appearance variation of the training renders, and how far real silhouettes lie from them (issue 15).

The tracker learns from capsule-body renders; real silhouettes (clothes, hair, bags, body shape, a segmenter's
soft edges) fall further from every training descriptor than synthetic test renders do. Two halves:

* :func:`training_specs`: the training sequences of the render stage: the plain motion × view sequences
  (kept unless ``keep_plain=False``) plus ``appearance_copies`` copies of them. ``appearance_kind="sampled"``:
  each copy with a sampled body shape and outfit per sequence (:func:`torchsil.render.dataset.vary_sequences`,
  seed ``appearance_seed + 1009·copy``); ``"clothed"``: copy c of N is the average body in everyday clothes in
  every sequence (:func:`clothed_outfits`: clothing ease from 0.010 to 0.020 statures a side over the copies,
  shoes 0.008), so each clothing thickness is seen in every pose and view. Both take the ``augment`` policy
  (:data:`AUGMENT_POLICIES`). Every training sequence's camera then sweeps smoothly about its view
  (:func:`sweep_views`, ``view_sweep``), so the headings between the grid's views are seen too (issue 10: a fixed
  grid left the test error depending on how the grid fell against the test's headings). Validation and test stay
  plain renders at a fixed azimuth.
* :func:`domain_gap_report`: for the synthetic test renders and each ``real_masks`` set, the median over frames
  of the distance from a frame's z to the nearest training z (``nn_distance``), its ratio to the synthetic
  test's (``ratio``: the gap; 1 = real frames are as close to the training set as synthetic ones), and the
  tracker's kernel activity there: the median over frames of the joint regressor's total activity
  Σ_k φ_k(x̂, z) (tracked from an automatic start) and of the observation-only regressor's Σ_k φ_k(z). A
  wider kernel makes distant frames look active again without bringing them closer, so the distance and the
  activity are reported side by side.

Real masks (:func:`load_real_masks`, any size) are framed as the training renders are (the model's
:class:`~torchsil.runtime.framing.Framing`, measured on the codec's mean pose by
:func:`torchsil.render.framing.training_framing`), exactly as ``torchsil track`` frames video.

Example:
    >>> from torchsil.training.config import TrainConfig
    >>> check_appearance_config(TrainConfig(appearance_copies=1, augment="real_masks")) is None
    True
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor

from torchsil.mocap.motion import Motion
from torchsil.render.augment import REAL_MASKS, AugmentPolicy
from torchsil.render.camera import swept_azimuths
from torchsil.render.dataset import SequenceSpec, vary_sequences
from torchsil.render.variation import Outfit
from torchsil.runtime.checks import check_param
from torchsil.runtime.framing import Framing
from torchsil.training.config import TrainConfig, check_config

__all__ = ["AUGMENT_POLICIES", "APPEARANCE_KINDS", "CLOTHED_EASE", "CLOTHED_SHOES", "clothed_outfits",
           "check_appearance_config", "training_specs", "load_real_masks",
           "nearest_distances", "domain_gap_report"]

#: the ``augment`` config values and their policies
AUGMENT_POLICIES: dict[str, AugmentPolicy | None] = {"none": None, "real_masks": REAL_MASKS}

#: the ``appearance_kind`` config values
APPEARANCE_KINDS = ("sampled", "clothed")
#: clothing ease (statures a side) of the first and last ``clothed`` copy: a shirt and trousers to a jacket
#: (1.7 - 3.4 cm on a 170 cm person); one copy gets the middle, 0.015
CLOTHED_EASE = (0.010, 0.020)
#: shoe allowance of the ``clothed`` copies (statures, on the foot radii)
CLOTHED_SHOES = 0.008

#: seed offset between appearance copies (copy c draws its people with ``appearance_seed + _COPY_STRIDE * c``)
_COPY_STRIDE = 1009


def check_appearance_config(config: TrainConfig) -> None:
    """Check the appearance / domain-gap fields of a config; raise a ValueError / TypeError naming the field."""
    check_config(config)
    check_param("appearance_copies", config.appearance_copies, kind=int, low=0)
    check_param("appearance_kind", config.appearance_kind, choices=list(APPEARANCE_KINDS))
    check_param("keep_plain", config.keep_plain, kind=bool)
    check_param("augment", config.augment, choices=list(AUGMENT_POLICIES))
    check_param("appearance_seed", config.appearance_seed, kind=int, low=0)
    if not config.keep_plain and config.appearance_copies == 0:
        raise ValueError("The 'keep_plain' parameter may be False only with 'appearance_copies' >= 1 "
                         "(else nothing is rendered), got appearance_copies=0")
    if config.augment != "none" and config.appearance_copies == 0:
        raise ValueError(f"The 'augment' parameter applies to the appearance copies: set 'appearance_copies' >= 1 "
                         f"for augment={config.augment!r}, got appearance_copies=0")
    if isinstance(config.real_masks, (str, bytes)) or not isinstance(config.real_masks, Sequence):
        raise TypeError(f"The 'real_masks' parameter must be a sequence of paths, got {config.real_masks!r} instead")
    for i, p in enumerate(config.real_masks):
        if not isinstance(p, (str, Path)):
            raise TypeError(f"The 'real_masks[{i}]' parameter must be a path, got {p!r} instead")
        if not Path(p).exists():
            raise ValueError(f"The 'real_masks[{i}]' parameter must name an existing folder or .npz, got '{p}'")


def clothed_outfits(n: int) -> list[Outfit]:
    """The outfits of ``n`` ``clothed`` appearance copies: the plain body with clothing ease spread evenly over
    :data:`CLOTHED_EASE` (one copy: its middle) and :data:`CLOTHED_SHOES`.

    Example:
        >>> [o.ease for o in clothed_outfits(3)]
        [0.01, 0.015, 0.02]
    """
    check_param("n", n, kind=int, low=0)
    lo, hi = CLOTHED_EASE
    eases = [0.5 * (lo + hi)] if n == 1 else [lo + (hi - lo) * c / (n - 1) for c in range(n)]
    return [Outfit(ease=round(e, 6), shoes=CLOTHED_SHOES) for e in eases]


def training_specs(config: TrainConfig, motions: Sequence[Motion], views: Sequence[float]) -> list[SequenceSpec]:
    """The training sequences: plain motion × view (unless ``keep_plain=False``), then the appearance copies.

    Args:
        config: ``appearance_copies``, ``appearance_kind``, ``keep_plain``, ``augment`` and ``appearance_seed``
            are read.
        motions: the training motions.
        views: camera azimuths (degrees).

    Returns:
        the specs, plain ones first, each with its camera sweeping about its view (:func:`sweep_views`); copy
        ``c`` is (``sampled``) :func:`~torchsil.render.dataset.vary_sequences`
        of the plain specs with seed ``appearance_seed + 1009 c`` (one body and outfit per sequence) or
        (``clothed``) the plain specs wearing ``clothed_outfits(appearance_copies)[c]``, each sequence with its own
        augmentation seed drawn from ``appearance_seed + 1009 c``.
    """
    check_appearance_config(config)
    plain = [SequenceSpec(m, float(az)) for m in motions for az in views]
    if not plain:
        raise ValueError("'motions' and 'views' must give at least one training sequence, got none")
    out = list(plain) if config.keep_plain else []
    policy = AUGMENT_POLICIES[config.augment]
    clothes = clothed_outfits(config.appearance_copies) if config.appearance_kind == "clothed" else None
    for c in range(config.appearance_copies):
        seed = config.appearance_seed + _COPY_STRIDE * c
        if clothes is None:
            out += vary_sequences(plain, seed, augment=policy)
        else:
            out += vary_sequences([replace(s, outfit=clothes[c]) for s in plain], seed, shapes=False, outfits=False,
                                  augment=policy)
    return sweep_views(out, config, len(views))


#: the phase step of the view sweep from one training sequence to the next (the golden angle, radians): neighbouring
#: sequences, and the appearance copies of one sequence, sweep out of step
_SWEEP_PHASE_STEP = math.pi * (3.0 - math.sqrt(5.0))


def sweep_views(specs: Sequence[SequenceSpec], config: TrainConfig, n_views: int) -> list[SequenceSpec]:
    """The training sequences with their camera sweeping about their view (``config.view_sweep``): sequence j's
    azimuth becomes :func:`torchsil.render.camera.swept_azimuths` with amplitude ``view_sweep · 180° / n_views``
    (half the grid spacing at 1), period ``config.view_sweep_period_s`` at the motion's frame rate, and phase
    ``j`` times the golden angle. Unchanged with ``view_sweep=0`` or a single view (no spacing to fill).

    Raises:
        ValueError: a sequence already has a per-frame azimuth.
    """
    if config.view_sweep == 0 or n_views < 2:
        return list(specs)
    amp = float(config.view_sweep) * 180.0 / n_views
    out = []
    for j, sp in enumerate(specs):
        if torch.as_tensor(sp.azimuth_deg).ndim != 0:
            raise ValueError(f"sequence {j} ('{sp.motion.name}') already has a per-frame azimuth; the view sweep "
                             "needs a fixed view to sweep about")
        az = swept_azimuths(float(sp.azimuth_deg), sp.motion.num_frames, sp.motion.fps, amp,
                            config.view_sweep_period_s, j * _SWEEP_PHASE_STEP)
        out.append(replace(sp, azimuth_deg=az))
    return out


def load_real_masks(paths: Sequence[str | Path], framing: Framing) -> dict[str, np.ndarray]:
    """Read real silhouettes and frame them as the training renders are.

    Args:
        paths: folders of mask PNGs or ``.npz`` files with ``masks`` (:func:`torchsil.runtime.video.load_masks`).
        framing: the model's training framing (``Tracker.framing``).

    Returns:
        ``{name: bool masks [T, size, size]}``; the name is the path's stem (``_2``, ``_3`` appended to repeats).
        Frames with an empty mask stay (all False).
    """
    from torchsil.runtime import video as V

    if not isinstance(framing, Framing):
        raise TypeError(f"'framing' must be a torchsil.runtime.framing.Framing, got {type(framing).__name__}")
    out: dict[str, np.ndarray] = {}
    for p in paths:
        raw = V.load_masks(p)
        name, k = Path(p).stem or str(p), 2
        while name in out:
            name, k = f"{Path(p).stem}_{k}", k + 1
        out[name] = framing.normalise(raw, None)
    return out


def nearest_distances(z: Tensor, z_train: Tensor, *, batch: int = 1024) -> Tensor:
    """Distance from each row of ``z`` to its nearest row of ``z_train`` (float64, ``batch`` rows at a time).

    Shape:
        z [n, d], z_train [N, d] → [n].
    """
    if z.ndim != 2 or z_train.ndim != 2 or z.shape[1] != z_train.shape[1] or z_train.shape[0] == 0:
        raise ValueError(f"'z' [n, d] and 'z_train' [N >= 1, d] must share d, got {list(z.shape)} and "
                         f"{list(z_train.shape)}")
    zt = z_train.to(torch.float64)
    parts = [torch.cdist(z[i: i + batch].to(zt), zt).min(1).values for i in range(0, z.shape[0], batch)]
    return torch.cat(parts) if parts else zt.new_zeros(0)


def _median(v: Tensor) -> float | None:
    return float(v.median()) if v.numel() else None


def _set_row(tracker: Any, z: Tensor, empty: Tensor, z_train: Tensor) -> dict:
    """nn distance and activities of one set of frames (medians over its non-empty frames)."""
    keep = ~empty
    row: dict[str, Any] = {"frames": int(z.shape[0]), "nonempty_frames": int(keep.sum())}
    if int(keep.sum()) < 2:
        row.update(nn_distance=None, joint_activity=None, observation_activity=None)
        return row
    row["nn_distance"] = _median(nearest_distances(z[keep], z_train))
    with torch.no_grad():
        tracked = tracker.track_observations(z, empty, "auto")
        _, obs_act = tracker.observe(z[keep])
    row["joint_activity"] = _median(tracked.activity[keep.to(tracked.activity.device)].sum(1).double())
    row["observation_activity"] = _median(obs_act.sum(1).double())
    return row


def domain_gap_report(config: TrainConfig, tracker: Any, features: Any, *,
                      real: dict[str, np.ndarray] | None = None) -> dict:
    """report.json's ``domain_gap``: nearest-training-z distances and kernel activity, synthetic test vs real.

    Args:
        config: ``real_masks`` (the sets to read, unless ``real`` is given) and the appearance settings (echoed).
        tracker: the trained :class:`~torchsil.tracking.tracker.Tracker` (its ``framing`` frames the real masks).
        features: the :class:`~torchsil.training.data.Features` (``z_train``, ``z_test``).
        real: already loaded and framed masks ``{name: [T, H, W]}`` (default: :func:`load_real_masks` of
            ``config.real_masks``).

    Returns:
        ``{"appearance": {...}, "training_frames": N, "synthetic_test": row, "real": {name: row}}``; a row holds
        ``frames``, ``nonempty_frames``, ``nn_distance`` (median over frames of the distance to the nearest
        training z), ``joint_activity`` and ``observation_activity`` (medians of the total kernel activity) and,
        for real sets, ``ratio`` = nn_distance / the synthetic test's. ``{}`` values where a set is empty.
    """
    check_config(config)
    check_appearance_config(config)
    z_train = features.z_train
    test_empty = torch.zeros(features.z_test.shape[0], dtype=torch.bool, device=features.z_test.device)
    synthetic = _set_row(tracker, features.z_test, test_empty, z_train)
    if real is None:
        real = load_real_masks(config.real_masks, tracker.framing) if config.real_masks else {}
    rows: dict[str, dict] = {}
    for name, masks in real.items():
        z, empty = tracker.describe(masks)
        row = _set_row(tracker, z, empty.to(torch.bool), z_train)
        syn = synthetic["nn_distance"]
        row["ratio"] = row["nn_distance"] / syn if row["nn_distance"] is not None and syn else None
        rows[name] = row
    return {"appearance": {"appearance_copies": config.appearance_copies,
                           "appearance_kind": config.appearance_kind, "keep_plain": config.keep_plain,
                           "augment": config.augment, "appearance_seed": config.appearance_seed},
            "training_frames": int(z_train.shape[0]), "synthetic_test": synthetic, "real": rows}
