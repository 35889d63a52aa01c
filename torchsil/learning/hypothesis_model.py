"""The training examples and noise scales the multiple-hypothesis tracking modes need (issue 10).

The offline (second-order Viterbi) and online (beam) modes of :mod:`torchsil.runtime.sequence` propose, at every
frame, the training examples (z_n, x_n) nearest in descriptor distance and their mirrors, and score paths with

* the unary U_t(x) = −log Σ_n exp(log w_n − ||z_t − z_n||²/(2σ_z²) − ½ Σ_i π_x,i (x_i − x_n,i)²) (a kernel density
  on the examples, w_n = 1, and their copied mirrors, w_n = e^−δ: :func:`torchsil.runtime.hypotheses.kde_unary`) and
* the transition V = ½ Σ_i π_d,i (x_t − f(x_{t-1}, x_{t-2}))_i² on the dynamics residual (paper eq. 2).

:func:`fit_hypothesis_model` keeps the examples (float32, optionally a random subset) and measures σ_z², π_x, π_d on
a validation sequence along its oracle candidates (:func:`torchsil.runtime.calibration.calibrate_scores`, the
recipe of ``studies/tracking_study/tracking_study.py``), then the copy penalty δ by the likelihood of the
validation poses (:func:`torchsil.runtime.calibration.calibrate_copy_penalty`). :class:`HypothesisModel` holds them
as fixed buffers; its :meth:`~HypothesisModel.tables` gives the torch-free
:class:`torchsil.runtime.hypotheses.HypothesisTables` both trackers run on.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import Tensor, nn

from torchsil._checks import check_param, check_shape
from torchsil.learning.dynamics import Dynamics
from torchsil.mocap.mirror import mirror_map
from torchsil.mocap.pose import PoseCodec
from torchsil.runtime.calibration import calibrate_copy_penalty, calibrate_scores, dynamics_residual_var
from torchsil.runtime.hypotheses import HypothesisTables

__all__ = ["HypothesisModel", "fit_hypothesis_model", "CALIBRATION_NEAREST"]

CALIBRATION_NEAREST = 20  # training examples per validation frame among which the oracle candidate is taken


class HypothesisModel(nn.Module):
    """Training examples (z_n, x_n), the mirror map and the noise scales as fixed buffers.

    Args:
        z: Tensor[N, d], x: Tensor[N, m]: the examples (stored float32).
        perm: Tensor[m] int, sign: Tensor[m]: the mirror map (:func:`torchsil.mocap.mirror.mirror_map`).
        var_z: σ_z² > 0. prec_x: Tensor[m], π_x. prec_d: Tensor[m], π_d.
        mirror_candidates: offer copied mirrors (False: the examples hold rendered mirrors).
        copy_penalty: δ ≥ 0, the prior log-odds against a copied mirror
            (:class:`torchsil.runtime.hypotheses.HypothesisTables`).
    """

    def __init__(self, z: Tensor, x: Tensor, perm: Tensor, sign: Tensor, var_z: float | Tensor, prec_x: Tensor,
                 prec_d: Tensor, mirror_candidates: bool | Tensor = True, copy_penalty: float | Tensor = 0.0):
        super().__init__()
        b = check_shape(z, "z", ["N", "d"])
        check_shape(x, "x", [b["N"], "m"])
        m = x.shape[1]
        for name, v in (("perm", perm), ("sign", sign), ("prec_x", prec_x), ("prec_d", prec_d)):
            check_shape(v, name, [m])
        var_z = float(var_z)
        check_param("var_z", var_z, low=0.0, low_open=True)
        copy_penalty = float(copy_penalty)
        check_param("copy_penalty", copy_penalty, low=0.0, high=math.inf, high_open=True)
        self.register_buffer("z", z.detach().to(torch.float32).clone())
        self.register_buffer("x", x.detach().to(torch.float32).clone())
        self.register_buffer("perm", perm.detach().to(torch.int64).clone())
        self.register_buffer("sign", sign.detach().to(torch.float32).clone())
        self.register_buffer("var_z", torch.tensor(var_z, dtype=torch.float64))
        self.register_buffer("prec_x", prec_x.detach().to(torch.float64).clone())
        self.register_buffer("prec_d", prec_d.detach().to(torch.float64).clone())
        # False: the examples hold the rendered mirrors of the poses (fit_hypothesis_model(mirrored=...)), so no
        # mirror candidate borrows its example's descriptor
        self.register_buffer("mirror_candidates", torch.tensor(bool(mirror_candidates)))
        self.register_buffer("copy_penalty", torch.tensor(copy_penalty, dtype=torch.float64))

    @property
    def num_examples(self) -> int:
        return int(self.z.shape[0])

    @classmethod
    def from_state_dict(cls, state: dict) -> "HypothesisModel":
        return cls(state["z"], state["x"], state["perm"], state["sign"], state["var_z"], state["prec_x"],
                   state["prec_d"], state.get("mirror_candidates", True),  # older files: copied mirrors,
                   state.get("copy_penalty", 0.0))  # counted like examples

    def tables(self, dynamics: Dynamics) -> HypothesisTables:
        """The torch-free tables (numpy copies) with ``dynamics``' A and B."""
        def np_(t):
            return t.detach().cpu().numpy()
        return HypothesisTables(z=np_(self.z), x=np_(self.x), perm=np_(self.perm), sign=np_(self.sign),
                                var_z=float(self.var_z), prec_x=np_(self.prec_x), prec_d=np_(self.prec_d),
                                A=np_(dynamics.A.double()), B=np_(dynamics.B.double()),
                                mirror_candidates=bool(self.mirror_candidates),
                                copy_penalty=float(self.copy_penalty))

    def extra_repr(self) -> str:
        return (f"examples={self.num_examples}, obs_dim={self.z.shape[1]}, pose_dim={self.x.shape[1]}, "
                f"mirror_candidates={bool(self.mirror_candidates)}, copy_penalty={float(self.copy_penalty):g}")


def fit_hypothesis_model(z_train: Tensor, x_train: Tensor, z_val: Tensor, x_val: Tensor, codec: PoseCodec,
                         dynamics: Dynamics, *, max_examples: int | None = None, seed: int = 0,
                         nearest: int = CALIBRATION_NEAREST, mirrored: tuple[Tensor, Tensor] | None = None,
                         x_train_seqs: Sequence[Tensor] | None = None) -> tuple[HypothesisModel, dict]:
    """Keep the training examples and measure the scores' noise scales on a validation sequence.

    Args:
        z_train: Tensor[N, d], x_train: Tensor[N, m]: the training pairs (non-empty frames only).
        z_val: Tensor[T, d], x_val: Tensor[T, m]: one validation sequence (T ≥ 3, consecutive frames).
        codec: the pose codec (for the mirror map). dynamics: the fitted second-order dynamics.
        max_examples: keep at most this many examples (a uniform random subset, in their original order);
            None keeps all. The noise scales are measured with the examples kept.
        seed: of the subset. nearest: candidates per validation frame for the oracle (P; 2P nearest examples
            with ``mirrored``, as the modes take them).
        mirrored: optional (z_m Tensor[N, d], x_m Tensor[N, m]): row n is the rendered mirror of example n (its
            pose through :func:`torchsil.mocap.mirror.mirror_map`, rendered and described like the training
            silhouettes: :func:`torchsil.training.data.mirror_features`). They join the examples (the same subset
            of rows), and the model offers no copied mirror candidates: the nearest-example search then finds
            either branch by its own silhouette.
        x_train_seqs: optional true pose sequences of the training set (Tensor[T_i, m] each, consecutive frames):
            π_d's variances are floored at the dynamics' own one-step residual along them
            (:func:`torchsil.runtime.calibration.dynamics_residual_var`), so that motions the validation sequence
            lacks are not held to its residual.

    With copied mirrors, their penalty δ is then chosen on the same validation sequence
    (:func:`torchsil.runtime.calibration.calibrate_copy_penalty`: the δ under which the true poses are likeliest).

    Returns:
        (HypothesisModel, diagnostics): {"examples": kept, "examples_total": N, "var_z", "prec_x_mean",
        "prec_d_mean", "oracle_error" (mean angle RMS of the validation oracle, deg), "prec_d_floored_by_training"
        (coordinates whose π_d the training sequences lowered), "copy_penalty",
        "copy_log_likelihood" (validation log-likelihood per δ tried; empty with rendered mirrors)}.
    """
    b = check_shape(z_train, "z_train", ["N", "d"])
    check_shape(x_train, "x_train", [b["N"], "m"])
    m = x_train.shape[1]
    check_shape(z_val, "z_val", ["T", b["d"]])
    check_shape(x_val, "x_val", [z_val.shape[0], m])
    if not isinstance(codec, PoseCodec):
        raise TypeError(f"'codec' must be a PoseCodec, got {type(codec).__name__} instead")
    if not isinstance(dynamics, Dynamics):
        raise TypeError(f"'dynamics' must be a Dynamics, got {type(dynamics).__name__} instead")
    if codec.dim != m:
        raise ValueError(f"'codec' has pose dim {codec.dim}, 'x_train' has {m}")
    N = b["N"]
    if max_examples is not None:
        check_param("max_examples", max_examples, kind=int, low=1)
    keep = np.arange(N)
    if max_examples is not None and max_examples < N:
        keep = np.sort(np.random.default_rng(seed).choice(N, size=max_examples, replace=False))
    zt = z_train.detach().cpu().double().numpy()[keep]
    xt = x_train.detach().cpu().double().numpy()[keep]
    if mirrored is not None:
        z_m, x_m = mirrored
        check_shape(z_m, "mirrored[0]", [N, b["d"]])
        check_shape(x_m, "mirrored[1]", [N, m])
        zt = np.concatenate([zt, z_m.detach().cpu().double().numpy()[keep]])
        xt = np.concatenate([xt, x_m.detach().cpu().double().numpy()[keep]])
    perm, sign = mirror_map(codec)
    A, B = dynamics.A.detach().cpu().double().numpy(), dynamics.B.detach().cpu().double().numpy()

    def predict(x1, x2):
        u = 2.0 * x1 - x2
        return u + u @ A.T + x1 @ B.T
    copies = mirrored is None
    dyn_var = None
    if x_train_seqs is not None:
        if isinstance(x_train_seqs, Tensor) or not isinstance(x_train_seqs, Sequence):
            raise TypeError("'x_train_seqs' must be a list of [T, m] tensors")
        for i, s in enumerate(x_train_seqs):
            check_shape(s, f"x_train_seqs[{i}]", ["T", m])
        dyn_var = dynamics_residual_var([s.detach().cpu().double().numpy() for s in x_train_seqs], predict)
    cal = calibrate_scores(z_val.detach().cpu().double().numpy(), x_val.detach().cpu().double().numpy(), zt, xt,
                           (perm, sign) if copies else None, predict,
                           nearest=min(nearest if copies else 2 * nearest, len(zt)), dynamics_var=dyn_var)
    model = HypothesisModel(torch.from_numpy(zt), torch.from_numpy(xt), torch.from_numpy(perm),
                            torch.from_numpy(sign), cal["var_z"], torch.from_numpy(cal["prec_x"]),
                            torch.from_numpy(cal["prec_d"]), mirror_candidates=copies)
    pen = calibrate_copy_penalty(z_val.detach().cpu().double().numpy(), x_val.detach().cpu().double().numpy(),
                                 model.tables(dynamics), nearest=min(nearest, len(zt)))
    model.copy_penalty.fill_(pen["copy_penalty"])
    diagnostics = {"examples": int(len(zt)), "examples_total": int(N if copies else 2 * N),
                   "mirrors": "copied (the example's descriptor)" if copies else "rendered",
                   "var_z": float(cal["var_z"]),
                   "prec_x_mean": float(np.mean(cal["prec_x"])), "prec_d_mean": float(np.mean(cal["prec_d"])),
                   "oracle_error": float(cal["oracle_error"]),
                   "prec_d_floored_by_training": cal["dynamics_floored"],
                   "copy_penalty": pen["copy_penalty"],
                   "copy_log_likelihood": {f"{k:g}": round(v, 3) for k, v in pen["log_likelihood"].items()}}
    return model, diagnostics
