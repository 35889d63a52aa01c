"""``tracker_step.onnx`` built node by node: :meth:`torchsil.tracking.tracker.Tracker.step` in as few ONNX nodes as
its constants allow.

At batch 1 ONNX Runtime spends about 0.5-1 µs per node on dispatch, shape inference and output allocation, more
than most of these nodes compute, so the step's cost is mostly its node count (plus ~4 µs per ``run`` for the
session itself). :class:`~torchsil.deploy.onnx_export.TrackerStepGraph` traced by ``torch.onnx.export`` gives 34
nodes after ONNX Runtime's own fusions (40 before); this module writes the same step as 13-23 nodes, 18 for the
default model (``benchmarks/bench_onnx.py`` times both in one run):

* every product is a ``Gemm`` (ONNX Runtime's ``MatMul`` costs ~1 µs more per call at batch 1);
* eq. 2 as one product: ``x̂ = [x_prev, x_prev2] @ M``, ``M = [(2(I + A) + B)ᵀ ; −(I + A)ᵀ]`` (folded in float64);
* eq. 4 as ``log φ = min(u'·G + c − (u' ∘ u') @ ω, 0)``, ``u' = u − μ``
  (:func:`torchsil.learning.kernels.fold_centres`: the centred expansion of
  :func:`~torchsil.learning.kernels.folded_log_kernel`), where the kernel input u is ``[x̂_c, z]``, or only ``z``
  when every β_x is 0 (K_x ≡ 1: the x̂ columns would add ``0 · ‖x̂ − x_k‖²``);
* eq. 3 as ``x = basis @ Dᵀ + x̂_c @ Cᵀ + z @ Lᵀ + bias``, one Gemm on ``[basis, x̂_c, z]``, the x̂_c columns only
  when C ≠ 0 and the z columns only when the linear observation term L ≠ 0 (``basis @ Dᵀ + bias`` when both are
  0); basis is φ, or ``softmax(log φ)`` for a normalised regressor
  (:func:`torchsil.learning.regressor.kernel_basis`);
* the heading circle (``TrackerConfig.heading_radius = r > 0``,
  :func:`torchsil.tracking.tracker.on_heading_circle`) as ``r · LpNormalization(x[:, :2])``. Torch's
  ``pair · (r / max(‖pair‖, 1e-6))`` takes three nodes (norm, floor, quotient) where LpNormalization takes one:
  written that way the default step measured 2-3 µs slower (22.1 against 20.1 µs, best of 12 interleaved rounds
  through IOBinding). The two agree to rounding wherever ‖pair‖ ≥ 1e-6, and at pair = 0 (both give 0). A pair
  shorter than 1e-6 but not 0 (10⁻⁸ of the circle) differs in length only: torch shrinks it to r·‖pair‖/1e-6,
  the graph puts it on the circle; both keep its direction, so the decoded heading is the same
  (``tests/deploy/test_step_graph.py`` checks the three cases). x̂_c (x̂ on its circle) is built only when the
  kernel or C reads it;
* the ``empty`` rows (they coast on x̂_c, activity 0) as ``where`` before the output's heading circle:
  ``x = circle(where(empty, x̂, x_regressed))``, which is ``where(empty, circle(x̂), circle(x_regressed))``.

Dropping the x̂ columns (β_x = 0), the C term (C = 0) and the z columns (L = 0) is exact for finite inputs; the
rest is the same algebra as ``Tracker.step`` in another order (float32 rounding apart:
``tests/deploy/test_step_graph.py`` holds the graph against ``Tracker.step``, a per-kernel float64 loop and the
traced reference graph, in each of those cases, and in float64 to 1e-9). The default model (β_x = 0, C = 0, L ≠ 0,
normalised, r > 0) gives 19 nodes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from torchsil.learning.kernels import fold_centres
from torchsil.tracking.tracker import Tracker

__all__ = ["FoldedStep", "fold_step", "step_graph"]


@dataclass(frozen=True)
class FoldedStep:
    """The constants of one tracking step folded in float64 (:func:`fold_step`), with which terms survive.

    Attributes:
        M: [2m, m], eq. 2 on ``[x_prev, x_prev2]``.
        mu: [n], G: [n, p], c: [p], omega: [n, 1]: eq. 4 on the kernel input u (n = m + d, or d when
            ``kernel_reads_x`` is False).
        H: [p (+ m) (+ d), m]: eq. 3 on ``[basis, x̂_c, z]`` (x̂_c only when ``uses_c``, z only when
            ``uses_linear_z``). bias: [m].
        kernel_reads_x: some β_x > 0 (else K_x ≡ 1 and u = z).
        uses_c: C ≠ 0.
        uses_linear_z: L ≠ 0 (the regressor's linear observation term).
        normalise: basis = softmax(log φ) instead of φ.
        heading_radius: r of the heading circle (≤ 0: none).
    """

    M: np.ndarray
    mu: np.ndarray
    G: np.ndarray
    c: np.ndarray
    omega: np.ndarray
    H: np.ndarray
    bias: np.ndarray
    kernel_reads_x: bool
    uses_c: bool
    uses_linear_z: bool
    normalise: bool
    heading_radius: float

    @property
    def pose_dim(self) -> int:
        """m."""
        return self.M.shape[1]

    @property
    def obs_dim(self) -> int:
        """d."""
        return self.mu.shape[0] - (self.pose_dim if self.kernel_reads_x else 0)

    @property
    def num_relevance(self) -> int:
        """p."""
        return self.G.shape[1]

    @property
    def reads_x_hat_c(self) -> bool:
        """Whether anything but the empty rows reads x̂_c (the kernel or the C term)."""
        return self.kernel_reads_x or self.uses_c


def fold_step(tracker: Tracker) -> FoldedStep:
    """The step's constants in float64 (module docstring): eq. 2 as one matrix, eq. 4 centred, eq. 3 stacked.

    Args:
        tracker: a :class:`~torchsil.tracking.tracker.Tracker` whose joint regressor is not observation-only.

    Returns:
        :class:`FoldedStep`.
    """
    if not isinstance(tracker, Tracker):
        raise TypeError(f"'tracker' must be a torchsil Tracker, got {type(tracker).__name__} instead")
    reg, dyn = tracker.regressor, tracker.dynamics
    if reg.observation_only:
        raise ValueError("the tracker's joint 'regressor' must not be observation_only (its step reads x̂)")
    m = tracker.pose_dim
    with torch.no_grad():
        A, B = dyn.A.double().cpu(), dyn.B.double().cpu()
        eye = torch.eye(m, dtype=torch.float64)
        M = torch.cat([(2.0 * (eye + A) + B).T, -(eye + A).T], 0)  # [2m, m]
        x_k, z_k = reg.x_k.double().cpu(), reg.z_k.double().cpu()
        beta_x = reg.beta_x.double().cpu().expand(x_k.shape[1])
        w_z = reg.beta_z.double().cpu().expand(z_k.shape[1])
        kernel_reads_x = bool((beta_x > 0).any())
        if kernel_reads_x:
            mu, G, c, omega = fold_centres(torch.cat([x_k, z_k], 1), torch.cat([beta_x, w_z]))
        else:
            mu, G, c, omega = fold_centres(z_k, w_z)
        C, D = reg.C.double().cpu(), reg.D.double().cpu()
        uses_c = bool((C != 0).any())
        L = reg.L.double().cpu()
        uses_linear_z = bool((L != 0).any())
        H = torch.cat([D.T] + ([C.T] if uses_c else []) + ([L.T] if uses_linear_z else []), 0)  # [p (+ m) (+ d), m]
        bias = reg.bias.double().cpu()
    return FoldedStep(M=M.numpy(), mu=mu.numpy(), G=G.numpy(), c=c.numpy(), omega=omega.numpy(),
                      H=H.contiguous().numpy(), bias=bias.numpy(), kernel_reads_x=kernel_reads_x, uses_c=uses_c,
                      uses_linear_z=uses_linear_z, normalise=bool(reg.normalise),
                      heading_radius=float(tracker.config.heading_radius))


def step_graph(folded: FoldedStep, dtype: np.dtype | str = np.float32, *, opset: int = 18,
               batch: str = "batch"):
    """The ONNX graph of one step: ``x_prev [B, m], x_prev2 [B, m], z [B, d], empty [B] bool → x [B, m],
    activity [B, p]`` (the contract of :class:`~torchsil.deploy.onnx_export.TrackerStepGraph`).

    Args:
        folded: the constants (:func:`fold_step`).
        dtype: float32 or float64, of the inputs, outputs and stored constants.
        opset: the ONNX opset, ≥ 13 (the ops used exist unchanged from opset 13 on).
        batch: the name of the dynamic batch axis.

    Returns:
        an ``onnx.ModelProto`` (not yet checked or given metadata: :func:`torchsil.deploy.onnx_export.export_onnx`
        does both).
    """
    import onnx
    from onnx import helper, numpy_helper

    dtype = np.dtype(dtype)
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"'dtype' must be float32 or float64, got {dtype} instead")
    if not isinstance(opset, int) or opset < 13:
        raise ValueError(f"'opset' must be an int >= 13 (Split, Unsqueeze and Softmax as used here), got {opset!r} "
                         "instead")
    elem = helper.np_dtype_to_tensor_dtype(dtype)
    m, d, p = folded.pose_dim, folded.obs_dim, folded.num_relevance
    r = folded.heading_radius
    inits: list = []
    nodes: list = []

    def const(name: str, value) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def node(op: str, inputs: list[str], output: str | list[str], **attrs) -> str | list[str]:
        outs = [output] if isinstance(output, str) else output
        nodes.append(helper.make_node(op, inputs, outs, name=outs[0], **attrs))
        return output

    axis1 = "axis1"
    inits.append(numpy_helper.from_array(np.array([1], np.int64), axis1))

    def circle(x: str, tag: str) -> list[str]:
        """[r · pair / ‖pair‖, rest]: the parts of x on its heading circle (rest only when m > 2)."""
        pair, rest = x, None
        if m > 2:
            pair, rest = node("Split", [x, "heading_split"], [f"{tag}_pair", f"{tag}_rest"], axis=1)
        unit = node("LpNormalization", [pair], f"{tag}_pair_unit", axis=1, p=2)  # pair / ‖pair‖; 0 where 0
        return [node("Mul", [unit, "heading_radius"], f"{tag}_pair_c")] + ([rest] if rest is not None else [])

    if r > 0:
        if m < 2:
            raise ValueError(f"a heading circle needs a pose of at least 2 coordinates, got m = {m}")
        const("heading_radius", r)
        if m > 2:
            inits.append(numpy_helper.from_array(np.array([2, m - 2], np.int64), "heading_split"))
    xx = node("Concat", ["x_prev", "x_prev2"], "x_prev_pair", axis=1)  # [B, 2m]
    x_hat = node("Gemm", [xx, const("M", folded.M)], "x_hat")  # eq. 2, [B, m]
    x_hat_c = (circle(x_hat, "x_hat") if r > 0 else [x_hat]) if folded.reads_x_hat_c else []
    u = node("Concat", [*x_hat_c, "z"], "u", axis=1) if folded.kernel_reads_x else "z"  # [B, n]
    uc = node("Sub", [u, const("mu", folded.mu)], "u_centred")
    lin = node("Gemm", [uc, const("G", folded.G), const("c", folded.c)], "log_phi_linear")  # [B, p]
    sq = node("Mul", [uc, uc], "u_squared")
    quad = node("Gemm", [sq, const("omega", folded.omega)], "log_phi_quadratic")  # [B, 1]
    log_phi = node("Min", [node("Sub", [lin, quad], "log_phi_unclamped"), const("zero", 0.0)], "log_phi")
    phi = node("Exp", [log_phi], "phi")
    basis = node("Softmax", [log_phi], "basis", axis=1) if folded.normalise else phi
    extra = (x_hat_c if folded.uses_c else []) + (["z"] if folded.uses_linear_z else [])
    feats = node("Concat", [basis, *extra], "basis_features", axis=1) if extra else basis
    x_reg = node("Gemm", [feats, const("H", folded.H), const("bias", folded.bias)], "x_regressed")  # eq. 3
    keep = node("Unsqueeze", ["empty", axis1], "empty_rows")  # [B, 1]
    x_sel = node("Where", [keep, x_hat, x_reg], "x_selected" if r > 0 else "x")
    if r > 0:
        parts = circle(x_sel, "x")
        if len(parts) > 1:
            node("Concat", parts, "x", axis=1)
        else:  # m = 2: the pose is the pair
            node("Identity", parts, "x")
    node("Where", [keep, "zero", phi], "activity")

    def value(name, elem_type, shape):
        return helper.make_tensor_value_info(name, elem_type, shape)

    graph = helper.make_graph(
        nodes, "tracker_step",
        [value("x_prev", elem, [batch, m]), value("x_prev2", elem, [batch, m]), value("z", elem, [batch, d]),
         value("empty", onnx.TensorProto.BOOL, [batch])],
        [value("x", elem, [batch, m]), value("activity", elem, [batch, p])], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
