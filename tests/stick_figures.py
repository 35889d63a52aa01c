"""Masks drawn with OpenCV for the descriptor and descriptor-export tests (ellipses, rings, stick figures); the
fixtures are registered by ``tests/conftest.py``."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest


def stick_figure(size: int = 128, *, seed: int = 0, lean: float = 0.0) -> np.ndarray:
    """A person-like uint8 mask: head, torso, two two-segment arms and legs at seeded random angles."""
    rng = np.random.default_rng(seed)
    m = np.zeros((size, size), np.uint8)
    s = size / 128.0

    def P(x, y):
        return int(round(x * s)), int(round(y * s))

    cx = 64 + 10 * math.sin(lean)
    cv2.circle(m, P(cx, 18), int(8 * s), 1, -1)
    hip = (64.0, 70.0)
    neck = (cx, 30.0)
    cv2.line(m, P(*neck), P(*hip), 1, max(1, int(14 * s)))
    for side in (-1, 1):
        knee = (hip[0] + side * 10 + 25 * rng.uniform(-0.6, 0.6), 95.0)
        foot = (knee[0] + 15 * rng.uniform(-0.6, 0.6), 122.0)
        cv2.line(m, P(*hip), P(*knee), 1, max(1, int(9 * s)))
        cv2.line(m, P(*knee), P(*foot), 1, max(1, int(8 * s)))
        elbow = (neck[0] + side * rng.uniform(12, 24), 32 + rng.uniform(8, 22))
        hand = (elbow[0] + side * rng.uniform(-8, 12), elbow[1] + rng.uniform(5, 22))
        cv2.line(m, P(neck[0], neck[1] + 4), P(*elbow), 1, max(1, int(6 * s)))
        cv2.line(m, P(*elbow), P(*hand), 1, max(1, int(5 * s)))
    return m


def ellipse(size: int = 128, axes=(20, 45), angle: float = 0.0, centre=(64, 64)) -> np.ndarray:
    m = np.zeros((size, size), np.uint8)
    cv2.ellipse(m, centre, axes, angle, 0, 360, 1, -1)
    return m


def ring(size: int = 128, outer: int = 50, inner: int = 20) -> np.ndarray:
    m = np.zeros((size, size), np.uint8)
    cv2.circle(m, (size // 2, size // 2), outer, 1, -1)
    cv2.circle(m, (size // 2, size // 2), inner, 0, -1)
    return m


@pytest.fixture(scope="session")
def masks():
    """Drawing helpers: ``masks.stick_figure(seed=…)``, ``masks.ellipse(…)``, ``masks.ring(…)``."""
    class _M:
        pass
    m = _M()
    m.stick_figure, m.ellipse, m.ring = stick_figure, ellipse, ring
    return m


@pytest.fixture(scope="session")
def stick_batch():
    """24 seeded stick figures [24, 128, 128] uint8."""
    return np.stack([stick_figure(seed=s, lean=0.2 * (s % 3 - 1)) for s in range(24)])
