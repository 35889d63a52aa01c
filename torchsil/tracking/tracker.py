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

That loop is :func:`torchsil.runtime.sequence.track_sequence`, torch-free and shared with
:class:`torchsil.runtime.OnnxTracker`; :meth:`Tracker.track_observations` drives it with :meth:`Tracker.step`.
With a :class:`torchsil.learning.hypothesis_model.HypothesisModel` (the training examples and the scores' noise
scales) the tracker also runs the multiple-hypothesis modes ``mode="offline"`` (the default then) and
``mode="online"`` (:func:`torchsil.runtime.sequence.track_modes`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor, nn

from torchsil._checks import check_param, check_shape
from torchsil.descriptors.contour import outline_points_batch
from torchsil.descriptors.descriptor import SilhouetteDescriptor
from torchsil.learning.dynamics import Dynamics
from torchsil.learning.hypothesis_model import HypothesisModel
from torchsil.mocap.pose import PoseCodec
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.runtime.framing import Framing
from torchsil.runtime.sequence import DEFAULT_HYPOTHESES, MODES, SequenceResult, check_masks_input, track_modes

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


#: silhouettes described at once by :meth:`Tracker.describe` (its temporaries are n_points² per silhouette)
DESCRIBE_CHUNK = 32


@dataclass
class TrackerConfig:
    """Run-time settings of the tracker (saved with the model)."""

    activity_floor: float = 1e-6   # total kernel activity below which a frame counts as "lost" (set from training)
    patience: int = 3              # consecutive lost frames before re-initialising from the observation-only estimate
    auto_candidates: int = 8       # start frames tried by init="auto" (the best self-consistent track wins)
    n_points: int = 400            # outline points per silhouette
    heading_radius: float = 0.0    # > 0: project the (cos θ, sin θ) pair (x[:, :2]) back onto this radius each step
    default_mode: str = "offline"  # what mode="auto" runs when the model carries its training examples (set by
    #                                the model selection of training: "offline", "online" or "single")

    def __post_init__(self):
        check_param("default_mode", self.default_mode, kind=str, choices=list(MODES))


#: A tracked sequence: :class:`torchsil.runtime.sequence.SequenceResult` (one definition for both trackers), here
#: with tensors: x [T, m] and activity [T, p] on z's device, reinitialised [T] and coasted [T] bool on the CPU.
TrackResult = SequenceResult


class Tracker(nn.Module):
    """Descriptor + dynamics + joint regressor (+ the observation-only regressor for (re)initialisation).

    Args:
        descriptor: outline points → z.
        dynamics: the second-order model (paper eq. 2).
        regressor: the joint model x = r(x̂, z) (paper eqs. 3-4).
        observation_regressor: x = r(z), used by automatic initialisation and re-initialisation.
        codec: the pose codec (angle names, decoding to joint rotations); optional for pure-tensor use.
        config: run-time settings.
        hypothesis_model: the training examples and noise scales of the multiple-hypothesis modes
            (:func:`torchsil.learning.hypothesis_model.fit_hypothesis_model`); None: mode ``"single"`` only.
        framing: where the training renders put a silhouette (:class:`torchsil.runtime.framing.Framing`, measured
            once at training by :func:`torchsil.render.framing.training_framing`); ``framing.normalise`` frames
            video silhouettes for :meth:`track`. None for a tracker built by hand without one.
    """

    def __init__(self, descriptor: SilhouetteDescriptor, dynamics: Dynamics, regressor: SparseKernelRegressor,
                 observation_regressor: SparseKernelRegressor, codec: PoseCodec | None = None,
                 config: TrackerConfig | None = None, hypothesis_model: HypothesisModel | None = None,
                 framing: Framing | None = None):
        super().__init__()
        if framing is not None and not isinstance(framing, Framing):
            raise TypeError(f"'framing' must be a torchsil.runtime.framing.Framing or None, got "
                            f"{type(framing).__name__} instead")
        self.framing = framing
        if hypothesis_model is not None and not isinstance(hypothesis_model, HypothesisModel):
            raise TypeError(f"'hypothesis_model' must be a HypothesisModel or None, got "
                            f"{type(hypothesis_model).__name__} instead")
        self.hypothesis_model = hypothesis_model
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
    def describe(self, masks, chunk: int = DESCRIBE_CHUNK) -> tuple[Tensor, Tensor]:
        """Masks [T, H, W] (numpy or torch) → z [T, d] and empty [T] bool (on the descriptor's device).

        The descriptor runs ``chunk`` silhouettes at a time: its pairwise temporaries (``n_points²`` per silhouette)
        then take the same memory whatever the video's length.
        """
        check_param("chunk", chunk, kind=int, low=1)
        points, valid, empty = outline_points_batch(masks, n_points=self.config.n_points)
        ref = next(self.descriptor.buffers())
        parts = [self.descriptor(points[s:s + chunk].to(ref), valid[s:s + chunk].to(ref.device))
                 for s in range(0, points.shape[0], chunk)]
        z = torch.cat(parts) if parts else self.descriptor(points.to(ref), valid.to(ref.device))
        return z, empty.to(ref.device)

    # ------------------------------------------------------------------ a sequence
    @torch.no_grad()
    def track(self, masks, init: str | Tensor = "auto", *, mode: str = "auto", hypotheses: int = DEFAULT_HYPOTHESES,
              start_frame: int | None = None, reinit: bool = True) -> TrackResult:
        """Track a silhouette sequence.

        Args:
            masks: Tensor/ndarray[T, H, W] binary silhouettes.
            init: ``"auto"``, or Tensor[2, m]: the poses of frames 0 and 1 (paper: "set by hand").
            mode: ``"offline"`` (exact second-order Viterbi over the K training examples nearest in z and their
                mirrors, the whole sequence at once), ``"online"`` (fixed-lag beam of K hypotheses expanded by the
                candidates and by :meth:`step`), ``"single"`` (the closed-loop tracker of paper §3), or ``"auto"``:
                the model's ``config.default_mode`` (offline unless the model selection chose otherwise) when it
                carries a hypothesis model, else single
                (:mod:`torchsil.runtime.sequence`; measurements: ``docs/studies/tracking_study.md``).
            hypotheses: K ≥ 1 (offline: nearest examples per frame; online: beam width).
            start_frame: mode single with ``init="auto"``: the frame to start from (default: chosen automatically).
            reinit: mode single: re-initialise from the observation-only estimate on track loss.

        Raises:
            ValueError: ``masks`` is not [T, H, W] with T >= 2 (an empty ``masks[:0]`` included; names 'masks');
                ``init`` is neither ``"auto"`` nor poses [2, m] (names 'init'); a bad ``mode``,
                ``hypotheses`` or ``start_frame``; no two consecutive frames with a silhouette to start from.
            TypeError: ``masks`` is not an array.
        """
        check_masks_input(masks)
        z, empty = self.describe(masks)
        return self.track_observations(z, empty, init, mode=mode, hypotheses=hypotheses, start_frame=start_frame,
                                       reinit=reinit)

    @torch.no_grad()
    def track_observations(self, z: Tensor, empty: Tensor | None = None, init: str | Tensor = "auto", *,
                           mode: str = "auto", hypotheses: int = DEFAULT_HYPOTHESES, start_frame: int | None = None,
                           reinit: bool = True) -> TrackResult:
        """:meth:`track` from descriptors z [T, d] (and empty [T] bool) instead of masks.

        Raises:
            ValueError: as :meth:`track`, naming 'z' (fewer than 2 frames) instead of 'masks'.
        """
        T = check_shape(z, "z", ["T", "d"])["T"]
        if T < 2:
            raise ValueError(f"'z' must hold at least 2 frames to track, got {T}")
        empty = torch.zeros(T, dtype=torch.bool, device=z.device) if empty is None else empty.to(torch.bool)
        check_shape(empty, "empty", [T])
        if isinstance(init, str):
            check_param("init", init, choices=["auto"])
        else:
            check_shape(init, "init", [2, self.pose_dim])
            init = init.to(z)
        return self._track_sequence(z, empty, init, mode=mode, hypotheses=hypotheses, start_frame=start_frame,
                                    reinit=reinit)

    def _numpy_step(self, device: torch.device):
        """:meth:`step` as the batched numpy step of :func:`torchsil.runtime.sequence.run_sequence` (on ``device``)."""
        def step(x_prev: np.ndarray, x_prev2: np.ndarray, z: np.ndarray, empty: np.ndarray):
            x, a = self.step(*(torch.from_numpy(v).to(device) for v in (x_prev, x_prev2, z, empty)))
            return x.cpu().numpy(), a.cpu().numpy()
        return step

    def hypothesis_tables(self):
        """The torch-free :class:`torchsil.runtime.hypotheses.HypothesisTables` (None without a hypothesis model)."""
        if self.hypothesis_model is None:
            return None
        return self.hypothesis_model.tables(self.dynamics)

    def _track_sequence(self, z: Tensor, empty: Tensor, init: str | Tensor, *, mode: str = "auto",
                        hypotheses: int = DEFAULT_HYPOTHESES, start_frame: int | None,
                        reinit: bool) -> TrackResult:
        """The shared loop (:func:`torchsil.runtime.sequence.track_sequence`) over :meth:`step`, results as tensors."""
        obs_x, _ = self.observe(z)  # observation-only estimates: automatic initialisation and track loss
        z_np = z.detach().cpu().numpy()
        init_np = init if isinstance(init, str) else init.detach().cpu().numpy()
        cfg = self.config
        res = track_modes(self._numpy_step(z.device), z_np, empty.detach().cpu().numpy(),
                          obs_x.detach().cpu().numpy(), init_np, mode=mode, hypotheses=hypotheses,
                          tables=self.hypothesis_tables(), activity_dim=self.regressor.num_relevance,
                          activity_floor=cfg.activity_floor, patience=cfg.patience,
                          auto_candidates=cfg.auto_candidates, start_frame=start_frame, reinit=reinit,
                          default_mode=cfg.default_mode)
        return res.map(lambda name, a: torch.from_numpy(a).to(z.device if name in ("x", "activity") else "cpu"))

    # ------------------------------------------------------------------ helpers
    def extra_repr(self) -> str:
        return f"pose_dim={self.pose_dim}, relevance={self.regressor.num_relevance}, config={asdict(self.config)}"
