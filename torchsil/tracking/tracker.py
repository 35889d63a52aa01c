"""The tracker (paper §3, §6): dynamics predict, the sparse kernel regressor corrects from the silhouette.

    x̂_t = Dynamics(x_{t-1}, x_{t-2})                              (paper eq. 2)
    x_t  = C x̂_t + Σ_k d_k K_x(x̂_t, x_k) K_z(z_t, z_k)             (paper eqs. 3-4)

:meth:`Tracker.step` takes its state in and gives it out (no per-frame mutation), so the same step exports to
ONNX and runs in a plain loop anywhere. :meth:`Tracker.track` runs a whole sequence with

* initial poses given (two frames) or found automatically (``init="auto"``): the observation-only regressor's
  estimate at a start frame, then joint tracking forwards and backwards from it (paper §6);
* track-loss handling: when the total kernel activity stays below ``activity_floor`` for ``patience`` frames
  (the state left the training region, paper fig. 2) the state is re-initialised from the observation-only
  estimate;
* empty silhouettes: the frame coasts on the dynamics (x_t = x̂_t, zero activity).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
import numpy as np
import torch
from torch import Tensor, nn

from torchsil._checks import check_param, check_shape
from torchsil.descriptors.contour import outline_points_batch
from torchsil.descriptors.descriptor import SilhouetteDescriptor
from torchsil.learning.dynamics import Dynamics
from torchsil.mocap.pose import PoseCodec
from torchsil.learning.regressor import SparseKernelRegressor

__all__ = ["Tracker", "TrackerConfig", "TrackResult", "on_heading_circle"]


def on_heading_circle(x: Tensor, radius: float) -> Tensor:
    """Rescale the heading pair x[:, :2] to ``radius`` (``radius <= 0``: x unchanged).

    The regressed (cos θ, sin θ) is not normalised (paper §4); a pair that shrinks in closed loop makes
    θ = atan2 unstable and drags the state out of the training region, so the tracker keeps it on its circle.

    Shape:
        x [B, m] -> [B, m].
    """
    if radius <= 0:
        return x
    pair = x[:, :2]
    pair = pair * (radius / pair.norm(dim=1, keepdim=True).clamp_min(1e-6))
    return torch.cat([pair, x[:, 2:]], dim=1)


@dataclass
class TrackerConfig:
    """Run-time settings of the tracker (saved with the model)."""

    activity_floor: float = 1e-6   # total kernel activity below which a frame counts as "lost" (set from training)
    patience: int = 3              # consecutive lost frames before re-initialising from the observation-only estimate
    auto_candidates: int = 8       # start frames tried by init="auto" (the best self-consistent track wins)
    n_points: int = 400            # outline points per silhouette
    heading_radius: float = 0.0    # > 0: project the (cos θ, sin θ) pair (x[:, :2]) back onto this radius each step


@dataclass
class TrackResult:
    """A tracked sequence.

    Attributes:
        x: Tensor[T, m] pose vectors.
        activity: Tensor[T, p] kernel activations φ_k(x̂_t, z_t) of the joint regressor (paper fig. 2).
        reinitialised: Tensor[T] bool, frames where the state was reset from the observation-only estimate.
        coasted: Tensor[T] bool, frames with an empty silhouette (dynamics only).
        start_frame: the frame tracking started from (0 with given initial poses).
    """

    x: Tensor
    activity: Tensor
    reinitialised: Tensor
    coasted: Tensor
    start_frame: int = 0

    @property
    def total_activity(self) -> Tensor:
        return self.activity.sum(-1)


class Tracker(nn.Module):
    """Descriptor + dynamics + joint regressor (+ the observation-only regressor for (re)initialisation).

    Args:
        descriptor: outline points → z.
        dynamics: the second-order model (paper eq. 2).
        regressor: the joint model x = r(x̂, z) (paper eqs. 3-4).
        observation_regressor: x = r(z), used by automatic initialisation and re-initialisation.
        codec: the pose codec (angle names, decoding to joint rotations); optional for pure-tensor use.
        config: run-time settings.
    """

    def __init__(self, descriptor: SilhouetteDescriptor, dynamics: Dynamics, regressor: SparseKernelRegressor,
                 observation_regressor: SparseKernelRegressor, codec: PoseCodec | None = None,
                 config: TrackerConfig | None = None):
        super().__init__()
        self.descriptor = descriptor
        self.dynamics = dynamics
        self.regressor = regressor
        self.observation_regressor = observation_regressor
        self.codec = codec
        self.config = config or TrackerConfig()

    @property
    def pose_dim(self) -> int:
        return int(self.dynamics.A.shape[0])

    # ------------------------------------------------------------------ one frame
    def step(self, x_prev: Tensor, x_prev2: Tensor, z: Tensor, empty: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """One tracking step: predict with the dynamics, correct with the silhouette.

        Args:
            x_prev, x_prev2: Tensor[B, m], the poses at t-1 and t-2.
            z: Tensor[B, d], the descriptor of frame t.
            empty: optional Tensor[B] bool, frames without a silhouette: they coast on the prediction.

        Returns:
            x (Tensor[B, m]) and the kernel activity (Tensor[B, p]).
        """
        b = check_shape(x_prev, "x_prev", ["B", self.pose_dim])
        check_shape(x_prev2, "x_prev2", [b["B"], self.pose_dim])
        check_shape(z, "z", [b["B"], "d"])
        x_hat = self._on_heading_circle(self.dynamics(x_prev, x_prev2))
        x, activity = self.regressor(x_hat, z)
        x = self._on_heading_circle(x)
        if empty is not None:
            check_shape(empty, "empty", [b["B"]])
            keep = empty.to(torch.bool)[:, None]
            x = torch.where(keep, x_hat, x)
            activity = torch.where(keep, torch.zeros_like(activity), activity)
        return x, activity

    def _on_heading_circle(self, x: Tensor) -> Tensor:
        return on_heading_circle(x, self.config.heading_radius)

    def observe(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """The observation-only estimate x = r(z) and its activity: Tensor[B, m], Tensor[B, p_obs]."""
        check_shape(z, "z", ["B", "d"])
        return self.observation_regressor(z.new_zeros(z.shape[0], self.pose_dim), z)

    # ------------------------------------------------------------------ observations
    def describe(self, masks) -> tuple[Tensor, Tensor]:
        """Masks [T, H, W] (numpy or torch) → z [T, d] and empty [T] bool (on the descriptor's device)."""
        points, valid, empty = outline_points_batch(masks, n_points=self.config.n_points)
        ref = next(self.descriptor.buffers())
        z = self.descriptor(points.to(ref), valid.to(ref.device))
        return z, empty.to(ref.device)

    # ------------------------------------------------------------------ a sequence
    @torch.no_grad()
    def track(self, masks, init: str | Tensor = "auto", *, start_frame: int | None = None,
              reinit: bool = True) -> TrackResult:
        """Track a silhouette sequence.

        Args:
            masks: Tensor/ndarray[T, H, W] binary silhouettes.
            init: ``"auto"``, or Tensor[2, m]: the poses of frames 0 and 1 (paper: "set by hand").
            start_frame: with ``init="auto"``, the frame to start from (default: chosen automatically).
            reinit: re-initialise from the observation-only estimate on track loss.
        """
        z, empty = self.describe(masks)
        return self.track_observations(z, empty, init, start_frame=start_frame, reinit=reinit)

    @torch.no_grad()
    def track_observations(self, z: Tensor, empty: Tensor | None = None, init: str | Tensor = "auto", *,
                           start_frame: int | None = None, reinit: bool = True) -> TrackResult:
        """:meth:`track` from descriptors z [T, d] (and empty [T] bool) instead of masks."""
        T = check_shape(z, "z", ["T", "d"])["T"]
        if T < 2:
            raise ValueError(f"'z' must hold at least 2 frames to track, got {T}")
        empty = torch.zeros(T, dtype=torch.bool, device=z.device) if empty is None else empty.to(torch.bool)
        check_shape(empty, "empty", [T])
        if isinstance(init, str):
            check_param("init", init, choices=["auto"])
            return self._track_auto(z, empty, start_frame=start_frame, reinit=reinit)
        check_shape(init, "init", [2, self.pose_dim])
        return self._run(z, empty, init.to(z), 0, reinit=reinit)

    def _run(self, z: Tensor, empty: Tensor, init: Tensor, start: int, *, reinit: bool,
             obs_x: Tensor | None = None) -> TrackResult:
        """Forward from frames (start, start+1) given as ``init``, backward from (start+1, start).

        ``obs_x``: the observation-only estimates of every frame (used on track loss), when already computed."""
        T, m = z.shape[0], self.pose_dim
        p = self.regressor.num_relevance
        xs = z.new_zeros(T, m)
        act = z.new_zeros(T, p)
        reset = torch.zeros(T, dtype=torch.bool)
        coast = empty.detach().cpu().clone()
        s1 = min(start + 1, T - 1)
        xs[start], xs[s1] = init[0], init[1]
        if obs_x is None:
            obs_x, _ = self.observe(z)  # observation-only estimates, used on track loss
        empty_cpu = coast.tolist()
        for direction in (1, -1):
            if direction == 1:
                frames, prev, prev2 = range(s1 + 1, T), xs[s1], xs[start]
            else:
                frames, prev, prev2 = range(start - 1, -1, -1), xs[start], xs[s1]
            lost = 0
            for t in frames:
                x, a = self.step(prev[None], prev2[None], z[t: t + 1], empty[t: t + 1])
                x, a = x[0], a[0]
                if reinit and not empty_cpu[t]:
                    lost = lost + 1 if float(a.sum()) < self.config.activity_floor else 0
                    if lost >= self.config.patience:
                        x = obs_x[t]
                        prev = x  # zero velocity after a reset
                        reset[t] = True
                        lost = 0
                xs[t], act[t] = x, a
                prev, prev2 = x, prev
        return TrackResult(x=xs, activity=act, reinitialised=reset, coasted=coast, start_frame=start)

    def _track_auto(self, z: Tensor, empty: Tensor, *, start_frame: int | None, reinit: bool) -> TrackResult:
        T = z.shape[0]
        obs_x, _ = self.observe(z)
        if start_frame is not None:
            check_param("start_frame", start_frame, kind=int, low=0, high=T - 2)
            candidates = [start_frame]
        else:
            usable = (~empty[:-1] & ~empty[1:]).nonzero().flatten().tolist()
            if not usable:
                raise ValueError("'z' has no two consecutive non-empty frames: nothing to start tracking from")
            k = min(self.config.auto_candidates, len(usable))
            candidates = [usable[int(i)] for i in np.linspace(0, len(usable) - 1, k).round()]
        best, best_score = None, -math.inf
        for s in candidates:
            init = torch.stack([obs_x[s], obs_x[min(s + 1, T - 1)]])
            res = self._run(z, empty, init, s, reinit=reinit, obs_x=obs_x)
            # self-consistency, no ground truth: how well the joint model's kernels explain the whole track
            seen = ~res.coasted.to(z.device)
            score = float(torch.log(res.total_activity[seen] + 1e-30).mean()) if bool(seen.any()) else -1e30
            if math.isfinite(score) and score > best_score:
                best, best_score = res, score
        if best is None:
            raise FloatingPointError(f"every start frame tried ({candidates}) gave a non-finite track score: "
                                     "the model produces NaN/inf poses on this input")
        return best

    # ------------------------------------------------------------------ helpers
    def extra_repr(self) -> str:
        return f"pose_dim={self.pose_dim}, relevance={self.regressor.num_relevance}, config={asdict(self.config)}"
