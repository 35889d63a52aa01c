"""A synthetic video with known silhouettes (rendered walker, textured noisy background, soft shadow, MJPG), and the
tiny model and export the CLI tests track it with. The fixtures are registered by ``tests/conftest.py``."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

H, W = 288, 480  # frame size (rows, columns)
PERSON_BGR = (70, 50, 165)  # flat clothing colour
ABSENT = 20  # index of the frame in which the person is hidden (truth: no silhouette)


@dataclass
class SyntheticVideo:
    path: Path  # the .avi written by the fixture
    truth: np.ndarray  # [T, H, W] bool rendered silhouettes (all False in frame ABSENT)
    background: np.ndarray  # [H, W, 3] uint8, the clean background (no shadow, no noise)
    fps: float


def textured_background(rng: np.random.Generator) -> np.ndarray:
    """Smooth colour blotches, a tiled floor with sharp grout lines, a few hard-edged 'furniture' boxes."""
    coarse = rng.uniform(70, 190, size=(8, 12, 3)).astype(np.float32)
    bg = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.normal(0, 12, size=(H // 4, W // 4, 3)).astype(np.float32), (W, H),
                      interpolation=cv2.INTER_LINEAR)
    bg = bg + fine
    floor = slice(int(0.78 * H), H)
    bg[floor] = 0.6 * bg[floor] + 0.4 * np.array([150, 160, 170], np.float32)
    bg[floor, ::24] *= 0.6  # vertical grout lines
    bg[int(0.78 * H)::10] *= 0.7  # horizontal grout lines
    for _ in range(4):
        x0, y0 = int(rng.integers(0, W - 60)), int(rng.integers(0, int(0.6 * H)))
        bg[y0:y0 + int(rng.integers(20, 60)), x0:x0 + int(rng.integers(20, 60))] = rng.uniform(40, 220, 3)
    return np.clip(bg, 0, 255).astype(np.uint8)


def render_walk() -> tuple[np.ndarray, float]:
    """Side-on DeepMimic walk (3 cycles, every 2nd frame) through a fixed camera: person crosses the frame."""
    from torchsil.render.body import body_model, body_points
    from torchsil.render.camera import Camera
    from torchsil.mocap.deepmimic import load_deepmimic
    from torchsil.render.silhouettes import render_silhouettes

    motion = load_deepmimic("humanoid3d_walk", repeat=3)
    pts = body_points(motion)[::2]  # [T, P, 3]
    T = pts.shape[0]
    target = pts[:, 0].mean(0, keepdim=True).expand(T, 3).clone()
    target[:, 1] += 0.12 * motion.skeleton.height()  # feet lower in the frame, as a camera at chest height
    masks = render_silhouettes(pts, body_model(motion.skeleton), torch.zeros(T, dtype=pts.dtype),
                               camera=Camera(image_size=(H, W), fill=0.55), height=motion.skeleton.height(),
                               target=target)
    return masks.numpy(), 15.0


def composite(truth: np.ndarray, bg: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Person in a flat colour over the background, a soft dark shadow at the feet, sensor noise."""
    frames = []
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    for m in truth:
        f = bg.astype(np.float32)
        if m.any():
            ys, xs = np.nonzero(m)
            foot_v, foot_u = float(ys.max()), float(xs[ys >= ys.max() - 3].mean())
            height = float(ys.max() - ys.min())
            # shadow: soft ellipse behind and below the feet, darkening by up to 45 %
            d2 = ((xx - foot_u - 0.25 * height) / (0.4 * height)) ** 2 + ((yy - foot_v) / (0.06 * height)) ** 2
            f *= 1.0 - 0.45 * np.exp(-d2)[..., None]
            f[m] = PERSON_BGR
        f += rng.normal(0.0, 4.0, size=f.shape)
        frames.append(np.clip(f, 0, 255).astype(np.uint8))
    return np.stack(frames)


@pytest.fixture(scope="session")
def synthetic_video(tmp_path_factory) -> SyntheticVideo:
    rng = np.random.default_rng(7)
    truth, fps = render_walk()
    truth[ABSENT] = False
    bg = textured_background(rng)
    frames = composite(truth, bg, rng)
    path = tmp_path_factory.mktemp("video") / "walker.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (W, H))
    assert writer.isOpened(), "OpenCV cannot write MJPG .avi here"
    for f in frames:
        writer.write(f)
    writer.release()
    return SyntheticVideo(path=path, truth=truth, background=bg, fps=fps)


@pytest.fixture(scope="session")
def tiny_model(tiny_training) -> Path:
    """model.pt of the tiny tracker trained once per session (tests/conftest.py: ``tiny_training``)."""
    return tiny_training.out / "model.pt"


@pytest.fixture(scope="session")
def tiny_export(tiny_model, tmp_path_factory) -> Path:
    """The tiny model exported by `torchsil export` (graphs, meta.json with the training framing and export id)."""
    from torchsil.cli import main

    out = tmp_path_factory.mktemp("tiny_export") / "onnx"
    assert main(["export", "--model", str(tiny_model), "--out", str(out), "--quiet"]) == 0
    return out
