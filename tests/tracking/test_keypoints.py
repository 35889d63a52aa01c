"""torchsil.tracking.keypoints: the limb joints found on every skeleton convention, and the 2D error against a loop."""
from __future__ import annotations

import math

import numpy as np
import pytest

from torchsil.mocap.deepmimic import load_deepmimic
from torchsil.tracking.keypoints import KEYPOINTS, LEFT_RIGHT, box_heights, keypoint_errors, keypoint_indices


def errors_loop(pred, ref, scale, pck_at=0.1):
    """Frame by frame, joint by joint."""
    out = {"plain": [], "swap": [], "pck": []}
    for t in range(len(pred)):
        def dist(i, j):
            return math.hypot(pred[t, i, 0] - ref[t, j, 0], pred[t, i, 1] - ref[t, j, 1]) / scale[t]
        plain = [dist(j, j) for j in range(12)]
        swapped = [dist(LEFT_RIGHT[j], j) for j in range(12)]
        p, s = sum(plain) / 12, sum(swapped) / 12
        best = swapped if s < p else plain
        out["plain"].append(p)
        out["swap"].append(min(p, s) if p == p and s == s else float("nan"))
        out["pck"].append(sum(d < pck_at for d in best) / 12 if all(d == d for d in best) else float("nan"))
    return {k: np.array(v) for k, v in out.items()}


def test_errors_against_the_loop():
    rng = np.random.default_rng(0)
    ref = rng.uniform(0, 300, (40, 12, 2))
    pred = ref + rng.normal(0, 15, ref.shape)
    pred[5:10] = pred[5:10][:, list(LEFT_RIGHT)]  # labels swapped: the swap-invariant error forgives them
    ref[3, 4] = np.nan  # an unknown reference joint: that frame is not scored
    scale = rng.uniform(150, 250, 40)
    got, want = keypoint_errors(pred, ref, scale), errors_loop(pred, ref, scale)
    for k in want:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-12, atol=0, equal_nan=True, err_msg=k)
    assert np.isnan(got["swap"][3]) and np.isnan(got["pck"][3])
    assert (got["swap"][5:10] < 0.5 * got["plain"][5:10]).all()
    assert np.all(got["swap"][np.isfinite(got["swap"])] <= got["plain"][np.isfinite(got["swap"])])


def test_left_right_is_an_involution_that_swaps_sides():
    assert sorted(LEFT_RIGHT) == list(range(12))
    for i, j in enumerate(LEFT_RIGHT):
        assert LEFT_RIGHT[j] == i and KEYPOINTS[i].split("_")[1] == KEYPOINTS[j].split("_")[1]
        assert KEYPOINTS[i].split("_")[0] != KEYPOINTS[j].split("_")[0]


def test_box_heights():
    m = np.zeros((3, 10, 8), bool)
    m[0, 2:7, 3] = True
    m[2, 9, 0] = True
    h = box_heights(m)
    assert h[0] == 5 and np.isnan(h[1]) and h[2] == 1
    with pytest.raises(ValueError, match="'masks'"):
        box_heights(np.zeros((4, 4), bool))


def test_bad_shapes():
    with pytest.raises(ValueError, match="'pred'"):
        keypoint_errors(np.zeros((2, 11, 2)), np.zeros((2, 11, 2)), np.ones(2))


def test_keypoints_on_the_humanoid_and_every_capture_convention(shared_data):
    """DeepMimic's wrists are the forearms' end sites; CMU's clavicle ("LeftShoulder" with a "LeftArm" child)
    gives way to the arm; every keypoint lands on a joint of its own side and kind."""
    from torchsil.mocap.bvh import load_bvh

    sk = load_deepmimic("humanoid3d_walk").skeleton
    idx = keypoint_indices(sk)
    assert idx[KEYPOINTS.index("right_wrist")] == sk.num_joints + sorted(sk.end_sites).index(
        sk.joint_names.index("right_elbow"))
    files = sorted((shared_data / "mocap").rglob("*.bvh"))
    assert files
    for f in files:
        s = load_bvh(f).skeleton
        idx = keypoint_indices(s)
        assert len(set(idx)) == 12, f.name
        names = list(s.joint_names) + [f"end of {s.joint_names[j]}" for j in sorted(s.end_sites)]
        for k, i in zip(KEYPOINTS, idx):
            side = k.split("_")[0]
            assert names[i].lower().replace("end of ", "").startswith((side, side[0])), (f.name, k, names[i])
        if "LeftArm" in s.joint_names:
            assert names[idx[0]] == "LeftArm", f.name


def test_missing_keypoint_is_named():
    class Sk:
        joint_names = ("root", "spine")
        parents = (-1, 0)
        end_sites = {1: None}
        num_joints = 2

    with pytest.raises(ValueError, match="no joint for"):
        keypoint_indices(Sk())
