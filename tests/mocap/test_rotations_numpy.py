"""The numpy rotation core (torchsil.runtime.rotations) against the torch module (torchsil.mocap.rotations), float64."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchsil.mocap import rotations as tr
from torchsil.runtime import rotations as nr
from torchsil.runtime.conventions import TAIT_BRYAN_ORDERS

TOL = 1e-12


def _random_rotations(n: int, seed: int) -> np.ndarray:
    g = np.random.default_rng(seed)
    return nr.axis_angle_to_matrix(g.normal(0.0, 1.5, (n, 3)))


def test_elementary_and_rotation_about_match_torch():
    angles = np.random.default_rng(0).uniform(-400.0, 400.0, (7, 2))
    for axis in "xyzXYZ":
        a = nr.rotation_about(axis, angles)
        b = tr.rotation_about(axis, torch.from_numpy(angles)).numpy()
        assert a.shape == (7, 2, 3, 3) and np.abs(a - b).max() < TOL


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1.0, 3.0])  # the series branch below 2e-4, the closed form above
def test_axis_angle_to_matrix_matches_torch(scale):
    v = np.random.default_rng(1).normal(0.0, scale, (50, 3))
    a = nr.axis_angle_to_matrix(v)
    b = tr.axis_angle_to_matrix(torch.from_numpy(v)).numpy()
    assert np.abs(a - b).max() < TOL
    assert np.abs(nr.axis_angle_to_matrix(np.rad2deg(v), degrees=True) - a).max() < TOL
    assert np.abs(a @ np.swapaxes(a, -1, -2) - np.eye(3)).max() < 1e-12  # orthonormal


@pytest.mark.parametrize("order", TAIT_BRYAN_ORDERS)
def test_matrix_to_euler_matches_torch_and_a_loop(order):
    R = _random_rotations(200, seed=2)
    a = nr.matrix_to_euler(R, order)
    b = tr.matrix_to_euler(torch.from_numpy(R), order).numpy()
    assert np.abs(a - b).max() < 1e-10
    for i in range(0, 200, 37):  # loop reference: the angles rebuild the matrix
        rebuilt = np.eye(3)
        for letter, angle in zip(order, a[i]):
            rebuilt = rebuilt @ nr.rotation_about(letter, angle)
        assert np.abs(rebuilt - R[i]).max() < 1e-12


@pytest.mark.parametrize("order", TAIT_BRYAN_ORDERS)
def test_gimbal_lock_matches_torch(order):
    """β = ±90°: γ is set to 0 and α absorbs the rest, in both versions."""
    rows = []
    for beta in (90.0, -90.0):
        for alpha, gamma in ((10.0, 20.0), (-150.0, 40.0)):
            rows.append(nr.rotation_about(order[0], alpha) @ nr.rotation_about(order[1], beta)
                        @ nr.rotation_about(order[2], gamma))
    R = np.stack(rows)
    a = nr.matrix_to_euler(R, order)
    b = tr.matrix_to_euler(torch.from_numpy(R), order).numpy()
    assert (a[:, 2] == 0).all() and np.abs(a - b).max() < 1e-10


@pytest.mark.parametrize("order", ["ZXY", "YZX"])
def test_matrix_to_euler_continuous_matches_torch(order):
    """A root spinning several turns, through gimbal-adjacent poses: both versions pick the same branch."""
    T = 120
    t = np.linspace(0.0, 1.0, T)
    angles = np.stack([720.0 * t, 85.0 * np.sin(6 * t), -300.0 * t], axis=1)
    R = np.stack([nr.rotation_about(order[0], a0) @ nr.rotation_about(order[1], a1) @ nr.rotation_about(order[2], a2)
                  for a0, a1, a2 in angles])
    R = np.stack([R, R[::-1]], axis=1)  # [T, 2, 3, 3]: batched beyond time
    ref = np.array([[5.0, 0.0, 0.0], [-20.0, 10.0, 370.0]])
    for reference in (None, ref):
        a = nr.matrix_to_euler_continuous(R, order, reference)
        b = tr.matrix_to_euler_continuous(torch.from_numpy(R), order,
                                          None if reference is None else torch.from_numpy(reference)).numpy()
        assert a.shape == (T, 2, 3) and np.abs(a - b).max() < 1e-9
    assert np.abs(np.diff(a[:, 0], axis=0)).max() < 30.0  # no jumps


def test_exceptions():
    with pytest.raises(ValueError, match="'order' must be one of"):
        nr.matrix_to_euler(np.eye(3), "ZXZ")
    with pytest.raises(ValueError, match="'R' must have shape"):
        nr.matrix_to_euler(np.zeros((3, 4)), "ZXY")
    with pytest.raises(ValueError, match=r"'R' must have shape \[T, \.\.\., 3, 3\]"):
        nr.matrix_to_euler_continuous(np.eye(3), "ZXY")
    with pytest.raises(ValueError, match="'axis' must be one of"):
        nr.rotation_about("w", 1.0)
    with pytest.raises(TypeError, match="'v' must hold floating-point"):
        nr.axis_angle_to_matrix(np.zeros(3, np.int64))
    with pytest.raises(ValueError, match="'reference_deg' must have shape"):
        nr.matrix_to_euler_continuous(np.eye(3)[None], "ZXY", np.zeros(2))
