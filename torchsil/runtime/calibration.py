"""The noise scales of the multiple-hypothesis scores, measured on a validation sequence (issue 10), torch-free.

The posterior cost of :mod:`torchsil.runtime.hypotheses` has four constants, each measured where the truth is known
(the validation sequence), as ``studies/tracking_study/tracking_study.py`` first did:

* σ_z², the per-dimension variance of the descriptor around the training example of the true pose, and π_x, the
  inverse variance of the true pose around that example (the training set's quantisation), in the KDE unary
  U_t(x) = −log Σ_n exp(log w_n − ||z_t − z_n||²/(2σ_z²) − ½ Σ_i π_x,i (x_i − x_n,i)²);
* π_d, the inverse residual variances of the dynamics (paper eq. 2) in the transition
  V = ½ Σ_i π_d,i (x_t − f(x_{t-1}, x_{t-2}))_i², taken along the best candidates (so it includes their
  quantisation, not only the dynamics' own one-step error) and floored at the dynamics' residual on the true
  training motion (:func:`dynamics_residual_var`);

all three by :func:`calibrate_scores`, along each validation frame's oracle candidate (the candidate nearest the
true pose, :func:`angle_rms`); and

* δ, the copy penalty: a copied mirror's kernel weighs w_n = exp(−δ) against a rendered example's 1, the δ of
  :data:`COPY_PENALTIES` under which the validation poses are likeliest (:func:`copy_log_likelihood`,
  :func:`calibrate_copy_penalty`).

:func:`torchsil.learning.hypothesis_model.fit_hypothesis_model` calls these and stores the results in the
:class:`~torchsil.runtime.hypotheses.HypothesisTables` both trackers run on. Loop references:
``tests/runtime/test_calibration.py``.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from torchsil.runtime.checks import as_array, check_int
from torchsil.runtime.hypotheses import (HypothesisTables, Predict, frame_candidates, nearest_examples,
                                         squared_distances)

__all__ = ["angle_rms", "calibrate_scores", "COPY_PENALTIES", "copy_log_likelihood", "calibrate_copy_penalty",
           "dynamics_residual_var"]


def angle_rms(X, x_true) -> np.ndarray:
    """RMS over angles of the wrapped difference in degrees (heading via atan2 of x[:2]): [K, m] vs [m] → [K]."""
    def ang(x):
        return np.concatenate([np.degrees(np.arctan2(x[..., 1], x[..., 0]))[..., None], x[..., 2:]], -1)
    d = ang(np.asarray(X, np.float64)) - ang(np.asarray(x_true, np.float64))[None]
    d = (d + 180.0) % 360.0 - 180.0
    return np.sqrt((d ** 2).mean(-1))


def calibrate_scores(z_val, x_val, z_train, x_train, mirror, predict: Predict, nearest: int = 20,
                     floor: float = 1e-2, dynamics_var=None) -> dict:
    """σ_z², π_x and π_d measured on a validation sequence along its oracle candidates (module docstring).

    The oracle candidate of a frame is the one (of its ``nearest`` training examples and their mirrors) nearest
    the true pose (:func:`angle_rms`); σ_z² is the mean per-dimension squared descriptor distance to it, π_x the
    inverse per-coordinate variance of the truth around it, π_d the inverse variance of the dynamics residual
    along the oracle path (variances floored at ``floor``, and the dynamics residual's at ``dynamics_var``).

    Args:
        z_val: ndarray[T, d], x_val: ndarray[T, m] (T ≥ 3); z_train: ndarray[N, d], x_train: ndarray[N, m].
        mirror: (perm, sign) or None. predict: the dynamics. nearest: P ≥ 1.
        dynamics_var: optional ndarray[m] ≥ 0, a floor for the dynamics residual's variance: the dynamics' own
            one-step residual on the true training sequences (:func:`dynamics_residual_var`). A validation walk
            holds still what a training run moves (the arms, the turn rate); from it alone, π_d would forbid those
            motions in any test that has them.

    Returns:
        {"var_z": float, "prec_x": ndarray[m], "prec_d": ndarray[m], "oracle_error": mean angle RMS (deg),
        "dynamics_floored": the number of coordinates whose π_d ``dynamics_var`` lowered}.
    """
    z_val, b = as_array(z_val, "z_val", ["T", "d"], dtype=np.float64)
    x_val, b = as_array(x_val, "x_val", [b["T"], "m"], b, dtype=np.float64)
    if b["T"] < 3:
        raise ValueError(f"'z_val' must hold at least 3 frames (the dynamics residual needs them), got {b['T']}")
    z_train, b = as_array(z_train, "z_train", ["N", b["d"]], b, dtype=np.float64)
    x_train, _ = as_array(x_train, "x_train", [b["N"], b["m"]], b, dtype=np.float64)
    idx = nearest_examples(squared_distances(z_val, z_train), check_int("nearest", nearest, 1, b["N"]))
    xo, zo, err = [], [], []
    for t in range(b["T"]):
        X, Z = frame_candidates(idx[t], x_train, z_train, mirror)
        e = angle_rms(X, x_val[t])
        k = int(np.argmin(e))
        xo.append(X[k])
        zo.append(Z[k])
        err.append(e[k])
    xo, zo = np.stack(xo), np.stack(zo)
    var_z = float(((z_val - zo) ** 2).sum(1).mean() / b["d"])
    prec_x = 1.0 / np.maximum(((x_val - xo) ** 2).mean(0), floor)
    r = xo[2:] - np.asarray(predict(xo[1:-1], xo[:-2]), np.float64)
    var_d = np.maximum((r ** 2).mean(0), floor)
    floored = 0
    if dynamics_var is not None:
        dynamics_var, _ = as_array(dynamics_var, "dynamics_var", [b["m"]], dtype=np.float64)
        if not np.all(np.isfinite(dynamics_var)) or np.any(dynamics_var < 0):
            raise ValueError("'dynamics_var' must be finite and >= 0")
        floored = int((dynamics_var > var_d).sum())
        var_d = np.maximum(var_d, dynamics_var)
    prec_d = 1.0 / var_d
    return {"var_z": max(var_z, 1e-12), "prec_x": prec_x, "prec_d": prec_d, "oracle_error": float(np.mean(err)),
            "dynamics_floored": floored}


#: the copy penalties δ (nats) :func:`calibrate_copy_penalty` chooses among: 0 (a copy counts as an example) to
#: 20 (a copy's kernel weighs e⁻²⁰: it only carries a frame no example explains)
COPY_PENALTIES = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0)


def copy_log_likelihood(z_val, x_val, tables: HypothesisTables, penalties=COPY_PENALTIES,
                        nearest: int = 20) -> np.ndarray:
    """The validation log-likelihood of the true poses under the candidate KDE, per copy penalty δ.

    For each frame t, the candidates of the ``nearest`` training examples nearest to z_t (and their copied
    mirrors, weighed exp(−δ)) give the conditional density of the pose (the KDE of the module docstring,
    without its constant)

        log p_δ(x_t | z_t) = log Σ_n w_n exp(−½ Σ_i π_x,i (x_t,i − x_n,i)²) − log Σ_n w_n,
        w_n = exp(−||z_t − z_n||²/(2σ_z²) − δ [n is a copy]),

    summed over the frames. δ = 0 scores a copy like the example it mirrors; a large δ leaves the copies only
    the frames that no example explains.

    Args:
        z_val: ndarray[T, d], x_val: ndarray[T, m], the validation sequence and its true poses.
        tables: the hypothesis tables (their σ_z², π_x and mirror map; ``copy_penalty`` is ignored).
        penalties: the δ ≥ 0 to score. nearest: examples per frame (clipped to the number of examples).

    Returns:
        ndarray[len(penalties)] float64.
    """
    z_val, b = as_array(z_val, "z_val", ["T", "d"], dtype=np.float64)
    x_val, b = as_array(x_val, "x_val", [b["T"], "m"], b, dtype=np.float64)
    as_array(tables.z, "tables.z", ["N", b["d"]])
    pen = np.asarray(penalties, np.float64).reshape(-1)
    if pen.size == 0 or not np.all(np.isfinite(pen)) or np.any(pen < 0):
        raise ValueError(f"'penalties' must be finite values >= 0, got {penalties!r}")
    P = min(check_int("nearest", nearest, 1), int(tables.z.shape[0]))
    idx = nearest_examples(squared_distances(z_val, tables.z), P)
    total = np.zeros(pen.size)
    px = np.asarray(tables.prec_x, np.float64)
    for t in range(b["T"]):
        X, Z = tables.candidates(idx[t])
        ez = ((Z - z_val[t]) ** 2).sum(1) / (2.0 * float(tables.var_z))  # [K]
        ex = 0.5 * (((X - x_val[t]) ** 2) * px).sum(1)  # [K]
        copy = np.zeros(X.shape[0])
        if tables.mirror_candidates:
            copy[P:] = 1.0
        a = -ez[None, :] - pen[:, None] * copy[None, :]  # [G, K] log w_n
        lo = a.max(1, keepdims=True)
        norm = lo[:, 0] + np.log(np.exp(a - lo).sum(1))
        b_ = a - ex[None, :]
        hi = b_.max(1, keepdims=True)
        total += hi[:, 0] + np.log(np.exp(b_ - hi).sum(1)) - norm
    return total


def calibrate_copy_penalty(z_val, x_val, tables: HypothesisTables, penalties=COPY_PENALTIES,
                           nearest: int = 20) -> dict:
    """The copy penalty δ of ``penalties`` that maximises :func:`copy_log_likelihood` on a validation sequence
    (the first of equal maxima, so the smallest).

    The copied mirrors are the modes' answer to poses the training set shows only mirrored (a right turn from
    left-turn examples); where the examples hold the mirrored poses themselves (a symmetric training set, seen
    from many views) the copies are a second, wrong vote on the branch, which the truth then does not favour.
    This measures which is the case on data with known poses, like σ_z² and π_x (:func:`calibrate_scores`).

    Returns:
        {"copy_penalty": δ, "log_likelihood": {δ: value}} (0 and an empty table without copied mirrors).
    """
    if not tables.mirror_candidates:
        return {"copy_penalty": 0.0, "log_likelihood": {}}
    ll = copy_log_likelihood(z_val, x_val, tables, penalties, nearest)
    pen = [float(p) for p in np.asarray(penalties, np.float64).reshape(-1)]
    return {"copy_penalty": pen[int(np.argmax(ll))], "log_likelihood": {p: float(v) for p, v in zip(pen, ll)}}


def dynamics_residual_var(x_seqs: Sequence, predict: Predict) -> np.ndarray | None:
    """The per-coordinate mean squared one-step residual x_t − f(x_{t-1}, x_{t-2}) of the dynamics along true pose
    sequences (each ndarray[T_i, m]; those under 3 frames add nothing), or None when no sequence has 3 frames.

    Shape: -> ndarray[m].
    """
    total, count = None, 0
    for i, x in enumerate(x_seqs):
        x, _ = as_array(x, f"x_seqs[{i}]", ["T", "m"], dtype=np.float64)
        if x.shape[0] < 3:
            continue
        r = x[2:] - np.asarray(predict(x[1:-1], x[:-2]), np.float64)
        total = (r * r).sum(0) if total is None else total + (r * r).sum(0)
        count += r.shape[0]
    return None if total is None else total / count
