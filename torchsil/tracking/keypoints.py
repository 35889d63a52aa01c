"""The twelve limb joints a 2D pose estimator reports, found on any skeleton, and a track's 2D error against them.

:data:`KEYPOINTS` are the shoulders, elbows, wrists, hips, knees and ankles (MediaPipe Pose's landmark indices in
:data:`MEDIAPIPE_INDEX`); :func:`keypoint_indices` finds them among a skeleton's body points by name;
:func:`keypoint_errors` scores 2D joints (e.g. a track projected by :mod:`torchsil.tracking.projection`) against a
reference: per frame the mean joint distance over the person's box height, plain and left/right-swap-invariant (a
silhouette cannot tell left from right), and PCK (the fraction of joints within a threshold).

>>> from torchsil.mocap.deepmimic import load_deepmimic
>>> keypoint_indices(load_deepmimic("humanoid3d_walk").skeleton)
[11, 6, 12, 7, 17, 15, 8, 3, 9, 4, 10, 5]
"""
from __future__ import annotations

import re
from typing import Any

import numpy as np

__all__ = ["KEYPOINTS", "MEDIAPIPE_INDEX", "LEFT_RIGHT", "keypoint_indices", "box_heights", "keypoint_errors"]

#: the limb joints a 2D pose estimator reports, subject's left before right
KEYPOINTS = ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
             "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle")
#: MediaPipe Pose's landmark index of each of :data:`KEYPOINTS`
MEDIAPIPE_INDEX = (11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
#: the permutation of :data:`KEYPOINTS` that swaps every left label with its right one
LEFT_RIGHT = (1, 0, 3, 2, 5, 4, 7, 6, 9, 8, 11, 10)

# name patterns per joint type (a skeleton's names lower-cased, without separators); the first match wins
_TYPES = {
    "shoulder": ("shoulder", "upperarm", "uparm", "arm"),
    "elbow": ("elbow", "forearm", "lowerarm"),
    "wrist": ("wrist", "hand"),
    "hip": ("hip", "upleg", "thigh", "upperleg"),
    "knee": ("knee", "lowerleg", "shin", "calf", "leg"),
    "ankle": ("ankle", "foot"),
}


def _side_and_rest(name: str) -> tuple[str | None, str]:
    n = re.sub(r"[^a-z]", "", name.lower())
    for side, prefixes in (("left", ("left", "l")), ("right", ("right", "r"))):
        for p in prefixes:
            if n.startswith(p) and len(n) > len(p):
                return side, n[len(p):]
        if n.endswith(side):
            return side, n[:-len(side)]
    return None, n


def keypoint_indices(skeleton: Any) -> list[int]:
    """Index of each of :data:`KEYPOINTS` among the skeleton's body points (joints, then sorted end sites, as
    :func:`torchsil.render.body.body_points` lists them).

    Joints are found by name (``right_knee``, ``RightLeg``, ``rKnee``, ...); a "shoulder" whose child is an "arm"
    is a clavicle (CMU's ``LeftShoulder`` → ``LeftArm``) and gives way to it; a wrist the skeleton has no joint for
    is the end site below its elbow (the DeepMimic humanoid's forearm ends there).

    Raises:
        ValueError: a keypoint has no joint or end site (names the keypoint and the skeleton's joints).
    """
    names = list(skeleton.joint_names)
    found: dict[str, int] = {}
    for kind, patterns in _TYPES.items():
        for pattern in patterns:
            for j, name in enumerate(names):
                side, rest = _side_and_rest(name)
                key = f"{side}_{kind}"
                if side is not None and key not in found and rest == pattern:
                    found[key] = j
    for side in ("left", "right"):  # a "shoulder" with an "arm" child is the clavicle (CMU): the arm is the joint
        j = found.get(f"{side}_shoulder")
        for c, parent in enumerate(skeleton.parents):
            if j is not None and parent == j and _side_and_rest(names[c]) in ((side, "arm"), (side, "upperarm")):
                found[f"{side}_shoulder"] = c
    sites = sorted(skeleton.end_sites)
    for side in ("left", "right"):
        wrist, elbow = f"{side}_wrist", f"{side}_elbow"
        if wrist not in found and elbow in found and found[elbow] in skeleton.end_sites:
            found[wrist] = skeleton.num_joints + sites.index(found[elbow])
    missing = [k for k in KEYPOINTS if k not in found]
    if missing:
        raise ValueError(f"'skeleton' has no joint for {missing} (joints: {names})")
    return [found[k] for k in KEYPOINTS]


def box_heights(masks: np.ndarray) -> np.ndarray:
    """Bounding-box height of each mask in pixels (NaN where empty). Shape: ``[T, H, W]`` → ``[T]``."""
    masks = np.asarray(masks)
    if masks.ndim != 3:
        raise ValueError(f"'masks' must have shape [T, H, W], got {list(masks.shape)} instead")
    rows = masks.reshape(masks.shape[0], masks.shape[1], -1).any(axis=2)
    out = np.full(len(masks), np.nan)
    for t, r in enumerate(rows):
        idx = np.flatnonzero(r)
        if idx.size:
            out[t] = idx[-1] + 1 - idx[0]
    return out


def keypoint_errors(pred: np.ndarray, ref: np.ndarray, scale: np.ndarray, pck_at: float = 0.1
                    ) -> dict[str, np.ndarray]:
    """Per frame: the mean joint distance / ``scale``, plain and swap-invariant, and the swap-invariant PCK.

    Args:
        pred: the joints scored, in :data:`KEYPOINTS` order.
        ref: the reference joints (NaN where unknown: that frame's figures are NaN).
        scale: the length each frame's distances are divided by (e.g. :func:`box_heights`).
        pck_at: PCK's threshold, in ``scale`` units.

    Returns:
        ``{"plain", "swap", "pck"}``: ``swap`` is the smaller of ``plain`` and the error with every left label of
        ``pred`` swapped with its right one; ``pck`` counts the joints of that better labelling.

    Shape:
        pred, ref ``[T, 12, 2]``, scale ``[T]`` → each ``[T]``.
    """
    pred, ref, scale = (np.asarray(a, np.float64) for a in (pred, ref, scale))
    if pred.shape != ref.shape or pred.ndim != 3 or pred.shape[1:] != (len(KEYPOINTS), 2) or \
            scale.shape != (pred.shape[0],):
        raise ValueError(f"'pred' and 'ref' must be [T, {len(KEYPOINTS)}, 2] and 'scale' [T], got "
                         f"{list(pred.shape)}, {list(ref.shape)} and {list(scale.shape)}")
    d_plain = np.linalg.norm(pred - ref, axis=2) / scale[:, None]
    d_swap = np.linalg.norm(pred[:, list(LEFT_RIGHT)] - ref, axis=2) / scale[:, None]
    plain, swapped = d_plain.mean(axis=1), d_swap.mean(axis=1)
    best = np.where((swapped < plain)[:, None], d_swap, d_plain)
    pck = np.where(np.isfinite(best).all(axis=1), (best < pck_at).mean(axis=1), np.nan)
    return {"plain": plain, "swap": np.fmin(plain, swapped) * np.where(np.isnan(swapped), np.nan, 1.0), "pck": pck}
