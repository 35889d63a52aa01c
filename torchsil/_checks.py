"""Argument contracts shared by every public entry point.

Every public function checks its inputs with these helpers so that a bad argument fails at once with a
message that names the argument, what was expected and what was given.

This module does not import torch at import time (only :func:`check_tensor` / :func:`check_shape` need it,
and only when called), so the torch-free modules (:mod:`torchsil.video`, :mod:`torchsil.runtime`) share
:func:`check_param` with the rest.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Sequence

if TYPE_CHECKING:
    import torch

__all__ = ["check_shape", "match_shape", "check_tensor", "check_param", "check_probability"]


def check_tensor(x: Any, name: str) -> torch.Tensor:
    """Raise ``TypeError`` unless ``x`` is a ``torch.Tensor``; return it."""
    import torch

    if not isinstance(x, torch.Tensor):
        raise TypeError(f"'{name}' must be a torch.Tensor, got {type(x).__name__} instead")
    return x


def check_shape(x: Any, name: str, shape: Sequence[str | int]) -> dict[str, int]:
    """Check ``x`` against a symbolic shape such as ``["B", "N", 2]``.

    Symbols (strings) bind to the first size seen and must agree afterwards; ints must match exactly.
    ``"*"`` as the first entry allows any number of leading dimensions.

    Returns:
        the symbol → size bindings, so a caller can check several arguments against each other.

    Example:
        >>> import torch
        >>> check_shape(torch.zeros(4, 3), "points", ["N", 3])
        {'N': 4}
    """
    check_tensor(x, name)
    return match_shape(tuple(x.shape), name, shape)


def match_shape(actual: Sequence[int], name: str, shape: Sequence[str | int],
                bound: dict[str, int] | None = None) -> dict[str, int]:
    """The shape matching behind :func:`check_shape`, on a plain size tuple (numpy arrays, torch-free callers).

    Args:
        actual: the sizes to check.
        name: the argument's name for the message.
        shape: the symbolic shape (``"*"`` first: any leading dimensions).
        bound: symbols already bound (e.g. by another argument); they must match, and are shown in the message.

    Returns:
        the bindings, ``bound`` included.

    Example:
        >>> match_shape((5, 2), "points", ["N", 2], {"N": 5})
        {'N': 5}
    """
    spec = list(shape)
    actual = tuple(actual)  # no int(): under torch.export the sizes are symbolic and must stay so
    bound = dict(bound or {})
    leading = spec and spec[0] == "*"
    if leading:
        spec = spec[1:]
        ok_len = len(actual) >= len(spec)
        tail = actual[len(actual) - len(spec):] if ok_len else actual
    else:
        ok_len = len(actual) == len(spec)
        tail = actual
    want = "[" + ", ".join(str(bound.get(s, s)) if isinstance(s, str) else str(s) for s in shape) + "]"
    if not ok_len:
        raise ValueError(f"'{name}' must have shape {want}, got {list(actual)} instead")
    for sym, size in zip(spec, tail):
        if isinstance(sym, int):
            if size != sym:
                raise ValueError(f"'{name}' must have shape {want}, got {list(actual)} instead")
        else:
            if sym in bound and bound[sym] != size:
                raise ValueError(
                    f"'{name}' must have shape {want} (dimension {sym} = {bound[sym]}), got {list(actual)} instead"
                )
            bound[sym] = size
    return bound


def check_param(name: str, value: Any, *, kind: type | tuple[type, ...] = (int, float),
                low: float | None = None, high: float | None = None,
                low_open: bool = False, high_open: bool = False, choices: Sequence[Any] | None = None) -> Any:
    """Validate a scalar hyperparameter against a type, a range and/or a set of choices.

    Message template (as scikit-learn's): "The 'max_iter' parameter must be an int in [1, inf), got 0 instead".
    """
    kinds = kind if isinstance(kind, tuple) else (kind,)
    type_names = " or ".join(k.__name__ for k in kinds)
    if choices is not None:
        if value not in choices:
            raise ValueError(f"The '{name}' parameter must be one of {list(choices)}, got {value!r} instead")
        return value
    if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
        raise TypeError(f"The '{name}' parameter must be a {type_names}, got {value!r} instead")
    lo = "-inf" if low is None else low
    hi = "inf" if high is None else high
    interval = f"{'(' if low_open or low is None else '['}{lo}, {hi}{')' if high_open or high is None else ']'}"
    bad = (low is not None and (value < low or (low_open and value == low))) or (
        high is not None and (value > high or (high_open and value == high)))
    if bad or value != value:  # NaN fails every comparison
        raise ValueError(f"The '{name}' parameter must be a {type_names} in {interval}, got {value!r} instead")
    return value


def check_probability(name: str, value: Any) -> float:
    """A float in [0, 1]."""
    return float(check_param(name, value, kind=(int, float), low=0.0, high=1.0))
