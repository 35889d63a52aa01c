"""The tracker on ONNX Runtime: numpy + onnxruntime + OpenCV only, never imports torch.

:class:`OnnxTracker` loads a folder written by :func:`torchsil.deploy.onnx_export.export_onnx` (``tracker_step.onnx``,
``observation.onnx``, ``descriptor.onnx``, ``meta.json``) and offers the torch :class:`torchsil.tracking.tracker.Tracker`'s
interface on numpy arrays: :meth:`~OnnxTracker.step`, :meth:`~OnnxTracker.observe`,
:meth:`~OnnxTracker.describe`, and :meth:`~OnnxTracker.track` / :meth:`~OnnxTracker.track_observations` with the
same initialisation (given poses or ``"auto"``), coasting on empty frames and track-loss re-initialisation,
step for step as ``Tracker._run`` and ``Tracker._track_auto``. Poses decode to angles and to per-joint Euler
angles with :class:`PoseDecoder` (numpy port of :meth:`torchsil.mocap.pose.PoseCodec.decode`).

The state is explicit: a step takes the two previous poses and gives the new one::

    trk = OnnxTracker("exports/default")
    z, empty = trk.describe(masks)                        # masks [T, H, W] -> z [T, d], empty [T]
    x_prev2, x_prev = init                                # poses of frames 0 and 1, [m] each
    for t in range(2, len(z)):
        x, activity = trk.step(x_prev[None], x_prev2[None], z[t:t + 1], empty[t:t + 1])
        x_prev2, x_prev = x_prev, x[0]

or, with automatic initialisation and re-initialisation: ``result = trk.track(masks, init="auto")``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import onnxruntime as ort

from torchsil.runtime.checks import as_array as _check_array
from torchsil.runtime.checks import check_int as _check_int
from torchsil.runtime.outline import outline_points_array

__all__ = ["OnnxTracker", "OnnxTrackResult", "PoseDecoder", "RuntimeFormatError", "RUNTIME_FORMAT"]

RUNTIME_FORMAT = "torchsil-onnx"  # the "format" of meta.json (torchsil.deploy.onnx_export.ONNX_FORMAT)
RUNTIME_FORMAT_VERSION = 1
_TAIT_BRYAN = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_AXIS = {"X": 0, "Y": 1, "Z": 2}
_HORIZONTAL = {"y": (2, 0), "z": (0, 1)}  # (a, b): the tilt components stored in x[2], x[3] (torchsil.mocap.pose._AXES)


class RuntimeFormatError(ValueError):
    """The folder is not a torchsil ONNX export (missing files, or a meta.json of another format)."""


# ---------------------------------------------------------------------- pose decoding (numpy port of pose.py)
def _elementary(axis: int, rad: np.ndarray) -> np.ndarray:
    """Rotation about coordinate axis ``axis`` by ``rad``: [...] → [..., 3, 3] (torchsil.mocap.rotations._elementary)."""
    c, s = np.cos(rad), np.sin(rad)
    one, zero = np.ones_like(rad), np.zeros_like(rad)
    if axis == 0:
        rows = (one, zero, zero, zero, c, -s, zero, s, c)
    elif axis == 1:
        rows = (c, zero, s, zero, one, zero, -s, zero, c)
    else:
        rows = (c, -s, zero, s, c, zero, zero, zero, one)
    return np.stack(rows, axis=-1).reshape(*rad.shape, 3, 3)


def _axis_angle_to_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation vectors (radians) → matrices via the unit quaternion, as ``torchsil.mocap.rotations``: [..., 3] → [..., 3, 3]."""
    half = 0.5 * np.linalg.norm(v, axis=-1, keepdims=True)
    small = half < 1e-4
    safe = np.where(small, 1.0, half)
    sinc = np.where(small, 0.5 - half * half / 12.0, np.sin(safe) / (2.0 * safe))
    q = np.concatenate([np.cos(half), v * sinc], axis=-1)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
         2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
         2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))
    return np.stack(m, axis=-1).reshape(*q.shape[:-1], 3, 3)


def _matrix_to_euler(R: np.ndarray, order: str) -> np.ndarray:
    """Tait-Bryan angles (degrees) of matrices, gimbal lock as ``torchsil.mocap.rotations.matrix_to_euler``."""
    i, j, k = (_AXIS[c] for c in order)
    s = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    cos_b = np.hypot(R[..., i, i], R[..., i, j])
    beta = np.arctan2(s * R[..., i, k], cos_b)
    alpha = np.arctan2(-s * R[..., j, k], R[..., k, k])
    gamma = np.arctan2(-s * R[..., i, j], R[..., i, i])
    locked = cos_b < 16 * np.finfo(R.dtype).eps
    alpha = np.where(locked, np.arctan2(s * R[..., k, j], R[..., j, j]), alpha)
    gamma = np.where(locked, 0.0, gamma)
    return np.rad2deg(np.stack((alpha, beta, gamma), axis=-1))


def _matrix_to_euler_continuous(R: np.ndarray, order: str) -> np.ndarray:
    """Per frame, of both Tait-Bryan solutions and their 360° shifts the one nearest the previous frame."""
    principal = _matrix_to_euler(R, order)  # [T, 3]
    alternative = principal * np.array([1.0, -1.0, 1.0]) + 180.0  # (α + 180, 180 − β, γ + 180)
    out = np.empty_like(principal)
    previous = None
    for t in range(principal.shape[0]):
        if previous is None:
            chosen = principal[t]
        else:
            c0 = principal[t] + 360.0 * np.round((previous - principal[t]) / 360.0)
            c1 = alternative[t] + 360.0 * np.round((previous - alternative[t]) / 360.0)
            chosen = c1 if ((c1 - previous) ** 2).sum() < ((c0 - previous) ** 2).sum() else c0
        out[t] = chosen
        previous = chosen
    return out


class PoseDecoder:
    """Pose vectors x → angles and per-joint Euler angles, from the codec in ``meta.json`` (no torch).

    A numpy port of :meth:`torchsil.mocap.pose.PoseCodec.angles` and of the Euler part of
    :meth:`~torchsil.mocap.pose.PoseCodec.decode` (heading from ``atan2`` of the scaled (cos θ, sin θ) pair, paper §4;
    the root rotation rebuilt as ``R_up(θ + azimuth) · tilt``; unselected channels at their training means).

    Args:
        codec: the ``"codec"`` entry of meta.json (:func:`torchsil.deploy.onnx_export.codec_to_json`).
    """

    def __init__(self, codec: dict):
        try:
            sk = codec["skeleton"]
            self.joint_names = tuple(sk["joint_names"])
            self.rotation_orders = tuple(o.upper() for o in sk["rotation_orders"])
            self.up = str(sk["up"]).lower()
            self.channels = tuple((int(j), int(c)) for j, c in codec["channels"])
            self.defaults = np.asarray(codec["defaults"], dtype=np.float64)  # [J, 3]
            self.heading_scale = float(codec["heading_scale"])
        except (KeyError, TypeError) as e:
            raise RuntimeFormatError(f"meta.json 'codec' lacks {e}: expected skeleton, channels, defaults, "
                                     f"heading_scale (torchsil.deploy.onnx_export.codec_to_json)") from None
        if self.up not in _HORIZONTAL:
            raise RuntimeFormatError(f"meta.json codec 'up' must be 'y' or 'z', got {self.up!r} instead")
        J = len(self.joint_names)
        if self.defaults.shape != (J, 3):
            raise RuntimeFormatError(f"meta.json codec 'defaults' must have shape [{J}, 3], "
                                     f"got {list(self.defaults.shape)} instead")
        self._jj = np.array([j for j, _ in self.channels], dtype=np.int64)
        self._cc = np.array([c for _, c in self.channels], dtype=np.int64)

    @property
    def dim(self) -> int:
        """m: the length of a pose vector (4 root numbers + the selected channels)."""
        return 4 + len(self.channels)

    @property
    def angle_names(self) -> tuple[str, ...]:
        """Heading, the two tilt components, then ``joint.channel`` (as ``PoseCodec.angle_names``)."""
        return ("heading", "tilt_a", "tilt_b") + tuple(
            f"{self.joint_names[j]}.{self.rotation_orders[j][c]}" for j, c in self.channels)

    def angles(self, x) -> np.ndarray:
        """Pose vectors → the angles the error measure compares (paper eq. 5), degrees.

        Shape:
            ``[..., m]`` → ``[..., m − 1]``: heading (atan2 of the first two numbers), then x[2:].
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim < 1 or x.shape[-1] != self.dim:
            raise ValueError(f"'x' must have shape [..., {self.dim}], got {list(x.shape)} instead")
        heading = np.rad2deg(np.arctan2(x[..., 1], x[..., 0]))
        return np.concatenate([heading[..., None], x[..., 2:]], axis=-1)

    def euler(self, x, camera_azimuth_deg: float | np.ndarray = 0.0) -> np.ndarray:
        """Pose vectors → Euler angles (degrees, each joint's BVH channel order, zero-padded to 3) per joint.

        Args:
            x: [T, m] pose vectors.
            camera_azimuth_deg: scalar or [T]; added back to the camera-relative heading.

        Returns:
            ndarray[T, J, 3] float64, as ``PoseCodec.decode(x).euler_deg``.
        """
        x, b = _check_array(x, "x", ["T", self.dim], dtype=np.float64)
        T = b["T"]
        az = np.asarray(camera_azimuth_deg, dtype=np.float64)
        az = np.broadcast_to(az, (T,)) if az.ndim == 0 else _check_array(az, "camera_azimuth_deg", [T])[0]
        order = self.rotation_orders[0]
        if order not in _TAIT_BRYAN:
            raise ValueError(f"the root's rotation order must be one of {list(_TAIT_BRYAN)} to decode, got {order!r}")
        euler = np.repeat(self.defaults[None], T, axis=0)  # [T, J, 3]
        if self.channels:
            euler[:, self._jj, self._cc] = x[:, 4:]
        theta = np.rad2deg(np.arctan2(x[:, 1], x[:, 0])) + az
        a, b_ = _HORIZONTAL[self.up]
        tilt = np.zeros((T, 3))
        tilt[:, a], tilt[:, b_] = x[:, 2], x[:, 3]
        R_root = _elementary(_AXIS[self.up.upper()], np.deg2rad(theta)) @ _axis_angle_to_matrix(np.deg2rad(tilt))
        euler[:, 0, : len(order)] = _matrix_to_euler_continuous(R_root, order)
        return euler


# ---------------------------------------------------------------------- tracking
@dataclass
class OnnxTrackResult:
    """A tracked sequence, the fields of :class:`torchsil.tracking.tracker.TrackResult` as numpy arrays.

    Attributes:
        x: ndarray[T, m] pose vectors.
        activity: ndarray[T, p] kernel activations φ_k(x̂_t, z_t) of the joint regressor (paper fig. 2).
        reinitialised: ndarray[T] bool, frames where the state was reset from the observation-only estimate.
        coasted: ndarray[T] bool, frames with an empty silhouette (dynamics only).
        start_frame: the frame tracking started from (0 with given initial poses).
    """

    x: np.ndarray
    activity: np.ndarray
    reinitialised: np.ndarray
    coasted: np.ndarray
    start_frame: int = 0

    @property
    def total_activity(self) -> np.ndarray:
        return self.activity.sum(-1)


@dataclass(frozen=True)
class RuntimeConfig:
    """The tracker's run-time settings from meta.json (as :class:`torchsil.tracking.tracker.TrackerConfig`)."""

    activity_floor: float
    patience: int
    auto_candidates: int
    n_points: int
    heading_radius: float = 0.0  # informational: the step graph already applies it (torchsil.deploy.onnx_export)


class _BoundStep:
    """One batch-1 step through IOBinding on preallocated buffers (no per-call allocation or feed dict)."""

    def __init__(self, session: ort.InferenceSession, m: int, d: int, p: int, dtype: np.dtype):
        self.session = session
        self.x_prev, self.x_prev2 = np.zeros((1, m), dtype), np.zeros((1, m), dtype)
        self.z, self.empty = np.zeros((1, d), dtype), np.zeros(1, np.bool_)
        self.x, self.activity = np.zeros((1, m), dtype), np.zeros((1, p), dtype)
        self.io = session.io_binding()
        for name, buf in (("x_prev", self.x_prev), ("x_prev2", self.x_prev2), ("z", self.z), ("empty", self.empty)):
            self.io.bind_input(name, "cpu", 0, buf.dtype, list(buf.shape), buf.ctypes.data)
        for name, buf in (("x", self.x), ("activity", self.activity)):
            self.io.bind_output(name, "cpu", 0, buf.dtype, list(buf.shape), buf.ctypes.data)

    def __call__(self, x_prev: np.ndarray, x_prev2: np.ndarray, z: np.ndarray, empty: bool
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The step's x [m] and activity [p], views of the output buffers (valid until the next call)."""
        self.x_prev[0] = x_prev
        self.x_prev2[0] = x_prev2
        self.z[0] = z
        self.empty[0] = empty
        self.session.run_with_iobinding(self.io)
        return self.x[0], self.activity[0]


class OnnxTracker:
    """The silhouette tracker on ONNX Runtime (numpy in, numpy out; never imports torch).

    Args:
        export_dir: a folder written by :func:`torchsil.deploy.onnx_export.export_onnx` (``export/export_onnx.py``).
        threads: ONNX Runtime intra-op threads per session (1: everything runs on the calling thread).
        providers: ONNX Runtime execution providers (default ``["CPUExecutionProvider"]``).

    Raises:
        FileNotFoundError: ``export_dir`` or one of its files does not exist.
        RuntimeFormatError: ``meta.json`` is not a torchsil ONNX export's.

    Attributes:
        meta: the parsed meta.json. config: :class:`RuntimeConfig`. decoder: :class:`PoseDecoder`.
        pose_dim (m), obs_dim (d), num_relevance (p), fps, angle_names.

    Shape:
        ``step(x_prev [B, m], x_prev2 [B, m], z [B, d], empty [B] | None) → (x [B, m], activity [B, p])``;
        ``track(masks [T, H, W]) → OnnxTrackResult`` with x [T, m].

    ``track`` steps through preallocated IOBinding buffers owned by the instance: use one instance per thread.
    """

    def __init__(self, export_dir: str | Path, threads: int = 1, providers: Sequence[str] | None = None):
        _check_int("threads", threads, 1)
        root = Path(export_dir)
        meta_path = root / "meta.json"
        if not meta_path.is_file():
            raise FileNotFoundError(f"no torchsil ONNX export at {root} (missing meta.json); "
                                    f"write one with export/export_onnx.py --model MODEL.pt --out {root}")
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise RuntimeFormatError(f"{meta_path} is not valid JSON ({e})") from None
        if not isinstance(meta, dict) or meta.get("format") != RUNTIME_FORMAT:
            raise RuntimeFormatError(f"{meta_path} is not a torchsil ONNX export (expected format '{RUNTIME_FORMAT}')")
        if meta.get("format_version") != RUNTIME_FORMAT_VERSION:
            raise RuntimeFormatError(f"{meta_path} has export format version {meta.get('format_version')}, "
                                     f"this torchsil reads version {RUNTIME_FORMAT_VERSION}")
        self.meta = meta
        cfg = meta["tracker_config"]
        self.config = RuntimeConfig(float(cfg["activity_floor"]), int(cfg["patience"]), int(cfg["auto_candidates"]),
                                    int(cfg["n_points"]), float(cfg.get("heading_radius", 0.0)))
        self.decoder = PoseDecoder(meta["codec"])
        self.pose_dim, self.obs_dim = int(meta["pose_dim"]), int(meta["obs_dim"])
        self.num_relevance = int(meta["num_relevance"])
        self.fps = float(meta["fps"])
        self.angle_names = tuple(meta["angle_names"])
        self.dtype = np.dtype(meta.get("dtype", "float32"))  # of the step and observation graphs
        self.descriptor_dtype = np.dtype(meta.get("descriptor_dtype", "float32"))
        if self.decoder.dim != self.pose_dim:
            raise RuntimeFormatError(f"{meta_path}: codec pose dim {self.decoder.dim} != pose_dim {self.pose_dim}")

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3
        providers = list(providers) if providers is not None else ["CPUExecutionProvider"]
        self.sessions: dict[str, ort.InferenceSession] = {}
        for key in ("tracker_step", "observation", "descriptor"):
            path = root / meta["files"][key]
            if not path.is_file():
                raise FileNotFoundError(f"the ONNX export at {root} lacks {path.name} (listed in meta.json)")
            self.sessions[key] = ort.InferenceSession(str(path), options, providers=providers)
        ids = {key: s.get_modelmeta().custom_metadata_map.get("export_id") for key, s in self.sessions.items()}
        ids["meta.json"] = meta.get("export_id")
        if len(set(ids.values())) > 1:  # graphs of another export copied in: refuse the mixture
            raise RuntimeFormatError(f"{root} mixes files of different exports (export ids {ids}); export the "
                                     f"folder again as a whole")
        self._bound: _BoundStep | None = None

    # ------------------------------------------------------------------ one frame
    def step(self, x_prev, x_prev2, z, empty=None) -> tuple[np.ndarray, np.ndarray]:
        """One tracking step: predict with the dynamics (paper eq. 2), correct from z (eqs. 3-4).

        Args:
            x_prev, x_prev2: ndarray[B, m], the poses at t-1 and t-2.
            z: ndarray[B, d], the descriptor of frame t.
            empty: optional ndarray[B] bool, frames without a silhouette: they coast on the prediction.

        Returns:
            x (ndarray[B, m]) and the kernel activity (ndarray[B, p]).
        """
        x_prev, b = _check_array(x_prev, "x_prev", ["B", self.pose_dim], dtype=self.dtype)
        x_prev2, _ = _check_array(x_prev2, "x_prev2", [b["B"], self.pose_dim], dtype=self.dtype)
        z, _ = _check_array(z, "z", [b["B"], self.obs_dim], dtype=self.dtype)
        if empty is None:
            empty = np.zeros(b["B"], np.bool_)
        empty, _ = _check_array(empty, "empty", [b["B"]], dtype=bool)
        x, activity = self.sessions["tracker_step"].run(
            ["x", "activity"], {"x_prev": x_prev, "x_prev2": x_prev2, "z": z, "empty": empty})
        return x, activity

    def observe(self, z) -> tuple[np.ndarray, np.ndarray]:
        """The observation-only estimate x = r(z) and its activity: ndarray[B, m], ndarray[B, p_obs]."""
        z, _ = _check_array(z, "z", ["B", self.obs_dim], dtype=self.dtype)
        x, activity = self.sessions["observation"].run(["x", "activity"], {"z": z})
        return x, activity

    # ------------------------------------------------------------------ observations
    def describe(self, masks, batch_size: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Masks → z and the empty flags (outline points by :mod:`torchsil.runtime.outline`, then ``descriptor.onnx``).

        Args:
            masks: ndarray[T, H, W] binary silhouettes (nonzero = foreground).
            batch_size: silhouettes per descriptor run. The graph holds B·N² pairs at once, so 1 (its temporaries
                stay in cache) is the fastest on a CPU: 5.0 ms per 400-point frame against 8.1 ms with 8.

        Returns:
            z (ndarray[T, d], zeros for empty masks) and empty (ndarray[T] bool).
        """
        _check_int("batch_size", batch_size, 1)
        points, valid, empty = outline_points_array(masks, self.config.n_points)  # the rules training used
        points = points.astype(self.descriptor_dtype, copy=False)
        T = points.shape[0]
        z = np.zeros((T, self.obs_dim), self.descriptor_dtype)
        session = self.sessions["descriptor"]
        for s in range(0, T, batch_size):
            z[s:s + batch_size] = session.run(["z"], {"points": points[s:s + batch_size],
                                                      "valid": valid[s:s + batch_size]})[0]
        return z, empty

    # ------------------------------------------------------------------ a sequence
    def track(self, masks, init: str | np.ndarray = "auto", *, start_frame: int | None = None,
              reinit: bool = True) -> OnnxTrackResult:
        """Track a silhouette sequence, as :meth:`torchsil.tracking.tracker.Tracker.track`.

        Args:
            masks: ndarray[T, H, W] binary silhouettes.
            init: ``"auto"``, or ndarray[2, m]: the poses of frames 0 and 1 (paper: "set by hand").
            start_frame: with ``init="auto"``, the frame to start from (default: chosen automatically).
            reinit: re-initialise from the observation-only estimate on track loss.
        """
        z, empty = self.describe(masks)
        return self.track_observations(z, empty, init, start_frame=start_frame, reinit=reinit)

    def track_observations(self, z, empty=None, init: str | np.ndarray = "auto", *,
                           start_frame: int | None = None, reinit: bool = True) -> OnnxTrackResult:
        """:meth:`track` from descriptors z [T, d] (and empty [T] bool) instead of masks."""
        z, b = _check_array(z, "z", ["T", self.obs_dim], dtype=self.dtype)
        T = b["T"]
        if T < 2:
            raise ValueError(f"'z' must hold at least 2 frames to track, got {T}")
        empty = np.zeros(T, np.bool_) if empty is None else _check_array(empty, "empty", [T], dtype=bool)[0]
        if not isinstance(reinit, (bool, np.bool_)):
            raise TypeError(f"The 'reinit' parameter must be a bool, got {reinit!r} instead")
        if isinstance(init, str):
            if init != "auto":
                raise ValueError(f"The 'init' parameter must be one of ['auto'], got {init!r} instead")
            return self._track_auto(z, empty, start_frame=start_frame, reinit=bool(reinit))
        init, _ = _check_array(init, "init", [2, self.pose_dim], dtype=self.dtype)
        obs_x, _ = self.observe(z)
        return self._run(z, empty, init, 0, obs_x, reinit=bool(reinit))

    def _run(self, z: np.ndarray, empty: np.ndarray, init: np.ndarray, start: int, obs_x: np.ndarray, *,
             reinit: bool) -> OnnxTrackResult:
        """Forward from frames (start, start+1) given as ``init``, backward from (start+1, start) (``Tracker._run``)."""
        T, m = z.shape[0], self.pose_dim
        if self._bound is None:
            self._bound = _BoundStep(self.sessions["tracker_step"], m, self.obs_dim, self.num_relevance, self.dtype)
        step = self._bound
        floor, patience = self.config.activity_floor, self.config.patience
        xs = np.zeros((T, m), self.dtype)
        act = np.zeros((T, self.num_relevance), self.dtype)
        reset = np.zeros(T, np.bool_)
        coast = empty.copy()
        empty_list = coast.tolist()
        s1 = min(start + 1, T - 1)
        xs[start], xs[s1] = init[0], init[1]
        for direction in (1, -1):
            if direction == 1:
                frames, prev, prev2 = range(s1 + 1, T), xs[s1], xs[start]
            else:
                frames, prev, prev2 = range(start - 1, -1, -1), xs[start], xs[s1]
            lost = 0
            for t in frames:
                x, a = step(prev, prev2, z[t], empty_list[t])
                if reinit and not empty_list[t]:
                    lost = lost + 1 if float(a.sum()) < floor else 0
                    if lost >= patience:
                        x = obs_x[t]  # the observation-only estimate; zero velocity after the reset
                        reset[t] = True
                        lost = 0
                xs[t], act[t] = x, a
                prev, prev2 = xs[t], (xs[t] if reset[t] else prev)
        return OnnxTrackResult(x=xs, activity=act, reinitialised=reset, coasted=coast, start_frame=start)

    def _track_auto(self, z: np.ndarray, empty: np.ndarray, *, start_frame: int | None,
                    reinit: bool) -> OnnxTrackResult:
        """Automatic initialisation (paper §6), as ``Tracker._track_auto``: the most self-consistent start wins."""
        T = z.shape[0]
        obs_x, _ = self.observe(z)
        if start_frame is not None:
            candidates = [_check_int("start_frame", start_frame, 0, T - 2)]
        else:
            usable = np.flatnonzero(~empty[:-1] & ~empty[1:]).tolist()
            if not usable:
                raise ValueError("'z' has no two consecutive non-empty frames: nothing to start tracking from")
            k = min(self.config.auto_candidates, len(usable))
            candidates = [usable[int(i)] for i in np.linspace(0, len(usable) - 1, k).round()]
        best, best_score = None, -float("inf")
        for s in candidates:
            init = np.stack([obs_x[s], obs_x[min(s + 1, T - 1)]])
            res = self._run(z, empty, init, s, obs_x, reinit=reinit)
            seen = ~res.coasted
            # self-consistency, no ground truth: how well the joint model's kernels explain the whole track
            score = float(np.log(res.total_activity[seen] + self.dtype.type(1e-30)).mean()) if seen.any() else -1e30
            if score > best_score:
                best, best_score = res, score
        if best is None:
            raise FloatingPointError(f"every start frame tried ({candidates}) gave a non-finite track score: "
                                     f"the poses or the kernel activity went NaN")
        return best

    # ------------------------------------------------------------------ decoding
    def angles(self, x) -> np.ndarray:
        """Pose vectors [..., m] → angles [..., m − 1] in degrees (heading via atan2; :meth:`PoseDecoder.angles`)."""
        return self.decoder.angles(x)

    def __repr__(self) -> str:
        return (f"OnnxTracker(pose_dim={self.pose_dim}, obs_dim={self.obs_dim}, relevance={self.num_relevance}, "
                f"fps={self.fps:g}, config={self.config})")
