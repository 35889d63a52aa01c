"""The tracker on ONNX Runtime: numpy + onnxruntime + OpenCV only, never imports torch.

:class:`OnnxTracker` loads a folder written by :func:`torchsil.deploy.onnx_export.export_onnx` (``tracker_step.onnx``,
``observation.onnx``, ``descriptor.onnx``, ``meta.json``) and offers the torch :class:`torchsil.tracking.tracker.Tracker`'s
interface on numpy arrays: :meth:`~OnnxTracker.step`, :meth:`~OnnxTracker.observe`,
:meth:`~OnnxTracker.describe`, and :meth:`~OnnxTracker.track` / :meth:`~OnnxTracker.track_observations` with the
same initialisation (given poses or ``"auto"``), coasting on empty frames and track-loss re-initialisation:
both trackers run the one loop of :mod:`torchsil.runtime.sequence` over their own step. Poses decode to angles
and to per-joint Euler angles with :class:`torchsil.runtime.pose.PoseDecoder` (which ``PoseCodec.decode`` wraps).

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
from torchsil.runtime.conventions import ONNX_FORMAT, ONNX_FORMAT_VERSION, RuntimeFormatError
from torchsil.runtime.framing import Framing, FramingError
from torchsil.runtime.outline import outline_points_array
from torchsil.runtime.pose import PoseDecoder
from torchsil.runtime.hypotheses import HypothesisTables
from torchsil.runtime.sequence import DEFAULT_HYPOTHESES, SequenceResult, track_modes

__all__ = ["OnnxTracker", "OnnxTrackResult", "PoseDecoder", "RuntimeFormatError", "RUNTIME_FORMAT"]

RUNTIME_FORMAT = ONNX_FORMAT  # the "format" of meta.json (torchsil.runtime.conventions)
RUNTIME_FORMAT_VERSION = ONNX_FORMAT_VERSION
OnnxTrackResult = SequenceResult  # one result type for both trackers (torchsil.runtime.sequence)


@dataclass(frozen=True)
class RuntimeConfig:
    """The tracker's run-time settings from meta.json (as :class:`torchsil.tracking.tracker.TrackerConfig`)."""

    activity_floor: float
    patience: int
    auto_candidates: int
    n_points: int
    heading_radius: float = 0.0  # informational: the step graph already applies it (torchsil.deploy.onnx_export)
    default_mode: str = "offline"  # what mode="auto" runs when the export carries examples.npz


class _BoundStep:
    """The batch-1 step through IOBinding on preallocated buffers (no per-call allocation or feed dict), in the
    batched form :func:`torchsil.runtime.sequence.run_sequence` calls: [1, m], [1, m], [1, d], [1] → [1, m], [1, p]."""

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

    def __call__(self, x_prev: np.ndarray, x_prev2: np.ndarray, z: np.ndarray, empty: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The step's x [1, m] and activity [1, p]: the output buffers themselves (valid until the next call)."""
        self.x_prev[...] = x_prev
        self.x_prev2[...] = x_prev2
        self.z[...] = z
        self.empty[...] = empty
        self.session.run_with_iobinding(self.io)
        return self.x, self.activity


def _stored_framing(meta: dict, meta_path: Path) -> Framing | None:
    """meta.json's ``"framing"`` (older exports: fill and centre there, the side in ``"image_size"``), checked."""
    if "framing" not in meta and "image_size" not in meta:
        return None
    fr = meta.get("framing")
    if isinstance(fr, dict) and "size" not in fr and "image_size" in meta:
        fr = {**fr, "size": meta["image_size"]}
    try:
        framing = Framing.from_json(fr, f"{meta_path} 'framing'")
    except FramingError as e:
        raise RuntimeFormatError(str(e)) from None
    if "image_size" in meta and meta["image_size"] != framing.size:
        raise RuntimeFormatError(f"{meta_path}: 'image_size' {meta['image_size']!r} differs from the framing's size "
                                 f"{framing.size}")
    return framing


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
        pose_dim (m), obs_dim (d), num_relevance (p), fps, angle_names. framing: the training
        :class:`~torchsil.runtime.framing.Framing` (``None`` for an export written without one).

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
                                    int(cfg["n_points"]), float(cfg.get("heading_radius", 0.0)),
                                    str(cfg.get("default_mode", "offline")))
        self.decoder = PoseDecoder(meta["codec"])
        self.pose_dim, self.obs_dim = int(meta["pose_dim"]), int(meta["obs_dim"])
        self.num_relevance = int(meta["num_relevance"])
        self.fps = float(meta["fps"])
        self.angle_names = tuple(meta["angle_names"])
        self.dtype = np.dtype(meta.get("dtype", "float32"))  # of the step and observation graphs
        self.descriptor_dtype = np.dtype(meta.get("descriptor_dtype", "float32"))
        if self.decoder.dim != self.pose_dim:
            raise RuntimeFormatError(f"{meta_path}: codec pose dim {self.decoder.dim} != pose_dim {self.pose_dim}")
        self.framing = _stored_framing(meta, meta_path)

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
        self.hypothesis_tables: HypothesisTables | None = None  # the offline / online modes' data (examples.npz)
        if "examples" in meta["files"]:
            path = root / meta["files"]["examples"]
            if not path.is_file():
                raise FileNotFoundError(f"the ONNX export at {root} lacks {path.name} (listed in meta.json)")
            try:
                with np.load(path, allow_pickle=False) as data:
                    arrays = {k: data[k] for k in data.files}
            except (OSError, ValueError) as e:
                raise RuntimeFormatError(f"{path} is not a readable .npz ({e})") from None
            eid = str(arrays.pop("export_id", None))
            if eid != meta.get("export_id"):
                raise RuntimeFormatError(f"{root} mixes files of different exports ({path.name} has export id "
                                         f"{eid}, meta.json {meta.get('export_id')}); export the folder again")
            try:
                self.hypothesis_tables = HypothesisTables.from_arrays(arrays)
            except ValueError as e:
                raise RuntimeFormatError(f"{path}: {e}") from None
        self._bound: _BoundStep | None = None

    # ------------------------------------------------------------------ one frame
    def step(self, x_prev, x_prev2, z, empty=None) -> tuple[np.ndarray, np.ndarray]:
        """One tracking step (dynamics, paper eq. 2, then the correction from z, eqs. 3-4) on numpy arrays:
        ``x_prev, x_prev2 [B, m], z [B, d], empty [B] bool | None → x [B, m], activity [B, p]``, the
        :data:`torchsil.runtime.sequence.Step` contract (as :meth:`torchsil.tracking.tracker.Tracker.step`);
        ``empty`` rows coast on the prediction."""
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
    def track(self, masks, init: str | np.ndarray = "auto", *, mode: str = "auto",
              hypotheses: int = DEFAULT_HYPOTHESES, start_frame: int | None = None,
              reinit: bool = True) -> OnnxTrackResult:
        """Track a silhouette sequence, as :meth:`torchsil.tracking.tracker.Tracker.track`.

        Args:
            masks: ndarray[T, H, W] binary silhouettes.
            init: ``"auto"``, or ndarray[2, m]: the poses of frames 0 and 1 (paper: "set by hand").
            mode: ``"offline"``, ``"online"``, ``"single"`` or ``"auto"`` (the export's ``default_mode`` when it
                has ``examples.npz``, else single), as the torch Tracker (:func:`torchsil.runtime.sequence.track_modes`).
            hypotheses: K ≥ 1 (offline: nearest examples per frame; online: beam width).
            start_frame: mode single with ``init="auto"``: the frame to start from (default: chosen automatically).
            reinit: mode single: re-initialise from the observation-only estimate on track loss.
        """
        z, empty = self.describe(masks)
        return self.track_observations(z, empty, init, mode=mode, hypotheses=hypotheses, start_frame=start_frame,
                                       reinit=reinit)

    def track_observations(self, z, empty=None, init: str | np.ndarray = "auto", *, mode: str = "auto",
                           hypotheses: int = DEFAULT_HYPOTHESES, start_frame: int | None = None,
                           reinit: bool = True) -> OnnxTrackResult:
        """:meth:`track` from descriptors z [T, d] (and empty [T] bool) instead of masks."""
        z, b = _check_array(z, "z", ["T", self.obs_dim], dtype=self.dtype)
        T = b["T"]
        if T < 2:
            raise ValueError(f"'z' must hold at least 2 frames to track, got {T}")
        empty = np.zeros(T, np.bool_) if empty is None else _check_array(empty, "empty", [T], dtype=bool)[0]
        if not isinstance(reinit, (bool, np.bool_)):
            raise TypeError(f"The 'reinit' parameter must be a bool, got {reinit!r} instead")
        if not isinstance(init, str):
            init, _ = _check_array(init, "init", [2, self.pose_dim], dtype=self.dtype)
        if self._bound is None:
            self._bound = _BoundStep(self.sessions["tracker_step"], self.pose_dim, self.obs_dim, self.num_relevance,
                                     self.dtype)
        obs_x, _ = self.observe(z)
        cfg = self.config
        return track_modes(self._bound, z, empty, obs_x, init, mode=mode, hypotheses=hypotheses,
                           tables=self.hypothesis_tables, activity_dim=self.num_relevance,
                           activity_floor=cfg.activity_floor, patience=cfg.patience,
                           auto_candidates=cfg.auto_candidates, start_frame=start_frame, reinit=bool(reinit),
                           batch_step=self._batch_step, default_mode=cfg.default_mode)

    def _batch_step(self, x_prev, x_prev2, z, empty):
        """The step for any batch (the multiple-hypothesis modes): :meth:`step` without the per-call checks."""
        return self.sessions["tracker_step"].run(["x", "activity"], {
            "x_prev": np.ascontiguousarray(x_prev, self.dtype), "x_prev2": np.ascontiguousarray(x_prev2, self.dtype),
            "z": np.ascontiguousarray(z, self.dtype), "empty": np.ascontiguousarray(empty, np.bool_)})

    # ------------------------------------------------------------------ decoding
    def angles(self, x) -> np.ndarray:
        """Pose vectors [..., m] → angles [..., m − 1] in degrees (heading via atan2; :meth:`PoseDecoder.angles`)."""
        return self.decoder.angles(x)

    def __repr__(self) -> str:
        return (f"OnnxTracker(pose_dim={self.pose_dim}, obs_dim={self.obs_dim}, relevance={self.num_relevance}, "
                f"fps={self.fps:g}, config={self.config})")
