"""Is a tracking run lost? Checks on the masks before tracking and on the track after it (numpy only, no torch).

On real footage a front end that fails gives masks that are all white (the whole frame) or empty, and the tracker
still returns a pose per frame. These checks turn such a run into a refusal or a warning, one line each.

Before tracking (:func:`check_masks`, a refusal: ``torchsil track`` exits with status 2):

* **no person**: no frame has a silhouette.
* **full frame**: at least :data:`FULL_FRAME_FRACTION` (90 %) of the frames that have a mask have one that
  covers at least :data:`FULL_FRAME_AREA` (85 %) of the frame's pixels, or whose bounding box spans at least
  :data:`FULL_FRAME_SPAN` (98 %) of both the frame's width and height. A person seen whole is never that.

After tracking (:func:`check_track`, warnings; the outputs are still written):

* **zero activity**: at least :data:`ZERO_ACTIVITY_FRACTION` (90 %) of the frames with a silhouette have a total
  kernel activity below the tracker's ``activity_floor`` (no training silhouette resembles what was seen).
* **low reprojection IoU**: the median reprojection IoU (:mod:`torchsil.tracking.quality`) over frames with a
  silhouette is below :data:`LOW_IOU_MEDIAN` (0.3). The tracker's own rendered test sequence reaches about 0.8.

Example:
    >>> import numpy as np
    >>> masks = np.ones((5, 20, 10), bool)
    >>> check_masks(masks, masks.reshape(5, -1).any(1))
    'every mask covers the whole frame (5 of 5 frames with a mask cover >= 85% of it or span it)'
    >>> iou_summary(np.array([0.9, 0.8, np.nan, 0.2]))["frac_below"]
    0.3333
"""
from __future__ import annotations

from typing import Any

import numpy as np

from torchsil.runtime.checks import check_array, check_param

__all__ = ["FULL_FRAME_AREA", "FULL_FRAME_SPAN", "FULL_FRAME_FRACTION", "ZERO_ACTIVITY_FRACTION", "LOW_IOU_MEDIAN",
           "IOU_THRESHOLD", "full_frame_masks", "check_masks", "check_track", "iou_summary", "format_iou_summary"]

FULL_FRAME_AREA = 0.85  # a mask covering this fraction of the frame's pixels covers "the whole frame"
FULL_FRAME_SPAN = 0.98  # ... or one whose bounding box spans this fraction of both width and height
FULL_FRAME_FRACTION = 0.9  # refuse when this fraction of the frames with a mask cover the whole frame
ZERO_ACTIVITY_FRACTION = 0.9  # warn when this fraction of the frames with a silhouette have no kernel activity
LOW_IOU_MEDIAN = 0.3  # warn when the median reprojection IoU is below this
IOU_THRESHOLD = 0.5  # the summary's "fraction of frames below"


def _check_masks_found(masks: Any, found: Any) -> tuple[np.ndarray, np.ndarray]:
    dims = check_array(masks, "masks", ["T", "H", "W"], (np.bool_,))
    check_array(found, "found", [dims["T"]], (np.bool_,))
    return masks, found


def full_frame_masks(masks: np.ndarray) -> np.ndarray:
    """Which masks cover the whole frame: area ≥ :data:`FULL_FRAME_AREA`, or a box spanning ≥ :data:`FULL_FRAME_SPAN`.

    Shape:
        ``[T, H, W]`` bool → ``[T]`` bool.
    """
    dims = check_array(masks, "masks", ["T", "H", "W"], (np.bool_,))
    H, W = dims["H"], dims["W"]
    area = masks.reshape(dims["T"], -1).mean(axis=1)
    rows, cols = masks.any(axis=2), masks.any(axis=1)  # [T, H], [T, W]

    def span(a: np.ndarray, n: int) -> np.ndarray:
        has = a.any(axis=1)
        first = a.argmax(axis=1)
        last = n - 1 - a[:, ::-1].argmax(axis=1)
        return np.where(has, (last - first + 1) / n, 0.0)

    spans = (span(rows, H) >= FULL_FRAME_SPAN) & (span(cols, W) >= FULL_FRAME_SPAN)
    return (area >= FULL_FRAME_AREA) | spans


def check_masks(masks: np.ndarray, found: np.ndarray) -> str | None:
    """Why the masks cannot be tracked (no person, or nearly every mask the whole frame), or ``None``.

    Args:
        masks: ``[T, H, W]`` bool full-frame silhouettes.
        found: ``[T]`` bool, a silhouette was found in the frame.

    Returns:
        one sentence naming what was seen, or ``None`` when the masks look like a person.
    """
    masks, found = _check_masks_found(masks, found)
    T = masks.shape[0]
    if not found.any():
        return f"no person-sized silhouette in any of the {T} frames"
    full = full_frame_masks(masks) & found
    n_found, n_full = int(found.sum()), int(full.sum())
    if n_full >= FULL_FRAME_FRACTION * n_found:
        what = "every mask covers" if n_full == n_found else "nearly every mask covers"
        return (f"{what} the whole frame ({n_full} of {n_found} frames with a mask cover >= "
                f"{FULL_FRAME_AREA:.0%} of it or span it)")
    return None


def check_track(found: np.ndarray, total_activity: np.ndarray, iou: np.ndarray | None, *,
                activity_floor: float = 1e-6) -> list[str]:
    """Warnings for a track that looks lost (module docstring); an empty list when it does not.

    Args:
        found: ``[T]`` bool, frames with a silhouette.
        total_activity: ``[T]`` total kernel activity per frame.
        iou: ``[T]`` reprojection IoU (NaN where unknown), or ``None``.
        activity_floor: the tracker's ``config.activity_floor``.

    Returns:
        one sentence per problem.
    """
    T = check_array(found, "found", ["T"], (np.bool_,))["T"]
    total_activity = np.asarray(total_activity, dtype=np.float64)
    check_array(total_activity, "total_activity", [T])
    check_param("activity_floor", activity_floor, kind=(int, float), low=0.0)
    out = []
    n = int(found.sum())
    if n:
        dead = int((total_activity[found] < activity_floor).sum())
        if dead >= ZERO_ACTIVITY_FRACTION * n:
            out.append(f"{dead} of {n} frames with a silhouette have no kernel activity (< {activity_floor:g}): "
                       f"the silhouettes look like nothing the model was trained on")
    if iou is not None:
        iou = np.asarray(iou, dtype=np.float64)
        check_array(iou, "iou", [T])
        s = iou_summary(iou)
        if s["frames"] and s["median"] < LOW_IOU_MEDIAN:
            out.append(f"the median reprojection IoU is {s['median']:.2f} (< {LOW_IOU_MEDIAN}): the tracked poses "
                       f"do not explain the silhouettes")
    return out


def iou_summary(iou: np.ndarray, threshold: float = IOU_THRESHOLD) -> dict:
    """Median, 10th percentile and fraction below ``threshold`` of the finite per-frame IoU values.

    Args:
        iou: ``[T]`` IoU per frame, NaN where unknown (ignored).
        threshold: the "fraction below" threshold.

    Returns:
        ``{"median", "p10", "frac_below", "threshold", "frames"}`` (NaN statistics when no frame is finite),
        rounded to 4 digits.
    """
    iou = np.asarray(iou, dtype=np.float64)
    check_array(iou, "iou", ["T"])
    check_param("threshold", threshold, kind=(int, float), low=0.0, high=1.0)
    v = iou[np.isfinite(iou)]
    if v.size == 0:
        return {"median": float("nan"), "p10": float("nan"), "frac_below": float("nan"), "threshold": threshold,
                "frames": 0}
    return {"median": round(float(np.median(v)), 4), "p10": round(float(np.percentile(v, 10)), 4),
            "frac_below": round(float((v < threshold).mean()), 4), "threshold": threshold, "frames": int(v.size)}


def format_iou_summary(s: dict) -> str:
    """One line: ``reprojection IoU: median 0.71, p10 0.52, 8% of 140 frames below 0.5``."""
    if not s["frames"]:
        return "reprojection IoU: no frame to score"
    return (f"reprojection IoU: median {s['median']:.2f}, p10 {s['p10']:.2f}, {s['frac_below']:.0%} of "
            f"{s['frames']} frames below {s['threshold']:g}")
