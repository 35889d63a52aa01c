"""Body model: bone classification on every real skeleton, plausible silhouettes, virtual points, checks."""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from torchsil.render.body import KINDS, RADII, BodyModel, body_model, body_points
from torchsil.render.camera import Camera
from torchsil.render.silhouettes import render_silhouettes, standing_centre
from torchsil.mocap.skeleton import Skeleton

F64 = torch.float64
BVH_FILES = ["cmu_131_03_start_hop_stop", "cmu_141_16_wave_hello", "cmu_walk_trial_unidentified",
             "games105_idle", "games105_run_forward", "games105_walk_forward", "sfu_0005_Walking001"]
# start joint of each limb capsule, by name, per file family (left and right; any case)
LIMB_NAMES = {
    "thigh": r"^(left|right)?(upleg|hip)$|^[lr]hip$|^(left|right)_hip$",
    "shin": r"^(left|right)(leg|knee)$|^[lr]knee$|^(left|right)_knee$",
    "upper_arm": r"^(left|right)(arm|shoulder)$|^[lr]shoulder$|^(left|right)_shoulder$",
    "forearm": r"^(left|right)(forearm|elbow)$|^[lr]elbow$|^(left|right)_elbow$",
}
_CACHE: dict[str, object] = {}


def load(name: str, shared: Path | None):
    if name not in _CACHE:
        if name == "deepmimic_walk":
            from torchsil.mocap.deepmimic import load_deepmimic

            _CACHE[name] = load_deepmimic("humanoid3d_walk")
        else:
            from torchsil.mocap.bvh import load_bvh

            _CACHE[name] = load_bvh(shared / "mocap" / f"{name}.bvh")
    return _CACHE[name]


@pytest.fixture(params=BVH_FILES + ["deepmimic_walk"])
def motion(request):
    if request.param == "deepmimic_walk":
        return load(request.param, None)
    shared = request.getfixturevalue("shared_data")
    return load(request.param, shared)


def point_names(sk: Skeleton) -> list[str]:
    return list(sk.joint_names) + [f"{sk.joint_names[j]}/End" for j in sk.end_sites]


def name_side(name: str) -> str | None:
    low = name.lower()
    if re.match(r"^(left|l(?=[A-Z_]|hip|thumb))", name) or low.startswith("left"):
        return "left"
    if re.match(r"^(right|r(?=[A-Z_]|hip|thumb))", name) or low.startswith("right"):
        return "right"
    return None


class TestBodyModel:
    def test_smoke(self):
        m = load("deepmimic_walk", None)
        body = body_model(m.skeleton)
        S = body.num_capsules
        assert body.start.shape == body.end.shape == body.radius_start.shape == body.hull.shape == (S,)
        assert body.radius_start.dtype == F64 and len(body.kinds) == len(body.sides) == S
        assert set(body.kinds) <= set(KINDS) and body.num_points == m.skeleton.num_joints + len(m.skeleton.end_sites)
        pts = body_points(m)
        assert body.expand_points(pts).shape == (pts.shape[0], body.num_points + body.virtual_index.shape[0], 3)
        assert "BodyModel(" in repr(body)

    def test_classification(self, motion):
        sk = motion.skeleton
        body = body_model(sk)
        names = point_names(sk) + ["<virtual>"] * body.virtual_index.shape[0]
        h = sk.height()
        assert body.count("head") == 1
        for kind in ("thigh", "shin", "foot", "upper_arm", "forearm", "hand", "pelvis", "neck", "torso"):
            assert body.count(kind) >= (1 if kind in ("neck", "torso", "pelvis") else 2), kind
        for kind in ("thigh", "shin", "foot", "upper_arm", "forearm", "hand"):
            sides = [s for s, k in zip(body.sides, body.kinds) if k == kind]
            assert sorted(set(sides)) == ["left", "right"], (kind, sides)
        # the two long bones of each limb start at the joints their names say (CMU, 3dsMax CMU, SFU, GAMES, DeepMimic)
        for kind, pattern in LIMB_NAMES.items():
            starts = {names[int(s)] for s, k in zip(body.start, body.kinds) if k == kind}
            assert len(starts) == 2 and all(re.match(pattern, n, re.IGNORECASE) for n in starts), (kind, starts)
        # geometry agrees with the names about left and right
        for s, k, side in zip(body.start.tolist(), body.kinds, body.sides):
            if k in ("thigh", "shin", "upper_arm", "forearm"):
                assert name_side(names[s]) in (side, None), (names[s], side)
        # girth: thighs thicker than forearms, the trunk the thickest, radii in proportion to the height
        r = {k: max(float(rs) for rs, kk in zip(body.radius_start, body.kinds) if kk == k) for k in set(body.kinds)}
        assert r["thigh"] > r["upper_arm"] > r["forearm"] > r["hand"]
        assert r["torso"] > r["thigh"] and r["head"] > r["neck"]
        assert r["thigh"] == pytest.approx(RADII["thigh"][0] * h)
        # trunk: pelvis and torso capsules share one hull, limbs are drawn alone
        for k, hull in zip(body.kinds, body.hull.tolist()):
            assert hull == (0 if k in ("torso", "pelvis") else -1), k
        # the head is on top: its crown is the highest capsule end in the rest pose
        rest = body.expand_points(torch.cat((sk.rest_positions(), sk.end_site_rest_positions()))[None])[0]
        up = {"y": 1, "z": 2}[sk.up]
        top_r = rest[body.end, up] + body.radius_end
        assert body.kinds[int(top_r.argmax())] == "head"
        assert h <= body.stature <= 1.14 * h

    def test_silhouettes_plausible(self, motion):
        sk = motion.skeleton
        body = body_model(sk)
        pts = body_points(motion)
        idx = torch.linspace(0, pts.shape[0] - 1, 24).long()
        az = torch.arange(24, dtype=F64) * 45.0 + 10.0
        cam = Camera()
        masks = render_silhouettes(pts[idx], body, az, camera=cam, up=sk.up, height=body.stature,
                                   target=standing_centre(pts[idx], body, sk.up))
        H = cam.image_size[0]
        rows = torch.arange(H)
        for i, m in enumerate(masks):
            n = cv2.connectedComponents(m.numpy().astype(np.uint8), connectivity=8)[0] - 1
            assert n == 1, f"frame {int(idx[i])} az {float(az[i])}: {n} components"
        assert not (masks[:, 0].any() or masks[:, -1].any() or masks[:, :, 0].any() or masks[:, :, -1].any())
        any_row = masks.any(-1)
        tall = (torch.where(any_row, rows, -1).amax(1) - torch.where(any_row, rows, H).amin(1) + 1).double()
        frac = tall / (cam.fill * H)
        lo = 0.85 if "run" in motion.name or "hop" in motion.name else 0.94
        assert lo <= float(frac.median()) <= 1.06, frac.tolist()
        # with the skeleton's own height the fill is off by at most the raised crown
        default = render_silhouettes(pts[idx[:4]], body, az[:4], camera=cam, up=sk.up, height=sk.height())
        assert default.flatten(1).sum(1).min() > 800

    def test_build_scales_girth(self):
        sk = load("deepmimic_walk", None).skeleton
        thin, thick = body_model(sk), body_model(sk, build=1.3)
        assert torch.allclose(thick.radius_start, 1.3 * thin.radius_start)
        pts = body_points(load("deepmimic_walk", None))[:4]
        a = render_silhouettes(pts, thin, torch.zeros(4), height=sk.height()).sum()
        b = render_silhouettes(pts, thick, torch.zeros(4), height=sk.height()).sum()
        assert b > 1.15 * a

    def test_body_points(self):
        m = load("deepmimic_walk", None)
        pts = body_points(m)
        J = m.skeleton.num_joints
        assert torch.allclose(pts[:, :J], m.joint_positions()) and torch.allclose(pts[:, J:], m.end_site_positions())

    def test_standing_centre(self):
        m = load("deepmimic_walk", None)
        body = body_model(m.skeleton)
        pts = body_points(m)[:3]
        c = standing_centre(pts, body, "y")
        assert torch.allclose(c[:, [0, 2]], pts[:, 0, [0, 2]])
        assert torch.allclose(c[:, 1], pts[:, 0, 1] - body.centre_drop)
        # in the rest pose the centre is half way between the sole and the crown
        rest = torch.cat((m.skeleton.rest_positions(), m.skeleton.end_site_rest_positions()))[None]
        sole = float(rest[0, :, 1].min())
        assert float(standing_centre(rest, body, "y")[0, 1]) == pytest.approx(sole + body.stature / 2)

    def test_device(self, device):
        sk = load("deepmimic_walk", None).skeleton
        body = body_model(sk).to(device, torch.float32)
        assert body.radius_start.device.type == device.type and body.radius_start.dtype == torch.float32
        assert body.start.dtype == torch.long

    def test_exception(self):
        sk = load("deepmimic_walk", None).skeleton
        with pytest.raises(TypeError, match="'skeleton'"):
            body_model("humanoid")
        with pytest.raises(ValueError, match="'build'"):
            body_model(sk, build=0.0)
        stick = Skeleton(("a", "b"), (-1, 0), torch.tensor([[0, 0, 0], [0, 1.0, 0]], dtype=F64), ("XYZ", "X"))
        with pytest.raises(ValueError, match="two legs"):
            body_model(stick)
        with pytest.raises(TypeError, match="'body'"):
            render_silhouettes(torch.zeros(1, 2, 3), None, torch.zeros(1), height=1.0)
        i, r = torch.tensor([0]), torch.tensor([0.1], dtype=F64)
        with pytest.raises(ValueError, match="'kinds'"):
            BodyModel(i, i, r, r, ("tail",))
        with pytest.raises(ValueError, match="'end'"):
            BodyModel(i, torch.tensor([0, 1]), r, r, ("head",))
        with pytest.raises(TypeError, match="'start'"):
            BodyModel(torch.tensor([0.0]), i, r, r, ("head",))
        with pytest.raises(ValueError, match="'radius_end'"):
            BodyModel(i, i, r, -r, ("head",))
        with pytest.raises(ValueError, match="together"):
            BodyModel(i, i, r, r, ("head",), virtual_index=torch.zeros(1, 3, dtype=torch.long))
        with pytest.raises(ValueError, match="'virtual_weight'"):
            BodyModel(i, i, r, r, ("head",), virtual_index=torch.zeros(1, 3, dtype=torch.long),
                      virtual_weight=torch.full((1, 3), 0.5, dtype=F64), num_points=1)
        body = body_model(sk)
        with pytest.raises(ValueError, match="'points'"):
            body.expand_points(torch.zeros(1, 3, 3, dtype=F64))


def test_every_skeleton_picture(shared_data, artifacts):
    """A grid to look at: each real skeleton (rows) at 0, 45, 90, 135 degrees, two frames apart."""
    rows = []
    for name in BVH_FILES + ["deepmimic_walk"]:
        m = load(name, shared_data)
        body = body_model(m.skeleton)
        pts = body_points(m)
        idx = torch.tensor([pts.shape[0] // 3] * 4 + [2 * pts.shape[0] // 3] * 4)
        az = torch.tensor([0.0, 45, 90, 135] * 2, dtype=F64)
        masks = render_silhouettes(pts[idx], body, az, camera=Camera(image_size=(96, 96)), up=m.skeleton.up,
                                   height=body.stature, target=standing_centre(pts[idx], body, m.skeleton.up))
        assert masks.flatten(1).any(1).all()
        rows.append(np.concatenate([np.pad(k.numpy().astype(np.uint8) * 255, 1, constant_values=90)
                                    for k in masks], axis=1))
    assert cv2.imwrite(str(artifacts / "bodies_all_skeletons.png"), np.concatenate(rows, axis=0))
