"""What ``torchsil track`` needs of a tracker, as one small interface with two implementations.

A :class:`TrackBackend` describes silhouettes, tracks them, decodes the poses for a BVH and renders them back
(reprojection). Both take numpy in and give numpy out:

- :class:`OnnxBackend` (here, torch-free): the exported graphs on ONNX Runtime (:class:`~torchsil.runtime.OnnxTracker`);
  it has no renderer, so :meth:`~OnnxBackend.reproject` gives NaN.
- :class:`torchsil.tracking.backend.TorchBackend`: the trained :class:`~torchsil.tracking.tracker.Tracker`, which
  also renders the tracked poses (the reprojection IoU and the overlay's skeleton).

Each carries the model's training :class:`~torchsil.runtime.framing.Framing`, with which the CLI frames the video's
silhouettes before tracking.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np

from torchsil.runtime.bvh import BVHHierarchy
from torchsil.runtime.framing import Framing

__all__ = ["TrackOutput", "DecodedMotion", "TrackBackend", "OnnxBackend", "x_names"]


@dataclass
class TrackOutput:
    """A tracked sequence in numpy (T frames, m pose dimensions, p kernels).

    Attributes:
        x: float64 ``[T, m]`` pose vectors. activity: float64 ``[T, p]`` kernel activity.
        reinitialised, coasted: bool ``[T]``. start_frame: the frame the track started from.
    """

    x: np.ndarray
    activity: np.ndarray
    reinitialised: np.ndarray
    coasted: np.ndarray
    start_frame: int


@dataclass
class DecodedMotion:
    """Poses decoded for a BVH file (:func:`torchsil.runtime.bvh.write_bvh`'s arguments).

    Attributes:
        hierarchy: the skeleton. root_positions: float64 ``[T, 3]``. euler_deg: float64 ``[T, J, 3]``.
        frame_time: seconds per frame. name: the motion's name.
    """

    hierarchy: BVHHierarchy
    root_positions: np.ndarray
    euler_deg: np.ndarray
    frame_time: float
    name: str


def x_names(angle_names: Sequence[str]) -> list[str]:
    """Column names of x: the heading pair, then the codec's angle names after the heading."""
    return ["heading_cos", "heading_sin"] + list(angle_names[1:])


@runtime_checkable
class TrackBackend(Protocol):
    """The tracker behind ``torchsil track`` (numpy in and out)."""

    framing: Framing | None  #: the training framing (None: an export or model without one)
    pose_dim: int
    angle_names: tuple[str, ...]
    activity_floor: float  #: the total kernel activity below which a frame counts as unexplained

    def describe(self, silhouettes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Framed silhouettes ``[T, S, S]`` → ``(z [T, d], empty [T])``."""

    def track(self, silhouettes: np.ndarray, init: str | np.ndarray, *, mode: str, hypotheses: int) -> TrackOutput:
        """Track framed silhouettes from ``init`` (``"auto"`` or the pose vectors ``[2, m]`` of frames 0 and 1)."""

    def decode(self, x: np.ndarray, *, fps: float, name: str) -> DecodedMotion:
        """Pose vectors ``[T, m]`` → joint angles on the model's skeleton, root at the origin, heading relative to the
        camera."""

    def reproject(self, x: np.ndarray, silhouettes: np.ndarray) -> np.ndarray:
        """Per-frame IoU of the rendered poses with the framed silhouettes ``[T]`` (NaN where unknown)."""


class OnnxBackend:
    """:class:`TrackBackend` over an :class:`~torchsil.runtime.OnnxTracker` (torch-free; no renderer).

    Args:
        tracker: the ONNX Runtime tracker of an export folder.
    """

    def __init__(self, tracker: Any):
        from torchsil.runtime.onnx_tracker import OnnxTracker

        if not isinstance(tracker, OnnxTracker):
            raise TypeError(f"'tracker' must be an OnnxTracker, got {type(tracker).__name__} instead")
        self.tracker = tracker
        self.framing = tracker.framing
        self.pose_dim = int(tracker.pose_dim)
        self.angle_names = tuple(tracker.decoder.angle_names)
        self.activity_floor = float(tracker.config.activity_floor)

    def describe(self, silhouettes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.tracker.describe(silhouettes)

    def track(self, silhouettes: np.ndarray, init: str | np.ndarray, *, mode: str, hypotheses: int) -> TrackOutput:
        res = self.tracker.track(silhouettes, init, mode=mode, hypotheses=hypotheses)
        return TrackOutput(np.asarray(res.x, np.float64), np.asarray(res.activity, np.float64),
                           np.asarray(res.reinitialised, bool), np.asarray(res.coasted, bool), int(res.start_frame))

    def decode(self, x: np.ndarray, *, fps: float, name: str) -> DecodedMotion:
        """Raises ValueError: the export's ``meta.json`` ``"codec"`` cannot give a BVH hierarchy."""
        euler = self.tracker.decoder.euler(x, 0.0)
        hierarchy = BVHHierarchy.from_codec_json(self.tracker.meta["codec"])
        return DecodedMotion(hierarchy, np.zeros((x.shape[0], 3)), euler, 1.0 / fps, name)

    def reproject(self, x: np.ndarray, silhouettes: np.ndarray) -> np.ndarray:
        return np.full(x.shape[0], np.nan)  # no renderer without torch
