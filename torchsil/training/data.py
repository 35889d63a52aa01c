"""The data stages of training (METHOD.md §1-3): motions, pose channels, silhouettes, descriptors.

``load_data``            train / validation / test motions resampled to one fps, aligned to one skeleton, and the
                         pose channels (:class:`PoseCodec`) chosen on the training motions → :class:`MotionData`
``render_sets``          silhouettes: every training frame from ``views`` azimuths, validation and test from one
                         camera → :class:`Renders`
``describe_silhouettes`` the descriptor's codebook fitted on training shape contexts, every silhouette described
                         (z), poses and descriptors split by sequence → :class:`Features`
``mirror_features``      the depth mirror of every training sequence rendered and described, row for row
                         → :class:`MirrorFeatures` (the rendered mirrors of the hypothesis model)

Each returns a frozen dataclass; each takes the config and the results it needs, so each runs alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from tqdm.auto import tqdm

from torchsil.descriptors.descriptor import SilhouetteDescriptor, fit_descriptor
from torchsil.mocap.motion import Motion
from torchsil.mocap.pose import PoseCodec
from torchsil.mocap.sources import align_to_skeleton, load_motion
from torchsil.render.camera import Camera
from torchsil.render.dataset import SequenceSpec, SilhouetteSet, build_silhouette_set
from torchsil.training.config import TrainConfig, check_config

__all__ = ["MotionData", "Renders", "DescriptorFit", "Features", "MirrorFeatures", "load_data", "render_sets",
           "fit_training_descriptor", "describe_silhouettes", "describe", "mirror_features"]


@dataclass(frozen=True)
class MotionData:
    """The motions (all on the first training motion's skeleton) and the pose channels chosen on the training ones."""

    train: list[Motion]
    val: Motion
    test: Motion
    codec: PoseCodec


@dataclass(frozen=True)
class Renders:
    """The camera, the training azimuths (degrees) and the three silhouette sets."""

    camera: Camera
    views: list[float]
    train: SilhouetteSet
    val: SilhouetteSet
    test: SilhouetteSet


@dataclass(frozen=True)
class DescriptorFit:
    """The fitted descriptor (on the config's device) and :func:`fit_descriptor`'s diagnostics."""

    descriptor: SilhouetteDescriptor
    info: dict


@dataclass(frozen=True)
class Features:
    """The fitted descriptor and the poses x / descriptors z of every set, float32 on the config's device.

    Shape:
        x_train [N, m], z_train [N, d]; x_val [Tv, m], z_val [Tv, d]; x_test [Tt, m], z_test [Tt, d];
        xs_train / zs_train: the training rows split by sequence.
    """

    descriptor: SilhouetteDescriptor
    info: dict
    x_train: Tensor
    z_train: Tensor
    x_val: Tensor
    z_val: Tensor
    x_test: Tensor
    z_test: Tensor
    xs_train: list[Tensor]
    zs_train: list[Tensor]


@dataclass(frozen=True)
class MirrorFeatures:
    """The rendered depth mirrors of the training rows: row n of ``z`` / ``x`` is the mirror of training row n.

    Shape:
        z [N, d], x [N, m] float32 on the config's device; empty [N] bool (no silhouette in the mirror's render).
    """

    z: Tensor
    x: Tensor
    empty: Tensor


def load_data(config: TrainConfig, *, progress: bool = True) -> MotionData:
    """Load, resample and align the motions; choose the pose channels on the training motions.

    Raises:
        ValueError: the validation or test motion is on another skeleton than the training motions, or a kept
            channel has no left/right counterpart on the same axis (:func:`torchsil.mocap.mirror.mirror_map`).
    """
    check_config(config)
    train_motions = [load_motion(s, fps=config.fps) for s in tqdm(config.train, desc="load", disable=not progress)]
    val_motion = load_motion(config.val, fps=config.fps)
    test_motion = load_motion(config.test, fps=config.fps)
    first = train_motions[0].skeleton  # files may list one hierarchy in different joint orders
    train_motions = [align_to_skeleton(m, first) for m in train_motions]
    val_motion, test_motion = align_to_skeleton(val_motion, first), align_to_skeleton(test_motion, first)
    codec = PoseCodec.from_motions(train_motions)  # symmetric: both sides of every kept channel
    from torchsil.mocap.mirror import mirror_map
    mirror_map(codec)  # the multiple-hypothesis modes need the front/back mirror: fail here, not after the fits
    for name, m in (("val", val_motion), ("test", test_motion)):
        if m.skeleton.joint_names != codec.skeleton.joint_names:
            raise ValueError(f"the {name} motion '{m.name}' is on another skeleton than the training motions")
    return MotionData(train=train_motions, val=val_motion, test=test_motion, codec=codec)


def render_sets(config: TrainConfig, data: MotionData, *, progress: bool = True) -> Renders:
    """Render every training frame from ``config.views`` evenly spaced azimuths (starting at
    ``config.val_azimuth_deg``; each sequence's camera sweeping smoothly about its view by up to
    ``config.view_sweep`` of half the spacing, :func:`torchsil.training.domain_gap.sweep_views`), the validation and
    test motions from ``config.val_azimuth_deg``.

    With ``config.appearance_copies`` the training set also holds that many copies of every motion × view, with
    sampled bodies and outfits or the body in everyday clothes (``config.appearance_kind``; and
    ``config.augment``), see :func:`torchsil.training.domain_gap.training_specs`;
    validation and test stay plain capsule-body renders."""
    from torchsil.training.domain_gap import training_specs  # lazy: domain_gap imports this package's config

    check_config(config)
    camera = Camera(image_size=(config.image_size, config.image_size))
    views = [config.val_azimuth_deg + 360.0 * i / config.views for i in range(config.views)]
    kw = dict(camera=camera, n_points=config.n_points, progress=progress)
    train_set = build_silhouette_set(training_specs(config, data.train, views), data.codec, desc="render train", **kw)
    val_set = build_silhouette_set([SequenceSpec(data.val, config.val_azimuth_deg)], data.codec,
                                   desc="render val", **kw)
    test_set = build_silhouette_set([SequenceSpec(data.test, config.val_azimuth_deg)], data.codec,
                                    desc="render test", **kw)
    return Renders(camera=camera, views=views, train=train_set, val=val_set, test=test_set)


def fit_training_descriptor(config: TrainConfig, renders: Renders, *, progress: bool = True) -> DescriptorFit:
    """Fit the descriptor's codebook (``config.codebook_k`` centres) on the non-empty training silhouettes."""
    check_config(config)
    dev = torch.device(config.device)
    keep = ~renders.train.empty
    descriptor, info = fit_descriptor(renders.train.points[keep].to(dev), renders.train.valid[keep].to(dev),
                                      k=config.codebook_k, seed=config.seed, progress=progress)
    return DescriptorFit(descriptor=descriptor.to(dev), info=info)


def describe(descriptor: SilhouetteDescriptor, silhouettes: SilhouetteSet, device: torch.device | str = "cpu", *,
             batch: int = 512) -> Tensor:
    """Descriptors z [N, d] (float32) of every silhouette of a set, ``batch`` at a time on ``device``."""
    dev = torch.device(device)
    zs = [descriptor(silhouettes.points[i: i + batch].to(dev), silhouettes.valid[i: i + batch].to(dev))
          for i in range(0, len(silhouettes), batch)]
    return torch.cat(zs).to(torch.float32)


def describe_silhouettes(config: TrainConfig, renders: Renders, fitted: DescriptorFit) -> Features:
    """Describe every silhouette with a fitted descriptor; poses to float32 on the device; training rows by sequence."""
    check_config(config)
    dev, f32 = torch.device(config.device), torch.float32
    descriptor = fitted.descriptor
    z_train, z_val, z_test = (describe(descriptor, s, dev) for s in (renders.train, renders.val, renders.test))
    x_train = renders.train.x.to(dev, f32)
    x_val, x_test = renders.val.x.to(dev, f32), renders.test.x.to(dev, f32)
    return Features(descriptor=descriptor, info=fitted.info, x_train=x_train, z_train=z_train, x_val=x_val, z_val=z_val,
                    x_test=x_test, z_test=z_test, xs_train=renders.train.split(x_train),
                    zs_train=renders.train.split(z_train))


def mirror_features(config: TrainConfig, data: MotionData, renders: Renders, features: Features, *,
                    progress: bool = True) -> MirrorFeatures:
    """Render and describe the depth mirror (:func:`torchsil.mocap.mirror.mirror_motion`) of every training
    sequence: the same specs as the training set (views, bodies, outfits, augmentation), each motion replaced by its
    mirror as seen from its camera; rows in the training set's order.

    Raises:
        ValueError: the mirrored set does not have the training set's rows (a changed spec list).
    """
    from dataclasses import replace

    from torchsil.mocap.mirror import mirror_motion
    from torchsil.training.domain_gap import training_specs  # lazy, as render_sets

    check_config(config)
    specs = [replace(sp, motion=mirror_motion(sp.motion, data.codec, sp.azimuths()))
             for sp in training_specs(config, data.train, renders.views)]
    mirrored = build_silhouette_set(specs, data.codec, camera=renders.camera, n_points=config.n_points,
                                    progress=progress, desc="render mirrors")
    if len(mirrored) != len(renders.train):
        raise ValueError(f"the mirrored training set has {len(mirrored)} rows, the training set {len(renders.train)}")
    dev = torch.device(config.device)
    return MirrorFeatures(z=describe(features.descriptor, mirrored, dev), x=mirrored.x.to(dev, torch.float32),
                          empty=mirrored.empty.to(dev))
