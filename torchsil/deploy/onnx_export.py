"""ONNX export of a trained tracker: three graphs and a ``meta.json`` that :mod:`torchsil.runtime` runs without torch.

``export_onnx(model, out_dir)`` writes

* ``tracker_step.onnx``: ``x_prev [B, m], x_prev2 [B, m], z [B, d], empty [B] bool → x [B, m], activity [B, p]``,
  one tracking step: the dynamics (paper eq. 2) then the joint kernel regressor (paper eqs. 3-4); frames marked
  ``empty`` coast on the prediction (x = x̂, activity 0), exactly :meth:`torchsil.tracking.tracker.Tracker.step`;
* ``observation.onnx``: ``z [B, d] → x [B, m], activity [B, p_obs]``, the observation-only regressor
  (:meth:`~torchsil.tracking.tracker.Tracker.observe`), needed by automatic initialisation and re-initialisation;
* ``descriptor.onnx``: ``points [B, N, 2], valid [B, N] bool → z [B, K]`` (paper §2, any N);
* ``examples.npz`` (only when the model carries a hypothesis model): the training examples, mirror map, noise
  scales and dynamics of the offline / online tracking modes
  (:class:`torchsil.runtime.hypotheses.HypothesisTables`, plus ``export_id``), listed in meta.json's ``files``;
* ``meta.json``: angle names, pose dimension, fps, the pose codec as plain JSON (skeleton, channels, defaults:
  enough to decode poses to Euler angles without torch), the tracker's run-time settings and the versions.

The observation and descriptor graphs come from ``torch.onnx.export(..., dynamo=True)`` at the pinned
:data:`OPSET`; the step graph is written node by node from the folded constants
(:func:`torchsil.deploy.step_graph.step_graph`: 19 nodes for the default model where the traced
:class:`TrackerStepGraph` has 40, and ONNX Runtime pays per node at batch 1; :func:`export_traced_step` writes the
traced one, the reference the tests hold it against). Every graph has a dynamic batch axis (and a dynamic number
of points for the descriptor), is checked with ``onnx.checker`` and carries ``metadata_props`` (torchsil version,
model format, angle names, pose dim).

The tracker's state is explicit (RobustVideoMatting style): a caller feeds the two previous poses in and gets
the new pose out; the loop (initialisation, coasting, track-loss re-initialisation) lives in
:func:`torchsil.runtime.sequence.track_sequence`, which :class:`torchsil.runtime.OnnxTracker` and
:meth:`torchsil.tracking.tracker.Tracker.track` both run.
"""
from __future__ import annotations

import copy
import json
import os
import uuid
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from torchsil import __version__
from torchsil._checks import check_param
from torchsil.learning.kernels import fold_centres, folded_log_kernel
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.deploy.step_graph import fold_step, step_graph
from torchsil.runtime.conventions import MODEL_FORMAT, MODEL_FORMAT_VERSION, ONNX_FORMAT, ONNX_FORMAT_VERSION
from torchsil.tracking.model_io import read_model_file, load_model
from torchsil.tracking.tracker import Tracker, on_heading_circle

__all__ = ["export_onnx", "export_traced_step", "OPSET", "ONNX_FORMAT", "ONNX_FORMAT_VERSION", "STEP_FILE",
           "OBSERVATION_FILE", "DESCRIPTOR_FILE", "META_FILE", "TrackerStepGraph", "ObservationGraph", "codec_to_json"]

OPSET = 18  # pinned ONNX opset of every exported graph
STEP_FILE = "tracker_step.onnx"
OBSERVATION_FILE = "observation.onnx"
DESCRIPTOR_FILE = "descriptor.onnx"
META_FILE = "meta.json"
EXAMPLES_FILE = "examples.npz"
MAX_BATCH = 1 << 16  # upper bound of the dynamic batch dimension (a bound, not an allocation)
MAX_POINTS = 1 << 14  # upper bound of the descriptor's dynamic number of points


def _folded_kernel(reg: SparseKernelRegressor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Constants of paper eq. 4 folded for one matrix product (:func:`torchsil.learning.kernels.fold_centres`).

    With ``u = [x̂, z]`` (or ``u = z`` for the observation-only regressor), the centres ``V_k = [x_k, z_k]`` and the
    weights ``ω = [β_x (per dimension), β_z, …, β_z]``, the exponent of φ_k is ``−‖u − V_k‖²_ω``, evaluated by
    :func:`~torchsil.learning.kernels.folded_log_kernel`: one matrix product instead of a [B, p, n] broadcast keeps
    the step at microseconds, and centring keeps float32's loss to cancellation small.

    Returns:
        μ [n], G [n, p], c [p], ω [n, 1] (float64) with n = m + d (or d).
    """
    z_k = reg.z_k.double()
    w_z = reg.beta_z.double().expand(z_k.shape[1])
    if reg.observation_only:
        return fold_centres(z_k, w_z)
    x_k = reg.x_k.double()
    return fold_centres(torch.cat([x_k, z_k], 1), torch.cat([reg.beta_x.double().expand(x_k.shape[1]), w_z]))


class TrackerStepGraph(nn.Module):
    """Export-only form of :meth:`Tracker.step` (paper eqs. 2-4), folded into a handful of matrix products: the
    traced reference of ``tracker_step.onnx`` (:func:`export_traced_step`; the exported graph itself is written
    node by node by :mod:`torchsil.deploy.step_graph`, half the nodes).

    The same mathematics as ``Tracker.step(x_prev, x_prev2, z, empty)``, rearranged into few products:

    * eq. 2 by :class:`~torchsil.learning.dynamics.Dynamics` itself (the tracker's module, a submodule here);
    * eq. 4 as ``φ = exp(min(v'·G + c − (v' ∘ v') @ ω, 0))``, ``v' = [x̂, z] − μ``
      (:func:`torchsil.learning.kernels.folded_log_kernel` on the constants of :func:`_folded_kernel`);
    * eq. 3 as ``x = [φ, x̂, z] @ [Dᵀ ; Cᵀ ; Lᵀ] + bias`` (φ / Σφ in place of φ for a normalised regressor);
    * with ``config.heading_radius > 0``, x̂ and x get their heading pair rescaled to that radius by
      :func:`~torchsil.tracking.tracker.on_heading_circle`, as in ``Tracker.step`` (a branch on a constant,
      resolved while tracing, not in the graph);
    * the ``empty`` branch of ``Tracker.step`` as a ``where``: empty rows keep x̂ and get activity 0.

    Constants are folded in float64 and stored in the tracker's dtype. ``tests/runtime`` holds the graph against
    ``Tracker.step``.

    Args:
        tracker: the tracker whose dynamics and joint regressor it evaluates.

    Shape:
        ``forward(x_prev [B, m], x_prev2 [B, m], z [B, d], empty [B] bool) → (x [B, m], activity [B, p])``.
    """

    def __init__(self, tracker: Tracker):
        super().__init__()
        reg = tracker.regressor
        dtype = reg.x_k.dtype
        self.dynamics = copy.deepcopy(tracker.dynamics)  # eq. 2, the module's own forward
        mu, G, c, omega = _folded_kernel(reg)
        H = torch.cat([reg.D.double().T, reg.C.double().T, reg.L.double().T], 0)  # [p+m+d, m]
        for name, value in (("mu", mu), ("G", G), ("c", c), ("omega", omega), ("H", H), ("bias", reg.bias)):
            self.register_buffer(name, value.detach().to(dtype).clone())
        self.heading_radius = float(getattr(tracker.config, "heading_radius", 0.0))
        self.normalise = bool(reg.normalise)

    def forward(self, x_prev: Tensor, x_prev2: Tensor, z: Tensor, empty: Tensor) -> tuple[Tensor, Tensor]:
        """x̂ (eq. 2), φ (eq. 4), x (eq. 3); rows marked ``empty`` coast: x = x̂, activity 0."""
        x_hat = on_heading_circle(self.dynamics(x_prev, x_prev2), self.heading_radius)  # [B, m]
        v = torch.cat([x_hat, z], 1)  # [B, m+d]
        log_phi = folded_log_kernel(v, self.mu, self.G, self.c, self.omega)  # [B, p]
        phi = torch.exp(log_phi)
        basis = torch.softmax(log_phi, dim=1) if self.normalise else phi  # regressor.kernel_basis
        x = on_heading_circle(torch.cat([basis, x_hat, z], 1) @ self.H + self.bias, self.heading_radius)  # [B, m]
        keep = empty[:, None]  # [B, 1]
        return torch.where(keep, x_hat, x), torch.where(keep, torch.zeros_like(phi), phi)


class ObservationGraph(nn.Module):
    """Export-only form of :meth:`Tracker.observe`, the observation-only regressor (C = 0, K_x ≡ 1; paper §6).

    ``φ = exp(min(z'·G + c − (z' ∘ z') @ ω, 0))``, ``z' = z − μ``, ``x = [φ, z] @ [Dᵀ ; Lᵀ] + bias``
    (φ/Σφ for a normalised regressor; :func:`torchsil.learning.kernels.folded_log_kernel` on :func:`_folded_kernel`).

    Shape:
        ``forward(z [B, d]) → (x [B, m], activity [B, p_obs])``.
    """

    def __init__(self, tracker: Tracker):
        super().__init__()
        reg = tracker.observation_regressor
        if not reg.observation_only:
            raise ValueError("the tracker's 'observation_regressor' must be observation_only (C = 0, K_x = 1)")
        dtype = reg.z_k.dtype
        mu, G, c, omega = _folded_kernel(reg)
        H = torch.cat([reg.D.double().T, reg.L.double().T], 0)  # [p_obs + d, m]
        for name, value in (("mu", mu), ("G", G), ("c", c), ("omega", omega), ("H", H), ("bias", reg.bias)):
            self.register_buffer(name, value.detach().to(dtype).clone())
        self.normalise = bool(reg.normalise)

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """x = r(z) and its kernel activity."""
        log_phi = folded_log_kernel(z, self.mu, self.G, self.c, self.omega)  # [B, p_obs]
        phi = torch.exp(log_phi)
        basis = torch.softmax(log_phi, dim=1) if self.normalise else phi  # regressor.kernel_basis
        return torch.cat([basis, z], 1) @ self.H + self.bias, phi


def codec_to_json(codec) -> dict:
    """A :class:`~torchsil.mocap.pose.PoseCodec` as plain JSON data (lists and numbers, no tensors).

    The layout is ``PoseCodec.to_dict()`` with tensors turned into nested lists, so
    ``PoseCodec.from_dict(codec_to_json(c))`` rebuilds the codec and :mod:`torchsil.runtime` decodes without torch.
    """
    d = codec.to_dict()
    sk = d["skeleton"]
    return {
        "skeleton": {"joint_names": list(sk["joint_names"]), "parents": [int(p) for p in sk["parents"]],
                     "offsets": sk["offsets"].tolist(), "rotation_orders": list(sk["rotation_orders"]),
                     "end_sites": {str(int(j)): o.tolist() for j, o in sk["end_sites"].items()}, "up": sk["up"]},
        "channels": [[int(j), int(c)] for j, c in d["channels"]],
        "defaults": d["defaults"].tolist(),
        "heading_scale": float(d["heading_scale"]),
    }


def _export_graph(module: nn.Module, args: tuple, input_names: list[str], output_names: list[str],
                  dynamic_shapes: dict, dim_names: dict[str, list[str | None]], props: dict[str, str],
                  path: Path):
    """Export one graph with dynamo, name its dynamic axes, add metadata, check it and save it."""
    with warnings.catch_warnings():
        # torch's own notices while tracing: the axes are named below; a deprecation inside torch.export
        warnings.filterwarnings("ignore", message=r".*axis name.*will not be used", category=UserWarning)
        warnings.filterwarnings("ignore", message=r".*LeafSpec.*", category=FutureWarning)
        program = torch.onnx.export(module.eval(), args, dynamo=True, opset_version=OPSET, input_names=input_names,
                                    output_names=output_names, dynamic_shapes=dynamic_shapes, verbose=False)
    proto = program.model_proto
    for value in list(proto.graph.input) + list(proto.graph.output):
        for axis, name in enumerate(dim_names.get(value.name, [])):
            dim = value.type.tensor_type.shape.dim[axis]
            if name is not None and not dim.HasField("dim_value"):
                dim.dim_param = name
    return _save_graph(proto, props, path)


def _save_graph(proto, props: dict[str, str], path: Path):
    """Add metadata to a graph, check it (``onnx.checker``, full check) and save it atomically."""
    import onnx

    onnx.helper.set_model_props(proto, props)
    proto.producer_name, proto.producer_version = "torchsil", __version__
    onnx.checker.check_model(proto, full_check=True)
    tmp = path.with_name(path.name + ".tmp")
    onnx.save(proto, str(tmp))
    os.replace(tmp, path)
    return proto


def export_traced_step(tracker: Tracker, path: str | Path, *, example_batch: int = 2):
    """:class:`TrackerStepGraph` traced by ``torch.onnx.export(dynamo=True)``: the reference form of
    ``tracker_step.onnx`` (same inputs, outputs and dynamic batch; 40 nodes where
    :func:`torchsil.deploy.step_graph.step_graph` writes 13-23), for tests and ``benchmarks/bench_onnx.py``.

    Args:
        tracker: the tracker (copied to the CPU; the caller's stays where it is).
        path: the ``.onnx`` file to write.
        example_batch: the batch size traced (the graph accepts any).

    Returns:
        the saved ``onnx.ModelProto``.
    """
    check_param("example_batch", example_batch, kind=int, low=1)
    tracker = copy.deepcopy(tracker).cpu().eval()
    dtype, m, d = tracker.regressor.x_k.dtype, tracker.pose_dim, tracker.regressor.obs_dim
    g = torch.Generator().manual_seed(0)
    B = example_batch
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    with torch.no_grad():
        args = (torch.randn(B, m, generator=g).to(dtype), torch.randn(B, m, generator=g).to(dtype),
                torch.rand(B, d, generator=g).to(dtype), torch.zeros(B, dtype=torch.bool))
        return _export_graph(TrackerStepGraph(tracker), args, ["x_prev", "x_prev2", "z", "empty"], ["x", "activity"],
                             {"x_prev": {0: batch}, "x_prev2": {0: batch}, "z": {0: batch}, "empty": {0: batch}},
                             {k: ["batch"] for k in ("x_prev", "x_prev2", "z", "empty", "x", "activity")},
                             {"torchsil_version": __version__, "graph": "tracker_step_traced"}, Path(path))


def export_onnx(model: str | Path | Tracker, out_dir: str | Path, *, train_config: dict | None = None,
                example_batch: int = 2, example_points: int | None = None) -> dict[str, Path]:
    """Export a trained tracker to ONNX for :class:`torchsil.runtime.OnnxTracker`.

    Args:
        model: a ``model.pt`` path (see :mod:`torchsil.tracking.model_io`) or a :class:`Tracker` with a codec.
        out_dir: the folder to write (created if needed; existing files of the same names are replaced).
        train_config: for a Tracker argument, the training config whose ``fps`` goes into meta.json (a model
            file brings its own).
        example_batch: the batch size traced for the observation and descriptor graphs (the graphs accept any
            batch size; the step graph is written node by node, :mod:`torchsil.deploy.step_graph`).
        example_points: the number of points traced by the descriptor (default: the tracker's ``n_points``;
            the graph accepts any number).

    Returns:
        ``{"tracker_step": path, "observation": path, "descriptor": path, "meta": path}`` (+ ``"examples"``
        with a hypothesis model). meta.json carries the tracker's training framing (``"framing"``,
        :meth:`torchsil.runtime.framing.Framing.to_json`, and ``"image_size"``) where the tracker has one.

    Raises:
        FileNotFoundError: ``model`` is a path with no file.
        torchsil.tracking.model_io.ModelFormatError: ``model`` is a file that is not a torchsil model.

    Example:
        >>> paths = export_onnx("runs/default/model.pt", "exports/default")  # doctest: +SKIP
        >>> sorted(paths)  # doctest: +SKIP
        ['descriptor', 'meta', 'observation', 'tracker_step']
    """
    if isinstance(model, (str, Path)):
        payload = read_model_file(model)  # FileNotFoundError / ModelFormatError, with the path in the message
        tracker = load_model(model)
        train_config = payload.get("train_config") or {}
    elif isinstance(model, Tracker):
        tracker = model
        train_config = dict(train_config or {})
    else:
        raise TypeError(f"'model' must be a model.pt path or a torchsil Tracker, got {type(model).__name__} instead")
    if tracker.codec is None:
        raise ValueError("'model' has no PoseCodec: the ONNX runtime must be able to decode its poses")
    check_param("example_batch", example_batch, kind=int, low=1)
    n_points = tracker.config.n_points if example_points is None else example_points
    check_param("example_points", n_points, kind=int, low=2)
    fps = float(train_config.get("fps", 30.0))
    check_param("fps", fps, kind=float, low=0.0, low_open=True)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    tracker = copy.deepcopy(tracker).cpu().eval()  # the caller's tracker stays where it is
    ref = tracker.regressor.x_k
    dtype = ref.dtype
    m, d, p = tracker.pose_dim, tracker.regressor.obs_dim, tracker.regressor.num_relevance
    p_obs = tracker.observation_regressor.num_relevance
    angle_names = list(tracker.codec.angle_names)
    export_id = uuid.uuid4().hex  # shared by meta.json and every graph: OnnxTracker refuses a mixed folder
    base_props = {"export_id": export_id, "torchsil_version": __version__,
                  "model_format": f"{MODEL_FORMAT}/{MODEL_FORMAT_VERSION}",
                  "onnx_format": f"{ONNX_FORMAT}/{ONNX_FORMAT_VERSION}", "angle_names": json.dumps(angle_names),
                  "pose_dim": str(m)}
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    points_dim = torch.export.Dim("n_points", min=2, max=MAX_POINTS)
    g = torch.Generator().manual_seed(0)
    B = example_batch

    with torch.no_grad():
        z_example = torch.rand(B, d, generator=g).to(dtype)
        _save_graph(step_graph(fold_step(tracker), str(dtype).replace("torch.", ""), opset=OPSET),
                    {**base_props, "graph": "tracker_step"}, out / STEP_FILE)
        _export_graph(ObservationGraph(tracker), (z_example,), ["z"], ["x", "activity"], {"z": {0: batch}},
                      {k: ["batch"] for k in ("z", "x", "activity")},
                      {**base_props, "graph": "observation"}, out / OBSERVATION_FILE)
        # the descriptor runs in float32 whatever the tracker's dtype: ONNX Runtime's CPU Atan has no float64 kernel
        descriptor = tracker.descriptor.float()
        points = torch.rand(B, n_points, 2, generator=g) * 100
        valid = torch.ones(B, n_points, dtype=torch.bool)
        _export_graph(descriptor, (points, valid), ["points", "valid"], ["z"],
                      {"points": {0: batch, 1: points_dim}, "valid": {0: batch, 1: points_dim}},
                      {"points": ["batch", "n_points"], "valid": ["batch", "n_points"], "z": ["batch"]},
                      {**base_props, "graph": "descriptor"}, out / DESCRIPTOR_FILE)

    import numpy as np
    import onnx

    files = {"tracker_step": STEP_FILE, "observation": OBSERVATION_FILE, "descriptor": DESCRIPTOR_FILE}
    hypotheses = None
    stale = out / EXAMPLES_FILE
    if tracker.hypothesis_model is not None:
        tables = tracker.hypothesis_tables()
        tmp = out / (EXAMPLES_FILE + ".tmp.npz")
        np.savez(tmp, export_id=np.array(export_id), **tables.arrays())
        os.replace(tmp, out / EXAMPLES_FILE)
        files["examples"] = EXAMPLES_FILE
        hypotheses = {"examples": int(tables.z.shape[0])}
    elif stale.is_file():  # an older export's examples must not outlive it
        stale.unlink()

    meta: dict[str, Any] = {
        "format": ONNX_FORMAT, "format_version": ONNX_FORMAT_VERSION, "export_id": export_id,
        "files": files, "hypotheses": hypotheses,
        "angle_names": angle_names, "pose_dim": m, "obs_dim": d, "num_relevance": p,
        "num_relevance_observation": p_obs, "fps": fps, "dtype": str(dtype).replace("torch.", ""), "descriptor_dtype": "float32",
        "codec": codec_to_json(tracker.codec),
        "tracker_config": asdict(tracker.config),
        "descriptor": {"k": tracker.descriptor.k, **tracker.descriptor.config},
        "versions": {"torchsil": __version__, "torch": torch.__version__, "onnx": onnx.__version__,
                     "opset": OPSET, "model_format": MODEL_FORMAT_VERSION},
    }
    if tracker.framing is not None:  # the training framing, as model.pt stores it ("image_size": its side, as before)
        meta["framing"] = tracker.framing.to_json()
        meta["image_size"] = int(tracker.framing.size)
    tmp = out / (META_FILE + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, out / META_FILE)
    return {**{k: out / v for k, v in files.items()}, "meta": out / META_FILE}
