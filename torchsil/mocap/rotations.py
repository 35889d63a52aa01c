"""Rotation maths: Euler angles in any channel order, matrices, quaternions (w, x, y, z), heading/tilt.

Conventions (shared by the whole package, see ``ARCHITECTURE.md``):

- Euler angles are in **degrees** at the API and in BVH order: the letters of ``order`` are the rotation
  channels as listed in a BVH ``CHANNELS`` line, outermost first, so for ``"ZXY"``
  ``v_parent = Rz(a0) @ Rx(a1) @ Ry(a2) @ v_child``. Matrices act on column vectors.
- Quaternions are ``(w, x, y, z)``, Hamilton product, and returned with ``w >= 0``.
- Rotation vectors (axis-angle) are in radians unless ``degrees=True``.
- Everything is batched over leading dimensions; results follow the input's device and dtype
  (float64 recommended for mocap).
- The axis letters and Tait-Bryan orders come from :mod:`torchsil.runtime.conventions`; the numpy core
  :mod:`torchsil.runtime.rotations` implements the decoding half with the same formulas (tests hold them
  together) for what needs a value once, not a gradient.

This module implements no paper equation: it is the geometry under the pose representation of
Agarwal & Triggs (2004) §4 (3 Euler angles per joint, heading θ as (cos θ, sin θ)).
"""
from __future__ import annotations

import torch
from torch import Tensor

from torchsil._checks import check_param, check_shape, check_tensor
from torchsil.runtime.conventions import AXIS_INDEX as _AXIS_INDEX
from torchsil.runtime.conventions import TAIT_BRYAN_ORDERS
from torchsil.runtime.rotations import elementary_entries, quat_matrix_entries

__all__ = [
    "euler_to_matrix",
    "matrix_to_euler",
    "unwrap_degrees",
    "matrix_to_euler_continuous",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_slerp",
    "quat_multiply",
    "quat_conjugate",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "heading_tilt",
    "rotation_about",
    "TAIT_BRYAN_ORDERS",
]



def _check_order(order: object, name: str = "order", *, tait_bryan: bool = False) -> str:
    if not isinstance(order, str):
        raise TypeError(f"'{name}' must be a str of axis letters such as 'ZXY', got {type(order).__name__} instead")
    up = order.upper()
    if tait_bryan:
        if up not in TAIT_BRYAN_ORDERS:
            raise ValueError(f"'{name}' must be one of {list(TAIT_BRYAN_ORDERS)}, got {order!r} instead")
    elif len(up) > 3 or any(c not in _AXIS_INDEX for c in up):
        raise ValueError(f"'{name}' must be 0 to 3 letters of 'XYZ' (e.g. 'ZXY', 'Z', ''), got {order!r} instead")
    return up


def _check_float(x: Tensor, name: str) -> Tensor:
    if not torch.is_floating_point(x):
        raise TypeError(f"'{name}' must be a floating-point tensor, got dtype {x.dtype} instead")
    return x


def _elementary(axis: int, rad: Tensor) -> Tensor:
    """Rotation matrix about coordinate axis ``axis`` (0, 1, 2) by ``rad`` radians: [...] -> [..., 3, 3]."""
    entries = elementary_entries(axis, torch.cos(rad), torch.sin(rad), torch.ones_like(rad), torch.zeros_like(rad))
    return torch.stack(entries, dim=-1).reshape(*rad.shape, 3, 3)


def rotation_about(axis: str, angle_deg: Tensor) -> Tensor:
    """Rotation about one coordinate axis.

    Args:
        axis: ``"x"``, ``"y"`` or ``"z"`` (either case).
        angle_deg: angles in degrees (right-handed: counter-clockwise looking down the axis).

    Returns:
        the rotation matrices.

    Shape:
        angle_deg ``[...]`` -> ``[..., 3, 3]``.

    Example:
        >>> rotation_about("z", torch.tensor(90.0, dtype=torch.float64)) @ torch.tensor([1.0, 0, 0], dtype=torch.float64)
        tensor([6.1232e-17, 1.0000e+00, 0.0000e+00], dtype=torch.float64)
    """
    if not isinstance(axis, str) or axis.upper() not in _AXIS_INDEX:
        raise ValueError(f"'axis' must be one of ['x', 'y', 'z'], got {axis!r} instead")
    _check_float(check_tensor(angle_deg, "angle_deg"), "angle_deg")
    return _elementary(_AXIS_INDEX[axis.upper()], torch.deg2rad(angle_deg))


def euler_to_matrix(angles_deg: Tensor, order: str) -> Tensor:
    """Euler angles (BVH convention, degrees) to rotation matrices.

    ``R = R_order[0](a0) @ R_order[1](a1) @ ...``: the first letter is the outermost rotation, so for
    ``"ZXY"`` ``v_parent = Rz(a0) @ Rx(a1) @ Ry(a2) @ v_child``. Any sequence of up to three letters of
    ``XYZ`` is accepted (also proper-Euler ones such as ``"ZXZ"``); ``""`` gives the identity.

    Args:
        angles_deg: the angles, in degrees, in ``order``. The last dimension ``K`` is either
            ``len(order)`` or 3; with 3 and a shorter order, the entries beyond ``len(order)`` are ignored
            (that is the zero-padded storage of :attr:`torchsil.mocap.motion.Motion.euler_deg`).
        order: rotation channel letters, outermost first.

    Returns:
        rotation matrices.

    Shape:
        ``[..., K]`` -> ``[..., 3, 3]``.

    Example:
        >>> R = euler_to_matrix(torch.tensor([90.0, 0.0, 0.0], dtype=torch.float64), "ZXY")
        >>> torch.allclose(R, rotation_about("z", torch.tensor(90.0, dtype=torch.float64)))
        True
    """
    order = _check_order(order)
    _check_float(check_tensor(angles_deg, "angles_deg"), "angles_deg")
    if angles_deg.dim() < 1 or angles_deg.shape[-1] not in (len(order), 3):
        raise ValueError(
            f"'angles_deg' must have shape [..., {len(order)}] (or [..., 3] zero-padded) for order {order!r}, "
            f"got {list(angles_deg.shape)} instead")
    batch = angles_deg.shape[:-1]
    R = torch.eye(3, dtype=angles_deg.dtype, device=angles_deg.device).expand(*batch, 3, 3)
    rad = torch.deg2rad(angles_deg)
    for k, letter in enumerate(order):
        R = R @ _elementary(_AXIS_INDEX[letter], rad[..., k])
    return R.contiguous() if order == "" else R


def _tait_bryan_indices(order: str) -> tuple[int, int, int, float]:
    i, j, k = (_AXIS_INDEX[c] for c in order)
    parity = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    return i, j, k, parity


def matrix_to_euler(R: Tensor, order: str) -> Tensor:
    """Rotation matrices to Euler angles (degrees) in a Tait-Bryan ``order`` (inverse of :func:`euler_to_matrix`).

    For ``R = Ra(α) @ Rb(β) @ Rc(γ)`` with axes (i, j, k) and permutation parity s (+1 for XYZ, YZX, ZXY):
    ``β = atan2(s R[i,k], hypot(R[i,i], R[i,j]))`` in [-90°, 90°], ``α = atan2(-s R[j,k], R[k,k])``,
    ``γ = atan2(-s R[i,j], R[i,i])``, all in (-180°, 180°]. At gimbal lock (cos β ≈ 0) γ is set to 0 and
    α absorbs the whole remaining rotation, so ``euler_to_matrix(matrix_to_euler(R)) == R`` still holds.

    Args:
        R: rotation matrices (orthonormal, det +1).
        order: one of ``XYZ XZY YXZ YZX ZXY ZYX`` (either case), outermost first.

    Returns:
        angles in degrees, in ``order``.

    Shape:
        ``[..., 3, 3]`` -> ``[..., 3]``.

    Example:
        >>> a = torch.tensor([10.0, -20.0, 30.0], dtype=torch.float64)
        >>> matrix_to_euler(euler_to_matrix(a, "ZYX"), "ZYX").round(decimals=9)
        tensor([ 10., -20.,  30.], dtype=torch.float64)
    """
    order = _check_order(order, tait_bryan=True)
    check_shape(R, "R", ["*", 3, 3])
    _check_float(R, "R")
    i, j, k, s = _tait_bryan_indices(order)
    cos_b = torch.hypot(R[..., i, i], R[..., i, j])
    beta = torch.atan2(s * R[..., i, k], cos_b)
    alpha = torch.atan2(-s * R[..., j, k], R[..., k, k])
    gamma = torch.atan2(-s * R[..., i, j], R[..., i, i])
    locked = cos_b < 16 * torch.finfo(R.dtype).eps
    if bool(locked.any()):
        alpha_locked = torch.atan2(s * R[..., k, j], R[..., j, j])
        alpha = torch.where(locked, alpha_locked, alpha)
        gamma = torch.where(locked, torch.zeros_like(gamma), gamma)
    return torch.rad2deg(torch.stack((alpha, beta, gamma), dim=-1))


def unwrap_degrees(a: Tensor, dim: int = 0) -> Tensor:
    """Remove 360° jumps along ``dim`` (as ``numpy.unwrap`` with period 360).

    Each step is replaced by its equivalent in [-180°, 180°); the first entry along ``dim`` is kept.

    Args:
        a: angles in degrees.
        dim: the time dimension.

    Returns:
        the unwrapped angles (same shape, device and dtype).

    Shape:
        ``[T, ...]`` (any dimension as time) -> same.

    Example:
        >>> unwrap_degrees(torch.tensor([170.0, -170.0, -150.0]))
        tensor([170., 190., 210.])
    """
    _check_float(check_tensor(a, "a"), "a")
    if a.dim() == 0:
        raise ValueError("'a' must have at least one dimension (time), got a 0-d tensor instead")
    check_param("dim", dim, kind=int, low=-a.dim(), high=a.dim() - 1)
    if a.shape[dim] < 2:
        return a.clone()
    d = torch.diff(a, dim=dim)
    dd = torch.remainder(d + 180.0, 360.0) - 180.0
    dd = torch.where((dd == -180.0) & (d > 0), torch.full_like(dd, 180.0), dd)
    correction = torch.where(d.abs() < 180.0, torch.zeros_like(d), dd - d)
    first = a.narrow(dim, 0, 1)
    return torch.cat((first, a.narrow(dim, 1, a.shape[dim] - 1) + torch.cumsum(correction, dim=dim)), dim=dim)


def _closest_shift(candidate: Tensor, reference: Tensor) -> Tensor:
    """``candidate`` with each angle moved by a multiple of 360° to be nearest to ``reference``."""
    return candidate + 360.0 * torch.round((reference - candidate) / 360.0)


def matrix_to_euler_continuous(R: Tensor, order: str, reference_deg: Tensor | None = None) -> Tensor:
    """Euler angles along time that do not jump: the solution nearest the previous frame at every frame.

    A Tait-Bryan rotation has two angle triples, ``(α, β, γ)`` and ``(α + 180°, 180° − β, γ + 180°)``, each
    defined up to 360° per angle. Frame by frame this picks, of both triples and their 360° shifts, the one
    with the smallest squared distance to the previous frame's choice (to ``reference_deg`` at frame 0, or
    the principal solution of :func:`matrix_to_euler` there when no reference is given).

    Args:
        R: rotation matrices over time.
        order: Tait-Bryan order, outermost first.
        reference_deg: optional angles that frame 0 should stay close to (e.g. the previous clip's last frame).

    Returns:
        continuous angles in degrees.

    Shape:
        R ``[T, ..., 3, 3]``, reference_deg ``[..., 3]`` -> ``[T, ..., 3]``.

    Example:
        >>> a = torch.tensor([[170.0, 0, 0], [190.0, 0, 0]], dtype=torch.float64)
        >>> matrix_to_euler_continuous(euler_to_matrix(a, "ZYX"), "ZYX")[:, 0]
        tensor([170., 190.], dtype=torch.float64)
    """
    order = _check_order(order, tait_bryan=True)
    check_shape(R, "R", ["*", 3, 3])
    if R.dim() < 3:
        raise ValueError(f"'R' must have shape [T, ..., 3, 3], got {list(R.shape)} instead")
    _check_float(R, "R")
    principal = matrix_to_euler(R, order)  # [T, ..., 3]
    flip = torch.tensor([180.0, 180.0, 180.0], dtype=R.dtype, device=R.device)
    sign = torch.tensor([1.0, -1.0, 1.0], dtype=R.dtype, device=R.device)
    alternative = principal * sign + flip  # (α + 180, 180 − β, γ + 180)
    if reference_deg is not None:
        check_shape(reference_deg, "reference_deg", list(principal.shape[1:]))
        _check_float(reference_deg, "reference_deg")
        previous = reference_deg.to(device=R.device, dtype=R.dtype)
    else:
        previous = None
    out = []
    for t in range(principal.shape[0]):
        if previous is None:
            chosen = principal[t]
        else:
            c0 = _closest_shift(principal[t], previous)
            c1 = _closest_shift(alternative[t], previous)
            d0 = ((c0 - previous) ** 2).sum(-1, keepdim=True)
            d1 = ((c1 - previous) ** 2).sum(-1, keepdim=True)
            chosen = torch.where(d1 < d0, c1, c0)
        out.append(chosen)
        previous = chosen
    return torch.stack(out, dim=0)


def quat_to_matrix(q_wxyz: Tensor) -> Tensor:
    """Unit quaternions (w, x, y, z) to rotation matrices; the input is normalised first.

    Args:
        q_wxyz: quaternions, scalar first.

    Returns:
        rotation matrices.

    Shape:
        ``[..., 4]`` -> ``[..., 3, 3]``.

    Example:
        >>> quat_to_matrix(torch.tensor([1.0, 0.0, 0.0, 0.0]))
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]])
    """
    check_shape(q_wxyz, "q_wxyz", ["*", 4])
    _check_float(q_wxyz, "q_wxyz")
    q = q_wxyz / torch.linalg.vector_norm(q_wxyz, dim=-1, keepdim=True)
    return torch.stack(quat_matrix_entries(*q.unbind(-1)), dim=-1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(R: Tensor) -> Tensor:
    """Rotation matrices to unit quaternions (w, x, y, z) with ``w >= 0`` (Shepperd's method).

    Of the four algebraically equivalent formulas, each entry uses the one with the largest denominator,
    so the result is accurate for every rotation (also near 180°).

    Args:
        R: rotation matrices.

    Returns:
        unit quaternions, scalar first, ``w >= 0``.

    Shape:
        ``[..., 3, 3]`` -> ``[..., 4]``.

    Example:
        >>> matrix_to_quat(rotation_about("x", torch.tensor(180.0, dtype=torch.float64))).abs().round(decimals=6)
        tensor([0., 1., 0., 0.], dtype=torch.float64)
    """
    check_shape(R, "R", ["*", 3, 3])
    _check_float(R, "R")
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # 4 * (w², x², y², z²) from the diagonal
    four_sq = torch.stack((1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                           1 - m00 + m11 - m22, 1 - m00 - m11 + m22), dim=-1)
    # candidate k: every component multiplied by 4 q_k, then divided by 2 sqrt(four_sq_k) = 4 |q_k|
    cand = torch.stack((
        torch.stack((four_sq[..., 0], m21 - m12, m02 - m20, m10 - m01), dim=-1),
        torch.stack((m21 - m12, four_sq[..., 1], m10 + m01, m02 + m20), dim=-1),
        torch.stack((m02 - m20, m10 + m01, four_sq[..., 2], m12 + m21), dim=-1),
        torch.stack((m10 - m01, m20 + m02, m21 + m12, four_sq[..., 3]), dim=-1),
    ), dim=-2)  # [..., 4 candidates, 4]
    denom = 2.0 * torch.sqrt(torch.clamp(four_sq, min=0.1))  # clamp only guards the unused candidates
    cand = cand / denom[..., None]
    best = four_sq.argmax(dim=-1)  # [...]
    q = torch.gather(cand, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_conjugate(q_wxyz: Tensor) -> Tensor:
    """Conjugate (the inverse of a unit quaternion). Shape: ``[..., 4]`` -> ``[..., 4]``."""
    check_shape(q_wxyz, "q_wxyz", ["*", 4])
    return q_wxyz * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q_wxyz.dtype, device=q_wxyz.device)


def quat_multiply(q1: Tensor, q2: Tensor) -> Tensor:
    """Hamilton product ``q1 ⊗ q2`` (rotate by q2, then by q1), both (w, x, y, z).

    Args:
        q1: left quaternions.
        q2: right quaternions (broadcast against ``q1``).

    Returns:
        the products (not re-normalised, not sign-canonicalised).

    Shape:
        ``[..., 4]``, ``[..., 4]`` -> ``[..., 4]``.

    Example:
        >>> quat_multiply(torch.tensor([0.0, 1, 0, 0]), torch.tensor([0.0, 0, 1, 0]))
        tensor([0., 0., 0., 1.])
    """
    check_shape(q1, "q1", ["*", 4])
    check_shape(q2, "q2", ["*", 4])
    w1, x1, y1, z1 = q1.unbind(-1)
    w2, x2, y2, z2 = q2.unbind(-1)
    return torch.stack((
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ), dim=-1)


def quat_slerp(q0: Tensor, q1: Tensor, t: Tensor | float) -> Tensor:
    """Spherical linear interpolation along the shorter arc between unit quaternions.

    ``slerp(q0, q1, t) = sin((1−t)Ω)/sin Ω · q0 + sin(tΩ)/sin Ω · q1`` with ``cos Ω = |q0·q1|`` (q1 flipped
    when the dot product is negative); plain normalised lerp when the two are nearly equal.

    Args:
        q0: start quaternions (w, x, y, z), t = 0.
        q1: end quaternions, t = 1.
        t: interpolation parameter(s), broadcast against the batch shape.

    Returns:
        unit quaternions.

    Shape:
        ``[..., 4]``, ``[..., 4]``, t ``[...]`` or scalar -> ``[..., 4]``.

    Example:
        >>> qz = matrix_to_quat(rotation_about("z", torch.tensor(90.0, dtype=torch.float64)))
        >>> q = quat_slerp(torch.tensor([1.0, 0, 0, 0], dtype=torch.float64), qz, 0.5)
        >>> torch.allclose(q, matrix_to_quat(rotation_about("z", torch.tensor(45.0, dtype=torch.float64))))
        True
    """
    check_shape(q0, "q0", ["*", 4])
    check_shape(q1, "q1", ["*", 4])
    _check_float(q0, "q0")
    if not isinstance(t, Tensor):
        t = torch.tensor(float(check_param("t", t, kind=(int, float))), dtype=q0.dtype, device=q0.device)
    t = t.to(dtype=q0.dtype, device=q0.device)[..., None]
    q0 = q0 / torch.linalg.vector_norm(q0, dim=-1, keepdim=True)
    q1 = q1 / torch.linalg.vector_norm(q1, dim=-1, keepdim=True)
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    omega = torch.acos(dot)
    sin_omega = torch.sin(omega)
    near = sin_omega < 1e-6
    safe = torch.where(near, torch.ones_like(sin_omega), sin_omega)
    w0 = torch.where(near, 1.0 - t, torch.sin((1.0 - t) * omega) / safe)
    w1 = torch.where(near, t, torch.sin(t * omega) / safe)
    q = w0 * q0 + w1 * q1
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)


def axis_angle_to_matrix(v: Tensor, degrees: bool = False) -> Tensor:
    """Rotation vectors (axis × angle) to rotation matrices (Rodrigues' formula).

    Args:
        v: rotation vectors; their norm is the angle, in radians (degrees with ``degrees=True``).
        degrees: whether the norm of ``v`` is in degrees.

    Returns:
        rotation matrices.

    Shape:
        ``[..., 3]`` -> ``[..., 3, 3]``.

    Example:
        >>> axis_angle_to_matrix(torch.tensor([0.0, 0.0, 90.0], dtype=torch.float64), degrees=True).round(decimals=6)
        tensor([[ 0., -1.,  0.],
                [ 1.,  0.,  0.],
                [ 0.,  0.,  1.]], dtype=torch.float64)
    """
    check_shape(v, "v", ["*", 3])
    _check_float(v, "v")
    check_param("degrees", degrees, kind=bool)
    if degrees:
        v = torch.deg2rad(v)
    half = 0.5 * torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    # sin(θ/2)/θ, with its limit 1/2 for small θ (series to 4th order)
    small = half < 1e-4
    safe = torch.where(small, torch.ones_like(half), half)
    sinc = torch.where(small, 0.5 - half * half / 12.0, torch.sin(safe) / (2.0 * safe))
    q = torch.cat((torch.cos(half), v * sinc), dim=-1)
    return quat_to_matrix(q)


def matrix_to_axis_angle(R: Tensor, degrees: bool = False) -> Tensor:
    """Rotation matrices to rotation vectors with angle in [0, π] (radians, or degrees with ``degrees=True``).

    Args:
        R: rotation matrices.
        degrees: return the norm in degrees.

    Returns:
        rotation vectors (axis × angle).

    Shape:
        ``[..., 3, 3]`` -> ``[..., 3]``.

    Example:
        >>> matrix_to_axis_angle(rotation_about("y", torch.tensor(30.0, dtype=torch.float64)), degrees=True).round(decimals=9)
        tensor([ 0., 30.,  0.], dtype=torch.float64)
    """
    check_param("degrees", degrees, kind=bool)
    q = matrix_to_quat(R)  # w >= 0
    w, xyz = q[..., :1], q[..., 1:]
    n = torch.linalg.vector_norm(xyz, dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(n, w)  # in [0, π]
    small = n < 1e-6
    ratio = torch.where(small, 2.0 / w.clamp(min=0.5), angle / torch.where(small, torch.ones_like(n), n))
    v = xyz * ratio
    return torch.rad2deg(v) if degrees else v


def heading_tilt(R_root: Tensor, up: str = "y") -> tuple[Tensor, Tensor]:
    """Swing-twist split of a root rotation into a heading about the vertical and a tilt.

    ``R_root = R_up(θ) @ tilt`` where the rotation axis of ``tilt`` is perpendicular to ``up``. With the root
    quaternion ``(w, v)``: ``θ = 2 atan2(v · u, w)`` (the twist about the up axis u), wrapped to
    (-180°, 180°]; ``tilt = R_up(θ)ᵀ @ R_root``. Whatever the Euler channel order of the root, θ is the
    camera-relative azimuth of the body of Agarwal & Triggs (2004) §4, represented there as (cos θ, sin θ).

    Args:
        R_root: root rotations.
        up: the vertical axis, ``"y"`` or ``"z"``.

    Returns:
        ``(theta_deg, tilt)``: heading in degrees and the remaining tilt rotation.

    Shape:
        ``[..., 3, 3]`` -> (``[...]``, ``[..., 3, 3]``).

    Example:
        >>> R = rotation_about("y", torch.tensor(40.0, dtype=torch.float64)) @ rotation_about("x", torch.tensor(10.0, dtype=torch.float64))
        >>> theta, tilt = heading_tilt(R, "y")
        >>> round(float(theta), 6)
        40.0
    """
    check_shape(R_root, "R_root", ["*", 3, 3])
    _check_float(R_root, "R_root")
    check_param("up", up, choices=("y", "z", "Y", "Z"))
    axis = _AXIS_INDEX[up.upper()]
    q = matrix_to_quat(R_root)
    theta = 2.0 * torch.atan2(q[..., 1 + axis], q[..., 0])  # (-2π, 2π]
    theta_deg = torch.rad2deg(theta)
    theta_deg = torch.where(theta_deg > 180.0, theta_deg - 360.0, theta_deg)
    theta_deg = torch.where(theta_deg <= -180.0, theta_deg + 360.0, theta_deg)
    tilt = _elementary(axis, torch.deg2rad(theta_deg)).transpose(-1, -2) @ R_root
    return theta_deg, tilt


