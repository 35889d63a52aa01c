"""The torch implementation of :class:`torchsil.runtime.backend.TrackBackend`: a trained Tracker, with a renderer.

Besides the interface (describe, track, decode, reproject) it projects the tracked skeleton into the normalised
image (:meth:`TorchBackend.skeleton_uv`, the overlay's drawing) with the training camera.
"""
from __future__ import annotations

import numpy as np
import torch

from torchsil.mocap.bvh import hierarchy_of
from torchsil.render.camera import Camera
from torchsil.runtime.backend import DecodedMotion, TrackOutput
from torchsil.tracking.projection import project_skeleton
from torchsil.tracking.tracker import Tracker

__all__ = ["TorchBackend", "skeleton_edges"]


class TorchBackend:
    """:class:`~torchsil.runtime.backend.TrackBackend` over a :class:`~torchsil.tracking.tracker.Tracker`.

    Args:
        tracker: the trained tracker (with a codec and, for video, its training ``framing``).
        camera: the training camera (:func:`torchsil.tracking.model_io.training_camera`); default the training
            default at the framing's size.
        device: where the tracker runs; the tracker is moved there.
    """

    def __init__(self, tracker: Tracker, camera: Camera | None = None, device: str | torch.device = "cpu"):
        if not isinstance(tracker, Tracker):
            raise TypeError(f"'tracker' must be a torchsil Tracker, got {type(tracker).__name__} instead")
        if tracker.codec is None:
            raise ValueError("'tracker' has no PoseCodec: tracking a video must decode its poses")
        self.device = torch.device(device)
        self.tracker = tracker.to(self.device)
        self.framing = tracker.framing
        if camera is None:
            size = tracker.framing.size if tracker.framing is not None else 128
            camera = Camera(image_size=(size, size))
        self.camera = camera
        self.pose_dim = int(tracker.pose_dim)
        self.angle_names = tuple(tracker.codec.angle_names)
        self.activity_floor = float(tracker.config.activity_floor)

    def describe(self, silhouettes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z, empty = self.tracker.describe(torch.as_tensor(silhouettes, device=self.device))
        return z.double().cpu().numpy(), empty.cpu().numpy().astype(bool)

    def track(self, silhouettes: np.ndarray, init: str | np.ndarray, *, mode: str, hypotheses: int) -> TrackOutput:
        init_t = init if isinstance(init, str) else torch.as_tensor(init, dtype=torch.float32, device=self.device)
        res = self.tracker.track(silhouettes, init_t, mode=mode, hypotheses=hypotheses)
        return TrackOutput(res.x.double().cpu().numpy(), res.activity.double().cpu().numpy(),
                           res.reinitialised.cpu().numpy(), res.coasted.cpu().numpy(), int(res.start_frame))

    def motion(self, x: np.ndarray, *, fps: float, name: str):
        """The tracked poses as a :class:`~torchsil.mocap.motion.Motion` (root at the origin, azimuth 0)."""
        return self.tracker.codec.decode(torch.as_tensor(x), camera_azimuth_deg=0.0, frame_time=1.0 / fps, name=name)

    def decode(self, x: np.ndarray, *, fps: float, name: str) -> DecodedMotion:
        m = self.motion(x, fps=fps, name=name)
        return DecodedMotion(hierarchy_of(m.skeleton), m.root_positions.detach().cpu().double().numpy(),
                             m.euler_deg.detach().cpu().double().numpy(), m.frame_time, m.name)

    def reproject(self, x: np.ndarray, silhouettes: np.ndarray, chunk: int = 256) -> np.ndarray:
        """:func:`torchsil.tracking.quality.reprojection_iou` of the poses, reframed with the training framing,
        ``chunk`` frames at a time (each frame's figure is its own: the memory stays that of one chunk)."""
        from torchsil.tracking.quality import reprojection_iou

        out = np.full(x.shape[0], np.nan)
        for s in range(0, x.shape[0], chunk):
            iou = reprojection_iou(self.tracker, torch.as_tensor(x[s:s + chunk], device=self.device),
                                   torch.as_tensor(silhouettes[s:s + chunk], device=self.device), camera=self.camera,
                                   framing=self.framing)
            out[s:s + chunk] = iou.cpu().numpy()
        return out

    def skeleton_uv(self, x: np.ndarray, *, fps: float) -> np.ndarray:
        """Every body point of the poses projected into the normalised image: ``[T, J + E, 2]`` (u, v) pixels."""
        return project_skeleton(self.motion(x, fps=fps, name="track"), self.camera)

    def skeleton_edges(self) -> list[tuple[int, int]]:
        """Bones as point-index pairs over :meth:`skeleton_uv`'s points."""
        return skeleton_edges(self.tracker.codec.skeleton)


def skeleton_edges(skeleton) -> list[tuple[int, int]]:
    """Bones as point-index pairs over :func:`torchsil.render.body.body_points` (joints, then sorted end sites)."""
    edges = [(p, j) for j, p in enumerate(skeleton.parents) if p >= 0]
    J = skeleton.num_joints
    edges += [(j, J + k) for k, j in enumerate(sorted(skeleton.end_sites))]
    return edges
