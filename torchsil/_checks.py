"""Argument contracts shared by every public entry point.

Every public function checks its inputs with these helpers so that a bad argument fails at once with a
message that names the argument, what was expected and what was given.

The torch-free contracts (:func:`match_shape`, :func:`check_param`, the numpy array checks) live in
:mod:`torchsil.runtime.checks`; this module adds the tensor checks on top and re-exports them, so torch code
imports its checks from one place.
"""
from __future__ import annotations

from typing import Any, Sequence

import torch

from torchsil.runtime.checks import check_int, check_param, check_probability, match_shape

__all__ = ["check_shape", "match_shape", "check_tensor", "check_param", "check_probability", "check_int"]


def check_tensor(x: Any, name: str) -> torch.Tensor:
    """Raise ``TypeError`` unless ``x`` is a ``torch.Tensor``; return it."""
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
