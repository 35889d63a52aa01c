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
from torchsil.runtime.atomic import UnsettledOutput, settle
from torchsil.runtime.conventions import ONNX_FORMAT, ONNX_FORMAT_VERSION, RuntimeFormatError
from torchsil.runtime.framing import Framing, FramingError
from torchsil.runtime.outline import outline_points_array
from torchsil.runtime.pose import PoseDecoder
from torchsil.runtime.hypotheses import HypothesisTables
from torchsil.runtime.sequence import DEFAULT_HYPOTHESES, MODES, SequenceResult, check_masks_input, track_modes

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


_ORT_DTYPES = {"tensor(float)": np.dtype(np.float32), "tensor(double)": np.dtype(np.float64),
               "tensor(float16)": np.dtype(np.float16), "tensor(bool)": np.dtype(np.bool_)}
_MISSING = object()


def _meta_field(meta: dict, key: str, kind: type, meta_path: Path, default=_MISSING):
    """``meta[key]`` of type ``kind``; a RuntimeFormatError naming the field otherwise."""
    if key not in meta:
        if default is not _MISSING:
            return default
        raise RuntimeFormatError(f"{meta_path} lacks the field '{key}'; the export is damaged: export it again")
    value = meta[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        names = {dict: "mapping", list: "list", int: "integer", (int, float): "number"}
        raise RuntimeFormatError(f"{meta_path}: '{key}' must be a {names.get(kind, kind)}, got {value!r}")
    return value


def _meta_number(meta: dict, key: str, meta_path: Path, *, low: float, high: float | None = None, kind=float,
                 prefix: str = "", default=_MISSING) -> float:
    """A finite number (``kind`` int: an integer) in [low, high] from meta.json; a RuntimeFormatError naming it."""
    if key not in meta and default is not _MISSING:
        return default
    value = _meta_field(meta, key, (int, float) if kind is float else int, meta_path)
    if not (np.isfinite(value) and value >= low and (high is None or value <= high)):
        rng = f"[{low:g}, {high:g}]" if high is not None else f">= {low:g}"
        what = "integer" if kind is int else "number"
        raise RuntimeFormatError(f"{meta_path}: '{prefix}{key}' must be a finite {what} {rng}, got {value!r}")
    return float(value) if kind is float else int(value)


def _meta_choice(meta: dict, key: str, choices: Sequence[str], meta_path: Path, default: str) -> str:
    value = meta.get(key, default)
    if value not in choices:
        raise RuntimeFormatError(f"{meta_path}: 'tracker_config.{key}' must be one of {list(choices)}, got {value!r}")
    return value


def _meta_dtype(meta: dict, key: str, meta_path: Path) -> np.dtype:
    """meta.json's float dtype name (``float32`` when absent: older exports); a RuntimeFormatError for any other."""
    value = meta.get(key, "float32")
    if value not in ("float32", "float64", "float16"):
        raise RuntimeFormatError(f"{meta_path}: '{key}' must be float32, float64 or float16 (the graphs' float "
                                 f"type), got {value!r}")
    return np.dtype(value)


class OnnxTracker:
    """The silhouette tracker on ONNX Runtime (numpy in, numpy out; never imports torch).

    Args:
        export_dir: a folder written by :func:`torchsil.deploy.onnx_export.export_onnx` (``export/export_onnx.py``).
        threads: ONNX Runtime intra-op threads per session (1: everything runs on the calling thread).
        providers: ONNX Runtime execution providers (default ``["CPUExecutionProvider"]``).

    Raises:
        FileNotFoundError: ``export_dir`` or one of its files does not exist.
        RuntimeFormatError: ``meta.json`` is not a torchsil ONNX export's; it was written by an older torchsil
            (no export id: export again); a field is missing or out of range, or contradicts the graphs' input and
            output names, sizes or dtypes (``pose_dim``, ``obs_dim``, ``num_relevance``, ``dtype``, ...: the
            message names the field and the graph); the files come from different exports.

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
        try:
            settle(root)  # an export killed while its folder was swapped in is completed first
        except UnsettledOutput as e:
            raise RuntimeFormatError(f"{root}: {e.strerror}") from None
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
        if meta.get("export_id") is None:  # written before export ids tied the files together (torchsil < 0.2)
            raise RuntimeFormatError(f"{root} was exported by an older torchsil (its meta.json has no 'export_id' "
                                     f"tying the graphs together): export it again with 'torchsil export'")
        files = _meta_field(meta, "files", dict, meta_path)
        cfg = _meta_field(meta, "tracker_config", dict, meta_path)
        self.config = RuntimeConfig(
            _meta_number(cfg, "activity_floor", meta_path, low=0.0, prefix="tracker_config."),
            int(_meta_number(cfg, "patience", meta_path, low=1, kind=int, prefix="tracker_config.")),
            int(_meta_number(cfg, "auto_candidates", meta_path, low=1, kind=int, prefix="tracker_config.")),
            int(_meta_number(cfg, "n_points", meta_path, low=3, kind=int, prefix="tracker_config.")),
            _meta_number(cfg, "heading_radius", meta_path, low=0.0, prefix="tracker_config.", default=0.0),
            _meta_choice(cfg, "default_mode", MODES, meta_path, "offline"))
        try:
            self.decoder = PoseDecoder(_meta_field(meta, "codec", dict, meta_path))
        except RuntimeFormatError as e:
            raise RuntimeFormatError(f"{meta_path}: 'codec': {e}") from None
        self.pose_dim = int(_meta_number(meta, "pose_dim", meta_path, low=1, kind=int))
        self.obs_dim = int(_meta_number(meta, "obs_dim", meta_path, low=1, kind=int))
        self.num_relevance = int(_meta_number(meta, "num_relevance", meta_path, low=1, kind=int))
        self.fps = _meta_number(meta, "fps", meta_path, low=1.0, high=1000.0)
        self.angle_names = tuple(_meta_field(meta, "angle_names", list, meta_path))
        self.dtype = _meta_dtype(meta, "dtype", meta_path)  # of the step and observation graphs
        self.descriptor_dtype = _meta_dtype(meta, "descriptor_dtype", meta_path)
        if self.decoder.dim != self.pose_dim:
            raise RuntimeFormatError(f"{meta_path}: codec pose dim {self.decoder.dim} != pose_dim {self.pose_dim}")
        if self.angle_names != self.decoder.angle_names:
            raise RuntimeFormatError(f"{meta_path}: 'angle_names' ({len(self.angle_names)} names) differ from the "
                                     f"codec's {len(self.decoder.angle_names)} (pose_dim - 1 = {self.pose_dim - 1})")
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
            if not isinstance(files.get(key), str):
                raise RuntimeFormatError(f"{meta_path}: 'files' must name the '{key}' graph, got "
                                         f"{files.get(key)!r}")
            path = root / files[key]
            if not path.is_file():
                raise FileNotFoundError(f"the ONNX export at {root} lacks {path.name} (listed in meta.json)")
            self.sessions[key] = ort.InferenceSession(str(path), options, providers=providers)
        ids = {key: s.get_modelmeta().custom_metadata_map.get("export_id") for key, s in self.sessions.items()}
        ids["meta.json"] = meta.get("export_id")
        if len(set(ids.values())) > 1:  # graphs of another export copied in: refuse the mixture
            raise RuntimeFormatError(f"{root} mixes files of different exports (export ids {ids}); export the "
                                     f"folder again as a whole")
        self._check_graphs(meta_path)
        desc = meta.get("descriptor")
        if isinstance(desc, dict) and "n_points" in desc and desc["n_points"] != self.config.n_points:
            raise RuntimeFormatError(f"{meta_path}: 'tracker_config.n_points' is {self.config.n_points}, "
                                     f"'descriptor.n_points' {desc['n_points']!r}; export the folder again")
        self.hypothesis_tables: HypothesisTables | None = None  # the offline / online modes' data (examples.npz)
        if "examples" in files:
            path = root / str(files["examples"])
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
            tz, tx = self.hypothesis_tables.z.shape[1], self.hypothesis_tables.x.shape[1]
            if (tz, tx) != (self.obs_dim, self.pose_dim):
                raise RuntimeFormatError(f"{path} holds examples of z [*, {tz}] and x [*, {tx}], meta.json says "
                                         f"'obs_dim' {self.obs_dim} and 'pose_dim' {self.pose_dim}")
            said = meta.get("hypotheses")
            n_said = said.get("examples") if isinstance(said, dict) else None
            if n_said is not None and n_said != self.hypothesis_tables.z.shape[0]:
                raise RuntimeFormatError(f"{meta_path}: 'hypotheses.examples' is {n_said!r}, {path.name} holds "
                                         f"{self.hypothesis_tables.z.shape[0]}; export the folder again")
        self._bound: _BoundStep | None = None

    def _check_graphs(self, meta_path: Path) -> None:
        """Every meta.json size and dtype against the graphs' inputs and outputs (names, static dims, dtypes); a
        RuntimeFormatError naming the meta.json field and the graph it contradicts."""
        m, d, p = self.pose_dim, self.obs_dim, self.num_relevance
        p_obs = self.meta.get("num_relevance_observation")
        if p_obs is not None:
            p_obs = int(_meta_number(self.meta, "num_relevance_observation", meta_path, low=1, kind=int))
        x, dsc, b = ("dtype", self.dtype), ("descriptor_dtype", self.descriptor_dtype), (None, np.dtype(np.bool_))
        expected = {  # graph → [(input / output, name, [(meta field, size) | None per dim], (meta field, dtype))]
            "tracker_step": [("input", "x_prev", [None, ("pose_dim", m)], x),
                             ("input", "x_prev2", [None, ("pose_dim", m)], x),
                             ("input", "z", [None, ("obs_dim", d)], x), ("input", "empty", [None], b),
                             ("output", "x", [None, ("pose_dim", m)], x),
                             ("output", "activity", [None, ("num_relevance", p)], x)],
            "observation": [("input", "z", [None, ("obs_dim", d)], x), ("output", "x", [None, ("pose_dim", m)], x),
                            ("output", "activity", [None, ("num_relevance_observation", p_obs)], x)],
            "descriptor": [("input", "points", [None, ("tracker_config.n_points", self.config.n_points), None], dsc),
                           ("input", "valid", [None, ("tracker_config.n_points", self.config.n_points)], b),
                           ("output", "z", [None, ("obs_dim", d)], dsc)],
        }
        for key, specs in expected.items():
            session = self.sessions[key]
            args = {"input": {a.name: a for a in session.get_inputs()},
                    "output": {a.name: a for a in session.get_outputs()}}
            graph = self.meta["files"][key]
            for io, name, dims, (dtype_field, dtype) in specs:
                arg = args[io].get(name)
                if arg is None:
                    raise RuntimeFormatError(f"{meta_path}: the graph {graph} has no {io} '{name}' (its {io}s: "
                                             f"{sorted(args[io])}); the export is damaged: export it again")
                shape = list(arg.shape)
                if len(shape) != len(dims):
                    raise RuntimeFormatError(f"{meta_path}: the graph {graph}'s {io} '{name}' has {len(shape)} "
                                             f"dimensions {shape}, expected {len(dims)}; export it again")
                for have, want in zip(shape, dims):
                    if want is None or want[1] is None or not isinstance(have, int):
                        continue  # a dynamic dimension, or a size meta.json does not give
                    if have != want[1]:
                        raise RuntimeFormatError(f"{meta_path}: '{want[0]}' is {want[1]}, but the graph {graph}'s "
                                                 f"{io} '{name}' has size {have} there {shape}; meta.json and the "
                                                 f"graphs disagree: export the folder again")
                have_dtype = _ORT_DTYPES.get(arg.type)
                if have_dtype != dtype:
                    field = f"'{dtype_field}' is {dtype.name}" if dtype_field else f"expected {dtype.name}"
                    raise RuntimeFormatError(f"{meta_path}: {field}, but the graph {graph}'s {io} '{name}' is "
                                             f"{arg.type}; meta.json and the graphs disagree: export the folder again")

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

    def track_observations(self, z, empty=None, init: str | np.ndarray = "auto", *, mode: str = "auto",
                           hypotheses: int = DEFAULT_HYPOTHESES, start_frame: int | None = None,
                           reinit: bool = True) -> OnnxTrackResult:
        """:meth:`track` from descriptors z [T, d] (and empty [T] bool) instead of masks.

        Raises:
            ValueError: as :meth:`track`, naming 'z' (fewer than 2 frames) instead of 'masks'.
        """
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
