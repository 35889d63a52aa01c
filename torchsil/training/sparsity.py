"""The sparsity rule of the hyperparameter searches: of the settings that validate about as well as the best, the
one that keeps the fewest relevance vectors (METHOD.md §8).

``Trial``               one scored setting: (error, sparsity key, the thing chosen, its info)
``sparsest_within``     the largest sparsity key (ν) within a relative tolerance of the best error
``sparsest_over_forms`` :func:`sparsest_within` per model form, then the fewest relevance vectors across the forms

The observation-only RVM (:mod:`~torchsil.training.observation_fit`) uses both, the joint search
(:mod:`~torchsil.training.joint_search`) the first for its ν sweep.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

__all__ = ["Trial", "sparsest_within", "sparsest_over_forms"]


class Trial(NamedTuple):
    """One scored setting of a search: its validation or selection ``error`` (degrees; inf for a failed fit), its
    sparsity ``key`` (larger is sparser: ν), the ``value`` the rule returns when it wins (a regressor, a setting)
    and its ``info`` (for :func:`sparsest_over_forms`: with ``n_relevance``)."""

    error: float
    key: float
    value: Any
    info: Any = None


def sparsest_within(trials: list, tolerance: float):
    """Of (error, sparsity key, ...) tuples (:class:`Trial` or plain): the one with the largest key among those whose
    error is within ``tolerance`` (relative) of the best (a one-standard-error-like rule that prefers fewer
    relevance vectors).

    Raises:
        FloatingPointError: every error is non-finite.
    """
    finite = [t for t in trials if math.isfinite(t[0])]
    if not finite:
        raise FloatingPointError("every setting tried failed (non-finite validation error)")
    best = min(t[0] for t in finite)
    return max((t for t in finite if t[0] <= best * (1 + tolerance)), key=lambda t: t[1])


def sparsest_over_forms(trials: dict, tolerance: float):
    """:func:`sparsest_within` per model form, then across the forms' picks by relevance count.

    Args:
        trials: form → (error, ν, regressor, info) tuples (:class:`Trial`), info with ``n_relevance``.
        tolerance: relative, as in :func:`sparsest_within`.

    Returns:
        the chosen tuple: within each form the largest ν within ``tolerance`` of that form's best error; of those
        picks (ν is not comparable across forms) the one with the fewest relevance vectors within ``tolerance``
        of the best pick's error.

    Raises:
        FloatingPointError: every error of every form is non-finite.

    Example:
        >>> t = {False: [(6.6, 3e2, None, {"n_relevance": 1000}), (6.9, 2e4, None, {"n_relevance": 343})],
        ...      True: [(6.6, 3e2, None, {"n_relevance": 1000}), (6.9, 2.5e4, None, {"n_relevance": 231})]}
        >>> sparsest_over_forms(t, 0.05)[3]["n_relevance"]
        231
    """
    picks = [sparsest_within(t, tolerance) for t in trials.values() if any(math.isfinite(e[0]) for e in t)]
    if not picks:
        raise FloatingPointError("every setting tried failed (non-finite validation error)")
    chosen = sparsest_within([Trial(t[0], -t[3]["n_relevance"], t) for t in picks], tolerance)
    return chosen.value
