"""Argument contracts shared by every public entry point, torch-free (numpy only).

Every public function checks its inputs with these helpers so that a bad argument fails at once with a
message that names the argument, what was expected and what was given. The torch side adds
:func:`torchsil._checks.check_tensor` and :func:`torchsil._checks.check_shape` on top of :func:`match_shape`.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

__all__ = ["match_shape", "check_param", "check_probability", "check_int", "check_array", "as_array", "check_pair",
           "as_bool_masks"]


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


def check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    """An int (Python or numpy) in ``[low, high]``; returned as a Python int."""
    return int(check_param(name, value, kind=(int, np.integer), low=low, high=high))


def check_array(x: Any, name: str, shape: Sequence[str | int], dtypes: Sequence[type] | None = None,
                bound: dict[str, int] | None = None) -> dict[str, int]:
    """Check that ``x`` is a numpy array of symbolic shape ``shape`` (as :func:`match_shape`) and one of ``dtypes``.

    Returns:
        the symbol → size bindings.

    Example:
        >>> check_array(np.zeros((3, 2), np.float32), "points", ["N", 2], (np.float32,))
        {'N': 3}
    """
    if not isinstance(x, np.ndarray):
        raise TypeError(f"'{name}' must be a numpy.ndarray, got {type(x).__name__} instead")
    bound = match_shape(x.shape, name, shape, bound)
    if dtypes is not None and x.dtype.type not in tuple(dtypes):
        names = " or ".join(np.dtype(d).name for d in dtypes)
        raise TypeError(f"'{name}' must have dtype {names}, got {x.dtype.name} instead")
    return bound


def as_array(x: Any, name: str, shape: Sequence[str | int], bound: dict | None = None,
             dtype: Any = None) -> tuple[np.ndarray, dict]:
    """``x`` (an ndarray or anything with ``__array__``) as a contiguous ndarray checked against a symbolic shape.

    Symbols (strings) bind to the first size seen (or to ``bound``); ints must match. ``dtype``: ``bool`` accepts
    booleans and integers, any other dtype accepts numbers; the result is cast to it.

    Returns:
        the array and the bindings.

    Example:
        >>> a, b = as_array(np.array([[1, 2], [3, 4]]), "x", ["T", 2], dtype=np.float64)
        >>> a.dtype, b
        (dtype('float64'), {'T': 2})
    """
    if not isinstance(x, np.ndarray):
        if hasattr(x, "__array__") and not isinstance(x, (str, bytes)):
            x = np.asarray(x)
        else:
            raise TypeError(f"'{name}' must be a numpy array, got {type(x).__name__} instead")
    bound = match_shape(x.shape, name, shape, bound)
    if dtype is not None:
        if dtype is bool and x.dtype != np.bool_ and not np.issubdtype(x.dtype, np.integer):
            raise TypeError(f"'{name}' must hold booleans, got dtype {x.dtype} instead")
        if dtype is not bool and not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
            raise TypeError(f"'{name}' must hold numbers, got dtype {x.dtype} instead")
        x = np.ascontiguousarray(x, dtype=np.bool_ if dtype is bool else dtype)
    return x, bound


def check_pair(name: str, value: Any, low: float, high: float | None = None, *, ordered: bool = True
               ) -> tuple[float, float]:
    """A pair of numbers in ``[low, high]``; ``ordered``: a range ``(lo, hi)`` with ``lo < hi``."""
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        what = "(lo, hi)" if ordered else "(a, b)"
        raise ValueError(f"The '{name}' parameter must be a pair {what} of numbers, got {value!r} instead")
    lo = float(check_param(f"{name}[0]", value[0], low=low, high=high))
    hi = float(check_param(f"{name}[1]", value[1], low=low, high=high))
    if ordered and not lo < hi:
        raise ValueError(f"The '{name}' parameter must have lo < hi, got {value!r} instead")
    return lo, hi


def as_bool_masks(masks: Any, name: str) -> np.ndarray:
    """``[T, H, W]`` bool/uint8 array (or anything with ``.numpy()``, e.g. a CPU tensor) → bool array."""
    if not isinstance(masks, np.ndarray) and hasattr(masks, "detach"):
        masks = masks.detach().cpu().numpy()
    check_array(masks, name, ["T", "H", "W"], (np.bool_, np.uint8))
    return masks if masks.dtype == np.bool_ else masks > 0
