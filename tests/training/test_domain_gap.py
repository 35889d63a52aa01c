"""Appearance copies in the training set and report.json's ``domain_gap`` (issue 15)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from torchsil.mocap.sources import load_motion
from torchsil.render.augment import REAL_MASKS
from torchsil.training import data as D, domain_gap as G
from torchsil.training.config import TrainConfig


def test_nearest_distances_against_a_loop():
    g = torch.Generator().manual_seed(0)
    z, zt = torch.rand(7, 5, generator=g), torch.rand(11, 5, generator=g)
    ref = torch.tensor([min(float(((a.double() - b.double()) ** 2).sum().sqrt()) for b in zt) for a in z],
                       dtype=torch.float64)
    torch.testing.assert_close(G.nearest_distances(z, zt, batch=3), ref)
    assert torch.equal(G.nearest_distances(zt[:4], zt), torch.zeros(4, dtype=torch.float64))
    with pytest.raises(ValueError, match="'z'"):
        G.nearest_distances(z, zt[:, :4])


def test_training_specs():
    m = load_motion("humanoid3d_walk", fps=30.0)
    views = [0.0, 90.0]
    plain = G.training_specs(TrainConfig(appearance_copies=0, view_sweep=0.0), [m], views)
    assert [(s.azimuth_deg, s.body_shape, s.augment) for s in plain] == [(0.0, None, None), (90.0, None, None)]
    two = G.training_specs(TrainConfig(appearance_copies=2, appearance_kind="sampled", augment="real_masks", view_sweep=0.0),
                           [m], views)
    assert two[:2] == plain and len(two) == 6
    assert all(s.body_shape is not None and s.outfit is not None and s.augment == REAL_MASKS for s in two[2:])
    assert len({s.body_shape for s in two[2:]}) == 4  # one person per sequence and copy
    only = G.training_specs(TrainConfig(appearance_copies=1, appearance_kind="sampled", keep_plain=False, view_sweep=0.0),
                            [m], views)
    assert [(s.body_shape, s.outfit) for s in only] == [(s.body_shape, s.outfit) for s in two[2:4]]
    assert all(s.augment is None for s in only)
    assert G.training_specs(TrainConfig(appearance_copies=1, appearance_kind="sampled", appearance_seed=1, view_sweep=0.0),
                            [m], views) != \
        G.training_specs(TrainConfig(appearance_copies=1, appearance_kind="sampled", view_sweep=0.0), [m], views)


def test_clothed_training_specs():
    m = load_motion("humanoid3d_walk", fps=30.0)
    views = [0.0, 90.0]
    plain = G.training_specs(TrainConfig(appearance_copies=0, view_sweep=0.0), [m], views)
    one = G.training_specs(TrainConfig(view_sweep=0.0), [m], views)  # the default: one clothed copy
    assert one[:2] == plain and len(one) == 4
    assert all(s.body_shape is None and s.augment is None for s in one[2:])
    assert [(s.outfit.ease, s.outfit.shoes) for s in one[2:]] == [(0.015, G.CLOTHED_SHOES)] * 2
    three = G.training_specs(TrainConfig(appearance_copies=3, appearance_kind="clothed", augment="real_masks",
                                         view_sweep=0.0),
                             [m], views)
    assert [s.outfit.ease for s in three[2:]] == [0.01, 0.01, 0.015, 0.015, 0.02, 0.02]  # one copy per thickness
    assert all(s.augment == REAL_MASKS for s in three[2:]) and len({s.augment_seed for s in three[2:]}) == 6
    assert [o.ease for o in G.clothed_outfits(2)] == list(G.CLOTHED_EASE) and G.clothed_outfits(0) == []
    with pytest.raises(ValueError, match="'n'"):
        G.clothed_outfits(-1)


def test_view_sweep_against_a_loop():
    m = load_motion("humanoid3d_walk", fps=30.0)
    views = [0.0, 90.0, 180.0, 270.0]
    fixed = G.training_specs(TrainConfig(view_sweep=0.0), [m], views)
    cfg = TrainConfig(view_sweep=0.5, view_sweep_period_s=2.0)
    swept = G.training_specs(cfg, [m], views)  # the default: the plain renders and one clothed copy
    assert len(swept) == len(fixed) == 8
    golden = math.pi * (3.0 - math.sqrt(5.0))
    for j, (a, b) in enumerate(zip(fixed, swept)):
        assert dataclasses.replace(b, azimuth_deg=a.azimuth_deg) == a  # only the azimuth changes
        ref = [a.azimuth_deg + 0.5 * 45.0 * math.sin(2 * math.pi * t / (30.0 * 2.0) + j * golden)
               for t in range(m.num_frames)]
        np.testing.assert_allclose(b.azimuths().numpy(), ref, atol=1e-9)
    # the sweep stays within half the spacing times view_sweep, and reaches it
    dev = np.abs(np.concatenate([(b.azimuths() - a.azimuth_deg).numpy() for a, b in zip(fixed, swept)]))
    assert dev.max() <= 22.5 + 1e-9 and dev.max() > 22.0
    # one view: nothing between views to fill
    assert G.training_specs(cfg, [m], [30.0]) == G.training_specs(TrainConfig(view_sweep=0.0), [m], [30.0])
    with pytest.raises(ValueError, match="per-frame azimuth"):
        G.sweep_views(swept, cfg, 4)


def test_swept_azimuths_against_a_loop():
    from torchsil.render.camera import swept_azimuths
    ref = [10.0 + 7.0 * math.sin(2 * math.pi * t / (25.0 * 3.0) + 0.3) for t in range(100)]
    np.testing.assert_allclose(swept_azimuths(10.0, 100, 25.0, 7.0, 3.0, 0.3).numpy(), ref, atol=1e-9)
    assert swept_azimuths(10.0, 5, 25.0, 0.0, 3.0).tolist() == [10.0] * 5
    for kw, name in ((dict(n_frames=0), "n_frames"), (dict(fps=0.0), "fps"), (dict(amplitude_deg=-1.0), "amplitude_deg"),
                     (dict(period_s=0.0), "period_s")):
        args = dict(base_deg=0.0, n_frames=5, fps=25.0, amplitude_deg=1.0, period_s=1.0) | kw
        with pytest.raises(ValueError, match=f"'{name}'"):
            swept_azimuths(**args)


@pytest.mark.parametrize("changes, name", [
    (dict(appearance_copies=-1), "appearance_copies"), (dict(appearance_copies=1.5), "appearance_copies"),
    (dict(augment="blur", appearance_copies=1), "augment"),
    (dict(augment="real_masks", appearance_copies=0), "augment"),
    (dict(keep_plain=False, appearance_copies=0), "keep_plain"), (dict(appearance_seed=-1), "appearance_seed"),
    (dict(appearance_kind="naked", appearance_copies=1), "appearance_kind"),
    (dict(real_masks="x.npz"), "real_masks"), (dict(real_masks=("/nonexistent/masks.npz",)), "real_masks\\[0\\]"),
])
def test_exception(changes, name, tmp_path):
    with pytest.raises((ValueError, TypeError), match=f"'{name}'"):
        G.check_appearance_config(TrainConfig(**changes))
    with pytest.raises((ValueError, TypeError), match=f"'{name}'"):
        from torchsil.training.pipeline import train
        train(TrainConfig(**changes, out=str(tmp_path / "never")), progress=False)
    assert not (tmp_path / "never").exists()


def test_report_without_real_masks(tiny_training):
    gap = tiny_training.report["domain_gap"]
    assert gap["real"] == {} and gap["appearance"]["appearance_copies"] == 0  # the tiny config: plain only
    syn = gap["synthetic_test"]
    assert syn["nn_distance"] > 0 and syn["joint_activity"] > 0 and syn["observation_activity"] > 0


def _full_frame(masks: torch.Tensor, scale: int = 3) -> np.ndarray:
    """Renders as a camera would deliver them: larger, off-centre, in a wide frame."""
    m = masks.numpy().repeat(scale, 1).repeat(scale, 2)
    T, H, W = m.shape
    out = np.zeros((T, H + 40, W * 2), dtype=np.uint8)
    out[:, 30: 30 + H, 10: 10 + W] = m
    return out


def test_render_stage_with_appearance_copies(tiny_training):
    cfg = dataclasses.replace(tiny_training.config, appearance_kind="sampled", view_sweep=0.0)  # views comparable
    data = D.load_data(cfg, progress=False)
    plain = D.render_sets(dataclasses.replace(cfg, appearance_copies=0), data, progress=False)
    varied = D.render_sets(dataclasses.replace(cfg, appearance_copies=1, augment="real_masks"), data, progress=False)
    n = len(plain.train)
    default = TrainConfig()
    clothed = D.render_sets(dataclasses.replace(cfg, appearance_copies=default.appearance_copies,
                                                appearance_kind=default.appearance_kind), data, progress=False)
    assert len(clothed.train) == 2 * n and torch.equal(clothed.train.masks[:n], plain.train.masks)
    assert not (plain.train.masks & ~clothed.train.masks[n:]).any()  # clothes only add
    assert clothed.train.masks[n:].sum() > 1.1 * plain.train.masks.sum()
    assert varied.train.num_sequences == 2 * plain.train.num_sequences and len(varied.train) == 2 * n
    assert torch.equal(varied.train.masks[:n], plain.train.masks)  # the plain renders are kept, first
    assert torch.equal(varied.train.x[n:], plain.train.x) and not torch.equal(varied.train.masks[n:], plain.train.masks)
    assert torch.equal(varied.test.masks, plain.test.masks) and torch.equal(varied.val.masks, plain.val.masks)
    only = D.render_sets(dataclasses.replace(cfg, appearance_copies=1, keep_plain=False), data, progress=False)
    assert len(only.train) == n and not torch.equal(only.train.masks, plain.train.masks)


def test_report_with_real_masks(tiny_training, tmp_path):
    """'Real' sets: the test renders themselves in a camera-sized frame (ratio ~1: the framing must reproduce the
    training renders'), and training renders framed the same way (ratio well below 1: they are training z, up
    to the reframing)."""
    cfg, tracker = tiny_training.config, tiny_training.tracker
    data = D.load_data(cfg, progress=False)
    renders = D.render_sets(cfg, data, progress=False)
    features = D.describe_silhouettes(cfg, renders, D.DescriptorFit(descriptor=tracker.descriptor, info={}))
    same = _full_frame(renders.test.masks)
    np.savez_compressed(tmp_path / "same.npz", masks=same)
    np.savez_compressed(tmp_path / "seen.npz", masks=_full_frame(renders.train.masks[::3]))
    cfg = dataclasses.replace(cfg, real_masks=(str(tmp_path / "same.npz"), str(tmp_path / "seen.npz")))
    gap = G.domain_gap_report(cfg, tracker, features)
    assert gap["synthetic_test"] == tiny_training.report["domain_gap"]["synthetic_test"]
    assert gap["training_frames"] == len(renders.train)
    same_row, seen_row = gap["real"]["same"], gap["real"]["seen"]
    assert same_row["frames"] == len(renders.test) and same_row["nonempty_frames"] == len(renders.test)
    assert 0.7 < same_row["ratio"] < 1.5, gap
    assert seen_row["ratio"] < 0.6 * same_row["ratio"], gap  # training frames lie (nearly) on training z
    for row in (same_row, seen_row):
        assert row["ratio"] == pytest.approx(row["nn_distance"] / gap["synthetic_test"]["nn_distance"])
        assert row["joint_activity"] >= 0 and row["observation_activity"] >= 0


def test_docstring_examples():
    import doctest

    assert doctest.testmod(G).failed == 0


def test_selection_split_with_appearance_copies(tiny_training):
    """The held-out frames are the same in the plain and the clothed renders; windows come from the plain ones."""
    from torchsil.training.selection_data import selection_split

    tracker = tiny_training.tracker
    cfg = dataclasses.replace(tiny_training.config, appearance_copies=1, appearance_kind="clothed")  # the default
    data = D.load_data(cfg, progress=False)
    fit = D.DescriptorFit(descriptor=tracker.descriptor, info={})
    both = D.describe_silhouettes(cfg, D.render_sets(cfg, data, progress=False), fit)
    plain_cfg = dataclasses.replace(cfg, appearance_copies=0)
    plain = D.describe_silhouettes(plain_cfg, D.render_sets(plain_cfg, data, progress=False), fit)
    a, b = selection_split(cfg, both), selection_split(plain_cfg, plain)
    n = int(sum(len(x) for x in plain.xs_train))
    assert len(a.fit_rows) == 2 * n and torch.equal(a.fit_rows[:n], b.fit_rows)
    assert torch.equal(a.fit_rows[n:], b.fit_rows) and not bool(b.fit_rows.all())  # frames are held out
    assert [w.name for w in a.windows] == [w.name for w in b.windows]
    assert all(torch.equal(u.z, w.z) for u, w in zip(a.windows, b.windows))  # tracked on the plain renders
    assert len(a.fit_xs) == 2 * len(b.fit_xs)
    with pytest.raises(ValueError, match="appearance group"):
        selection_split(cfg, plain)
