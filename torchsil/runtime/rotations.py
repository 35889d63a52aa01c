"""Rotation maths for decoding poses, numpy only: the torch-free core of :mod:`torchsil.mocap.rotations`.

The same conventions as the torch module (degrees at the API, BVH Euler order outermost first, matrices act on
column vectors, quaternions (w, x, y, z), rotation vectors in radians); the same formulas, so
``tests/mocap/test_rotations_numpy.py`` holds the two together in float64. The torch module stays for what must
be differentiable or batched on a device (forward kinematics, training); what needs a value once (decoding a
tracked sequence) calls this module.

Functions: :func:`elementary`, :func:`rotation_about`, :func:`quat_to_matrix`, :func:`axis_angle_to_matrix`,
:func:`matrix_to_euler` (gimbal lock included) and :func:`matrix_to_euler_continuous` (unwrapped over time).
"""
from __future__ import annotations

import numpy as np

from torchsil.runtime.conventions import AXIS_INDEX, TAIT_BRYAN_ORDERS, axis_index

__all__ = ["elementary", "rotation_about", "quat_to_matrix", "axis_angle_to_matrix", "matrix_to_euler",
           "matrix_to_euler_continuous", "check_tait_bryan", "elementary_entries", "quat_matrix_entries"]


def _float_array(x, name: str) -> np.ndarray:
    if not isinstance(x, np.ndarray):
        if isinstance(x, (str, bytes)) or not (hasattr(x, "__array__") or isinstance(x, (int, float, list, tuple))):
            raise TypeError(f"'{name}' must be a numpy array, got {type(x).__name__} instead")
        x = np.asarray(x, dtype=np.float64)
    if not np.issubdtype(x.dtype, np.floating):
        raise TypeError(f"'{name}' must hold floating-point numbers, got dtype {x.dtype} instead")
    return x


def _matrices(R, name: str = "R") -> np.ndarray:
    R = _float_array(R, name)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"'{name}' must have shape [..., 3, 3], got {list(R.shape)} instead")
    return R


def check_tait_bryan(order: object, name: str = "order") -> str:
    """``order`` upper-cased when it is one of :data:`~torchsil.runtime.conventions.TAIT_BRYAN_ORDERS`."""
    if not isinstance(order, str) or order.upper() not in TAIT_BRYAN_ORDERS:
        raise ValueError(f"'{name}' must be one of {list(TAIT_BRYAN_ORDERS)}, got {order!r} instead")
    return order.upper()


def elementary_entries(axis: int, c, s, one, zero) -> tuple:
    """The 9 entries (row-major) of the rotation about coordinate axis ``axis`` with cosine ``c`` and sine ``s``.

    Plain arithmetic on whatever arrays are given, so the torch module stacks the same layout
    (:func:`torchsil.mocap.rotations.rotation_about`) as :func:`elementary` does here.
    """
    if axis == 0:
        return (one, zero, zero, zero, c, -s, zero, s, c)
    if axis == 1:
        return (c, zero, s, zero, one, zero, -s, zero, c)
    return (c, -s, zero, s, c, zero, zero, zero, one)


def quat_matrix_entries(w, x, y, z) -> tuple:
    """The 9 entries (row-major) of the rotation matrix of the unit quaternion (w, x, y, z), any array type."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def elementary(axis: int, rad: np.ndarray) -> np.ndarray:
    """Rotation about coordinate axis ``axis`` (0, 1, 2) by ``rad`` radians (no checks: the inner kernel).

    Shape:
        ``[...]`` → ``[..., 3, 3]``.
    """
    rad = np.asarray(rad)
    entries = elementary_entries(axis, np.cos(rad), np.sin(rad), np.ones_like(rad), np.zeros_like(rad))
    return np.stack(entries, axis=-1).reshape(*rad.shape, 3, 3)


def rotation_about(axis: str, angle_deg) -> np.ndarray:
    """Rotation about one coordinate axis (``"x"``, ``"y"``, ``"z"``, either case) by ``angle_deg`` degrees.

    Shape:
        ``[...]`` → ``[..., 3, 3]``.

    Example:
        >>> rotation_about("z", 90.0).round(12) @ np.array([1.0, 0.0, 0.0])
        array([0., 1., 0.])
    """
    return elementary(axis_index(axis), np.deg2rad(_float_array(angle_deg, "angle_deg")))


def quat_to_matrix(q_wxyz) -> np.ndarray:
    """Quaternions (w, x, y, z), normalised first, to rotation matrices. Shape: ``[..., 4]`` → ``[..., 3, 3]``."""
    q = _float_array(q_wxyz, "q_wxyz")
    if q.ndim < 1 or q.shape[-1] != 4:
        raise ValueError(f"'q_wxyz' must have shape [..., 4], got {list(q.shape)} instead")
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.stack(quat_matrix_entries(*np.moveaxis(q, -1, 0)), axis=-1).reshape(*q.shape[:-1], 3, 3)


def axis_angle_to_matrix(v, degrees: bool = False) -> np.ndarray:
    """Rotation vectors (axis × angle; radians, or degrees with ``degrees=True``) to matrices via the quaternion.

    Shape:
        ``[..., 3]`` → ``[..., 3, 3]``.

    Example:
        >>> axis_angle_to_matrix(np.array([0.0, 0.0, 90.0]), degrees=True).round(9)[0]
        array([ 0., -1.,  0.])
    """
    v = _float_array(v, "v")
    if v.ndim < 1 or v.shape[-1] != 3:
        raise ValueError(f"'v' must have shape [..., 3], got {list(v.shape)} instead")
    if not isinstance(degrees, bool):
        raise TypeError(f"The 'degrees' parameter must be a bool, got {degrees!r} instead")
    if degrees:
        v = np.deg2rad(v)
    half = 0.5 * np.linalg.norm(v, axis=-1, keepdims=True)
    small = half < 1e-4  # sin(θ/2)/θ by its series there
    safe = np.where(small, 1.0, half)
    sinc = np.where(small, 0.5 - half * half / 12.0, np.sin(safe) / (2.0 * safe))
    return quat_to_matrix(np.concatenate([np.cos(half), v * sinc], axis=-1))


def matrix_to_euler(R, order: str) -> np.ndarray:
    """Rotation matrices to Tait-Bryan angles (degrees) in ``order``, as :func:`torchsil.mocap.rotations.matrix_to_euler`.

    For ``R = Ra(α) Rb(β) Rc(γ)`` with axes (i, j, k) and parity s: ``β = atan2(s R[i,k], hypot(R[i,i], R[i,j]))``,
    ``α = atan2(−s R[j,k], R[k,k])``, ``γ = atan2(−s R[i,j], R[i,i])``; at gimbal lock (cos β below 16 ulp)
    γ = 0 and α takes the whole remaining rotation.

    Shape:
        ``[..., 3, 3]`` → ``[..., 3]``.

    Example:
        >>> from torchsil.runtime.rotations import rotation_about as rot
        >>> matrix_to_euler(rot("z", 10.0) @ rot("y", -20.0) @ rot("x", 30.0), "ZYX").round(9)
        array([ 10., -20.,  30.])
    """
    order = check_tait_bryan(order)
    R = _matrices(R)
    i, j, k = (AXIS_INDEX[c] for c in order)
    s = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    cos_b = np.hypot(R[..., i, i], R[..., i, j])
    beta = np.arctan2(s * R[..., i, k], cos_b)
    alpha = np.arctan2(-s * R[..., j, k], R[..., k, k])
    gamma = np.arctan2(-s * R[..., i, j], R[..., i, i])
    locked = cos_b < 16 * np.finfo(R.dtype).eps
    alpha = np.where(locked, np.arctan2(s * R[..., k, j], R[..., j, j]), alpha)
    gamma = np.where(locked, 0.0, gamma)
    return np.rad2deg(np.stack((alpha, beta, gamma), axis=-1))


def matrix_to_euler_continuous(R, order: str, reference_deg=None) -> np.ndarray:
    """Euler angles along time without jumps: per frame, of both Tait-Bryan triples and their 360° shifts, the
    one nearest (squared distance) the previous frame's choice (``reference_deg`` at frame 0, else the principal
    solution), as :func:`torchsil.mocap.rotations.matrix_to_euler_continuous`.

    Shape:
        R ``[T, ..., 3, 3]``, reference_deg ``[..., 3]`` → ``[T, ..., 3]``.
    """
    R = _matrices(R)
    if R.ndim < 3:
        raise ValueError(f"'R' must have shape [T, ..., 3, 3], got {list(R.shape)} instead")
    principal = matrix_to_euler(R, order)  # [T, ..., 3]
    alternative = principal * np.array([1.0, -1.0, 1.0]) + 180.0  # (α + 180, 180 − β, γ + 180)
    previous = None
    if reference_deg is not None:
        previous = _float_array(reference_deg, "reference_deg")
        if previous.shape != principal.shape[1:]:
            raise ValueError(f"'reference_deg' must have shape {list(principal.shape[1:])}, "
                             f"got {list(previous.shape)} instead")
        previous = previous.astype(principal.dtype)
    out = np.empty_like(principal)
    for t in range(principal.shape[0]):
        if previous is None:
            chosen = principal[t]
        else:
            c0 = principal[t] + 360.0 * np.round((previous - principal[t]) / 360.0)
            c1 = alternative[t] + 360.0 * np.round((previous - alternative[t]) / 360.0)
            d0 = ((c0 - previous) ** 2).sum(-1, keepdims=True)
            d1 = ((c1 - previous) ** 2).sum(-1, keepdims=True)
            chosen = np.where(d1 < d0, c1, c0)
        out[t] = chosen
        previous = out[t]
    return out
