"""The green-screen clip's ground truth (torchsil.runtime.greenscreen): the luma-refined chroma key against its
slow reference, on synthetic 4:2:0 frames whose true coverage is known, and its outline on the real clip."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from segment_helpers import iou, luma_refined_alpha_loop
from torchsil.runtime.greenscreen import KEYS, chroma_background, luma_refined_alpha, person_alpha

SCREEN = (2, 249, 9)  # BGR of the clip's green screen (luma 149)


def render(shapes: list[tuple[str, tuple, tuple[int, int, int]]], hw: tuple[int, int], ss: int = 4
           ) -> tuple[np.ndarray, np.ndarray]:
    """A 4:4:4 frame of filled shapes over the screen, antialiased: drawn ``ss`` times larger, area-averaged.

    ``shapes``: ``("ellipse", (cx, cy, ax, ay, angle), bgr)`` or ``("rect", (x0, y0, x1, y1), bgr)`` in output
    pixels. Returns ``(frame [H, W, 3] uint8, coverage [H, W] float32)``.
    """
    H, W = hw
    big = np.zeros((H * ss, W * ss, 3), np.float32)
    big[:] = SCREEN
    cover = np.zeros((H * ss, W * ss), np.float32)
    for kind, g, colour in shapes:
        m = np.zeros((H * ss, W * ss), np.uint8)
        if kind == "ellipse":
            cx, cy, ax, ay, ang = g
            cv2.ellipse(m, (int(cx * ss), int(cy * ss)), (int(ax * ss), int(ay * ss)), ang, 0, 360, 1, -1)
        else:
            x0, y0, x1, y1 = g
            m[int(y0 * ss):int(y1 * ss), int(x0 * ss):int(x1 * ss)] = 1
        big[m > 0] = colour
        cover[m > 0] = 1.0
    frame = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
    return np.clip(np.round(frame), 0, 255).astype(np.uint8), cv2.resize(cover, (W, H), interpolation=cv2.INTER_AREA)


def as_420(frame: np.ndarray, smear: float = 1.0) -> np.ndarray:
    """The frame as a 4:2:0 codec stores it: chroma area-averaged to half resolution, smeared (Gaussian, ``smear``
    half-resolution pixels), interpolated back; luma untouched."""
    ycc = cv2.cvtColor(frame, cv2.COLOR_BGR2YCrCb).astype(np.float32)
    H, W = frame.shape[:2]
    for c in (1, 2):
        half = cv2.resize(ycc[..., c], (W // 2, H // 2), interpolation=cv2.INTER_AREA)
        if smear:
            half = cv2.GaussianBlur(half, (0, 0), smear)
        ycc[..., c] = cv2.resize(half, (W, H), interpolation=cv2.INTER_LINEAR)
    return cv2.cvtColor(np.clip(np.round(ycc), 0, 255).astype(np.uint8), cv2.COLOR_YCrCb2BGR)


def walker() -> list:
    """A dark figure (hair, trousers: luma ≈ 20–55) with a thin arm, on the screen."""
    return [("ellipse", (100, 40, 18, 22, 0), (20, 18, 22)),        # head, dark hair
            ("rect", (78, 60, 124, 140), (60, 50, 45)),               # torso, dark shirt
            ("rect", (124, 70, 130, 130), (40, 45, 70)),              # thin arm, 6 px wide
            ("ellipse", (88, 185, 10, 48, 8), (25, 20, 18)),         # legs, black trousers
            ("ellipse", (112, 185, 10, 48, -8), (25, 20, 18))]


# ---------------------------------------------------------------------------------------------- reference
def test_luma_key_vs_loop():
    """The box-filter statistics against explicit windows, on a noisy 4:2:0 scene with a figure and a patch as
    bright as the screen (where luma may not decide)."""
    shapes = walker()[:3] + [("rect", (20, 150, 50, 200), (230, 172, 70))]  # light-blue patch, luma ≈ 149
    frame, _ = render(shapes, (240, 200))
    rng = np.random.default_rng(0)
    frame = as_420(np.clip(frame + rng.normal(0, 3, frame.shape), 0, 255).astype(np.uint8))
    frame = cv2.resize(frame, (50, 60), interpolation=cv2.INTER_AREA)  # small: the loop is slow
    for band, radius in ((1, 3), (2, 5)):
        fast = luma_refined_alpha(frame, band=band, radius=radius)
        ref = luma_refined_alpha_loop(frame, band=band, radius=radius)
        np.testing.assert_allclose(fast, ref, atol=1e-5)
        assert fast.dtype == np.float32 and fast.shape == (60, 50)
        unknown_changed = (fast != (~chroma_background(frame)).astype(np.float32)).sum()
        assert unknown_changed > 0  # the test exercises the luma branch


# ---------------------------------------------------------------------------------------------- behaviour
def test_feature_420_edge_recovered():
    """On a 4:2:0 frame the colour key's edge moves inside the dark figure (its smeared edge looks green); the
    luma-refined key recovers the true coverage. On the 4:4:4 frame both are close, the refined one closer.

    Measured: 4:2:0 without smear, colour key IoU 0.866, refined 0.999; smeared by one half-resolution pixel
    0.692 / 0.993; 4:4:4 0.970 / 0.999."""
    frame444, cover = render(walker(), (270, 200))
    truth = cover[None] >= 0.5
    for smear in (0.0, 1.0):
        frame = as_420(frame444, smear)
        chroma = iou((~chroma_background(frame))[None], truth)[0]
        luma = iou((luma_refined_alpha(frame) >= 0.5)[None], truth)[0]
        print(f"smear {smear}: chroma key IoU {chroma:.3f}, luma-refined {luma:.3f}")
        assert luma >= 0.98 and luma >= chroma + 0.03
        # the coverage itself, near the edge too
        assert np.abs(luma_refined_alpha(frame) - cover).mean() < 0.02
    clean_chroma = iou((~chroma_background(frame444))[None], truth)[0]
    clean_luma = iou((luma_refined_alpha(frame444) >= 0.5)[None], truth)[0]
    print(f"4:4:4: chroma key IoU {clean_chroma:.3f}, luma-refined {clean_luma:.3f}")
    # the colour key loses the antialiased edge pixels even at full colour resolution (a half-dark, half-green
    # pixel is still saturated green); luma gives them their coverage
    assert clean_chroma >= 0.95 and clean_luma >= 0.99


def test_feature_low_contrast_keeps_colour_key():
    """Where the person is as bright as the screen luma cannot tell the sides apart: the colour key stands."""
    frame444, _ = render([("rect", (60, 60, 140, 180), (230, 172, 70))], (240, 200))  # light blue, luma ≈ 149
    frame = as_420(frame444)
    Y = cv2.cvtColor(frame444, cv2.COLOR_BGR2GRAY)
    assert abs(int(Y[120, 100]) - int(Y[10, 10])) < 10
    np.testing.assert_array_equal(luma_refined_alpha(frame), (~chroma_background(frame)).astype(np.float32))


def test_feature_clip_outline_on_luma_edges(shared_data):
    """On the real clip the refined outline lies on the luma's edges: its mean luma gradient is over twice the
    colour key's (measured: 286–313 against 82–105 on frames 0, 30, 60, 82), and it grows the key by 5–15 %
    (measured 7–11 %)."""
    from torchsil.runtime.video import read_video

    from segment_helpers import CLIP

    full, _ = read_video(shared_data / CLIP)
    for t in (0, 30, 60, 82):
        f = full[t]
        Y = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY).astype(np.float32)
        grad = np.hypot(cv2.Sobel(Y, cv2.CV_32F, 1, 0), cv2.Sobel(Y, cv2.CV_32F, 0, 1))
        chroma, luma = ~chroma_background(f), luma_refined_alpha(f) >= 0.5
        on_edge = []
        for m in (chroma, luma):
            m8 = m.astype(np.uint8)
            outline = cv2.dilate(m8, np.ones((3, 3), np.uint8)) != cv2.erode(m8, np.ones((3, 3), np.uint8))
            on_edge.append(float(grad[outline].mean()))
        assert on_edge[1] > 2.0 * on_edge[0], (t, on_edge)
        # the largest component only: specks in the green are not the person
        n, lab, st, _ = cv2.connectedComponentsWithStats(chroma.astype(np.uint8))
        body = lab == 1 + np.argmax(st[1:, cv2.CC_STAT_AREA])
        growth = (luma & ~chroma & cv2.dilate(body.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)).sum()
        assert 0.05 <= growth / body.sum() <= 0.15, (t, growth / body.sum())


def test_exception():
    frame = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="'band' and 'radius'"):
        luma_refined_alpha(frame, band=4, radius=4)
    with pytest.raises(ValueError, match="'band' and 'radius'"):
        luma_refined_alpha(frame, band=0)
    with pytest.raises(ValueError, match="'key' parameter"):
        person_alpha(frame, (4, 4), key="hsv")
    assert KEYS == ("luma", "chroma")


def test_paste_compositing_equation():
    """paste() against the compositing equation on a frame made by it: I = α F + (1 − α) G with a known person
    colour F and screen G; the composite must be α F + (1 − α) B (to rounding), also where 0 < α < 1."""
    from torchsil.runtime.composite import paste, screen_colour

    rng = np.random.default_rng(3)
    H, W = 40, 60
    alpha = np.zeros((H, W), np.float32)
    alpha[10:30, 20:40] = 1.0
    alpha[10:30, 19] = alpha[10:30, 40] = 0.6  # soft edge columns
    alpha[9, 20:40] = alpha[30, 20:40] = 0.3
    F = rng.uniform(10, 90, (H, W, 3))
    G = np.broadcast_to(np.float64(SCREEN), (H, W, 3))
    B = rng.uniform(0, 255, (H, W, 3))
    a = alpha[..., None].astype(np.float64)
    frame = np.round(a * F + (1 - a) * G).astype(np.uint8)
    np.testing.assert_allclose(screen_colour(frame, alpha), G, atol=0.5)
    got = paste(frame, alpha, B.astype(np.uint8)).astype(np.float64)
    want = a * F + (1 - a) * B.astype(np.uint8)
    assert np.abs(got - want).max() <= 1.5
    np.testing.assert_array_equal(got[alpha == 0], B.astype(np.uint8)[alpha == 0])
    np.testing.assert_array_equal(got[alpha == 1], frame[alpha == 1])
    blend = a * frame + (1 - a) * B.astype(np.uint8)  # the plain blend keeps the screen's share of edge pixels
    assert np.abs(blend - want)[(alpha > 0) & (alpha < 1)].max() > 20
