"""Training sets: (pose vectors, camera azimuths, silhouettes, outline points) from motions × camera views.

Each (motion, view) pair is one *sequence*: the dynamics and the tracker are fitted and run within a sequence,
never across two. A view is a camera azimuth, fixed or one per frame (a camera orbiting the subject).
Built sets are cached on disk under a hash of everything that determines them, so a rerun is instant.
"""
from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from torchsil._checks import check_param
from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera
from torchsil.descriptors.contour import outline_points_batch
from torchsil.mocap.motion import Motion
from torchsil.mocap.pose import PoseCodec
from torchsil.render.augment import AugmentPolicy, augment_silhouettes
from torchsil.render.silhouettes import render_silhouettes, standing_centre
from torchsil.render.variation import BodyShape, Outfit, sample_body_shape, sample_outfit

__all__ = ["SequenceSpec", "SilhouetteSet", "build_silhouette_set", "vary_sequences", "default_cache_dir",
           "DATASET_VERSION"]

#: bump when rendering or outline extraction changes, so stale caches are not reused
DATASET_VERSION = 2


@dataclass(frozen=True)
class SequenceSpec:
    """One rendered sequence: a motion seen from a camera at ``azimuth_deg`` (scalar, or one per frame).

    Optional appearance (all ``None``: the plain capsule body, exactly as before these fields existed):
    ``body_shape`` (:class:`~torchsil.render.variation.BodyShape`) and ``outfit``
    (:class:`~torchsil.render.variation.Outfit`) go to :func:`~torchsil.render.body.body_model`; ``augment``
    (:class:`~torchsil.render.augment.AugmentPolicy`) is applied to the rendered masks with ``augment_seed``
    before the outlines are taken. :func:`vary_sequences` samples them per sequence. All enter the cache hash.
    """

    motion: Motion
    azimuth_deg: float | Tensor = 0.0
    body_shape: BodyShape | None = None
    outfit: Outfit | None = None
    augment: AugmentPolicy | None = None
    augment_seed: int = 0

    def __post_init__(self) -> None:
        for name, cls in (("body_shape", BodyShape), ("outfit", Outfit), ("augment", AugmentPolicy)):
            v = getattr(self, name)
            if v is not None and not isinstance(v, cls):
                raise TypeError(f"'{name}' must be a {cls.__name__} or None, got {type(v).__name__} instead")
        check_param("augment_seed", self.augment_seed, kind=int)

    def appearance(self) -> dict | None:
        """What the optional fields set (for the cache hash); ``None`` when all are off."""
        out = {}
        if self.body_shape is not None:
            out["body_shape"] = repr(self.body_shape)
        if self.outfit is not None:
            out["outfit"] = repr(self.outfit)
        if self.augment is not None and not self.augment.is_off():
            out["augment"] = repr(self.augment)
            out["augment_seed"] = self.augment_seed
        return out or None

    def azimuths(self) -> Tensor:
        T = self.motion.num_frames
        az = torch.as_tensor(self.azimuth_deg, dtype=torch.float64)
        if az.ndim == 0:
            az = az.expand(T).clone()
        if az.shape != (T,):
            raise ValueError(f"'azimuth_deg' of sequence '{self.motion.name}' must be a scalar or have shape [{T}], "
                             f"got {list(az.shape)} instead")
        return az


@dataclass
class SilhouetteSet:
    """Silhouettes and their poses, sequence by sequence (all tensors on the CPU; index with ``sequence``).

    Attributes:
        x: Tensor[N, m] float64 pose vectors (:class:`PoseCodec` layout).
        azimuth_deg: Tensor[N] float64 camera azimuth of each frame.
        masks: Tensor[N, H, W] bool silhouettes.
        points: Tensor[N, n_points, 2] float32 outline points, ``valid`` Tensor[N, n_points] bool, ``empty`` Tensor[N] bool.
        sequence: Tensor[N] long, which sequence each frame belongs to; ``names`` their names.
    """

    x: Tensor
    azimuth_deg: Tensor
    masks: Tensor
    points: Tensor
    valid: Tensor
    empty: Tensor
    sequence: Tensor
    names: list[str]

    def __len__(self) -> int:
        return int(self.x.shape[0])

    @property
    def num_sequences(self) -> int:
        return len(self.names)

    def sequence_slices(self) -> list[slice]:
        """Frames of each sequence (they are stored contiguously, in order)."""
        counts = torch.bincount(self.sequence, minlength=self.num_sequences).tolist()
        out, start = [], 0
        for c in counts:
            out.append(slice(start, start + c))
            start += c
        return out

    def split(self, values: Tensor) -> list[Tensor]:
        """Split a per-frame tensor [N, ...] into the sequences' pieces."""
        return [values[s] for s in self.sequence_slices()]


def default_cache_dir() -> Path:
    """``$TORCHSIL_CACHE`` or ``~/.cache/torchsil``."""
    return Path(os.environ.get("TORCHSIL_CACHE", Path.home() / ".cache" / "torchsil"))


def _config_hash(specs: Sequence[SequenceSpec], codec: PoseCodec, camera: Camera, n_points: int, build: float) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"version": DATASET_VERSION, "camera": repr(camera), "n_points": n_points, "build": build,
                         "channels": codec.channels, "up": codec.skeleton.up}).encode())
    for spec in specs:
        m = spec.motion
        h.update(m.name.encode())
        h.update(np.ascontiguousarray(m.euler_deg.cpu().numpy()).tobytes())
        h.update(np.ascontiguousarray(m.root_positions.cpu().numpy()).tobytes())
        h.update(np.ascontiguousarray(m.skeleton.offsets.cpu().numpy()).tobytes())
        h.update(np.ascontiguousarray(spec.azimuths().numpy()).tobytes())
        look = spec.appearance()
        if look is not None:  # absent for plain specs, so their hash (and cache) is the one from before
            h.update(json.dumps(look, sort_keys=True).encode())
    return h.hexdigest()[:20]


def build_silhouette_set(specs: Sequence[SequenceSpec], codec: PoseCodec, *, camera: Camera = Camera(),
                         n_points: int = 400, build: float = 1.0, cache_dir: str | Path | None = None,
                         use_cache: bool = True, progress: bool = True, desc: str = "render") -> SilhouetteSet:
    """Render every sequence, extract outline points and encode poses; cached by a hash of the config.

    Args:
        specs: the sequences (motion × camera azimuth).
        codec: encodes each motion relative to its camera.
        camera: image size, distance, elevation and framing of the renders.
        n_points: outline points per silhouette.
        build: body girth multiplier of the capsule body.
        cache_dir: where built sets are kept (default :func:`default_cache_dir`); ``use_cache=False`` rebuilds.
    """
    if not specs:
        raise ValueError("'specs' must hold at least one SequenceSpec, got an empty sequence instead")
    check_param("n_points", n_points, kind=int, low=8)
    for i, spec in enumerate(specs):
        if not isinstance(spec, SequenceSpec):
            raise TypeError(f"'specs[{i}]' must be a SequenceSpec, got {type(spec).__name__} instead")
    key = _config_hash(specs, codec, camera, n_points, build)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = cache / f"silhouettes-{key}.npz"
    if use_cache and path.is_file():
        cached = _load_or_none(path)
        if cached is not None:
            return cached

    xs, azs, masks, pts, valid, empty, seq, names = [], [], [], [], [], [], [], []
    bar = tqdm(total=sum(s.motion.num_frames for s in specs), desc=desc, unit="mask", disable=not progress)
    for i, spec in enumerate(specs):
        m = spec.motion
        az = spec.azimuths()
        body = body_model(m.skeleton, build=build, shape=spec.body_shape, outfit=spec.outfit)
        pos = body_points(m)
        # framing: the standing body's middle at the image centre, its stature at camera.fill of the height
        # (stature and centre come from the skeleton alone: shapes and clothes leave the framing as it is)
        mk = render_silhouettes(pos, body, az, camera=camera, up=m.skeleton.up, height=body.stature,
                                target=standing_centre(pos, body, m.skeleton.up))
        if spec.augment is not None and not spec.augment.is_off():
            mk = augment_silhouettes(mk, spec.augment, spec.augment_seed)
        p, v, e = outline_points_batch(mk, n_points=n_points)
        xs.append(codec.encode(m, az))
        azs.append(az)
        masks.append(mk.cpu())
        pts.append(p.cpu())
        valid.append(v.cpu())
        empty.append(e.cpu())
        seq.append(torch.full((m.num_frames,), i, dtype=torch.long))
        names.append(f"{m.name}@{_az_label(spec.azimuth_deg)}")
        bar.update(m.num_frames)
    bar.close()
    out = SilhouetteSet(x=torch.cat(xs), azimuth_deg=torch.cat(azs), masks=torch.cat(masks), points=torch.cat(pts),
                        valid=torch.cat(valid), empty=torch.cat(empty), sequence=torch.cat(seq), names=names)
    if use_cache:
        _save(out, path)
    return out


def vary_sequences(specs: Sequence[SequenceSpec], seed: int, *, shapes: bool = True, outfits: bool = True,
                   augment: AugmentPolicy | None = None, outfit_probs: dict | None = None,
                   per_motion: bool = False) -> list[SequenceSpec]:
    """Give each sequence its own sampled body, clothes and augmentation seed (reproducibly from ``seed``).

    Args:
        specs: the plain sequences.
        seed: seeds one CPU generator; the i-th spec's body, outfit and augmentation seed are drawn in order.
        shapes: sample a :class:`~torchsil.render.variation.BodyShape` per sequence.
        outfits: sample an :class:`~torchsil.render.variation.Outfit` per sequence (``outfit_probs`` are passed
            to :func:`~torchsil.render.variation.sample_outfit`).
        augment: an augmentation policy for every sequence (each with its own seed); ``None``: none.
        per_motion: one body and outfit per motion (the same person seen from several views) instead of one
            per sequence.

    Returns:
        new specs (the inputs are unchanged).
    """
    check_param("seed", seed, kind=int)
    for name, v in (("shapes", shapes), ("outfits", outfits), ("per_motion", per_motion)):
        check_param(name, v, kind=bool)
    if augment is not None and not isinstance(augment, AugmentPolicy):
        raise TypeError(f"'augment' must be an AugmentPolicy or None, got {type(augment).__name__} instead")
    g = torch.Generator().manual_seed(int(seed))
    people: dict[int, tuple] = {}
    out = []
    for i, spec in enumerate(specs):
        if not isinstance(spec, SequenceSpec):
            raise TypeError(f"'specs[{i}]' must be a SequenceSpec, got {type(spec).__name__} instead")
        key = id(spec.motion) if per_motion else i
        if key not in people:
            shape = sample_body_shape(g) if shapes else spec.body_shape
            outfit = sample_outfit(g, **(outfit_probs or {})) if outfits else spec.outfit
            people[key] = (shape, outfit)
        aug_seed = int(torch.randint(0, 2 ** 31 - 1, (1,), generator=g))
        shape, outfit = people[key]
        out.append(replace(spec, body_shape=shape, outfit=outfit,
                           augment=augment if augment is not None else spec.augment,
                           augment_seed=aug_seed if augment is not None else spec.augment_seed))
    return out


def _az_label(az) -> str:
    a = torch.as_tensor(az)
    if a.ndim == 0:
        return f"{float(a):g}deg"
    return f"{float(a[0]):g}..{float(a[-1]):g}deg"


def _save(s: SilhouetteSet, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    N, H, W = s.masks.shape
    np.savez_compressed(tmp, x=s.x.numpy(), azimuth_deg=s.azimuth_deg.numpy(),
                        masks=np.packbits(s.masks.numpy().reshape(N, -1), axis=1), mask_shape=np.array([N, H, W]),
                        points=s.points.numpy(), valid=s.valid.numpy(), empty=s.empty.numpy(),
                        sequence=s.sequence.numpy(), names=np.array(s.names))
    os.replace(tmp, path)


def _load_or_none(path: Path) -> SilhouetteSet | None:
    """The cached set at ``path``, or ``None`` (with a warning naming the file) when it cannot be read.

    A truncated or otherwise corrupt cache file (an interrupted copy, a full disk) is removed so the caller
    rebuilds and rewrites it; it never ends a run with a traceback from ``np.load``.
    """
    try:
        return _load(path)
    except Exception as err:  # zipfile / npy format / missing-key / shape errors: all mean "rebuild"
        warnings.warn(f"render cache file '{path}' is unreadable ({type(err).__name__}: {err}); rebuilding it",
                      RuntimeWarning, stacklevel=3)
        try:
            path.unlink()
        except OSError:
            pass
        return None


def _load(path: Path) -> SilhouetteSet:
    with np.load(path) as f:
        N, H, W = (int(v) for v in f["mask_shape"])
        masks = np.unpackbits(f["masks"], axis=1, count=H * W).reshape(N, H, W).astype(bool)
        return SilhouetteSet(x=torch.from_numpy(f["x"]), azimuth_deg=torch.from_numpy(f["azimuth_deg"]),
                             masks=torch.from_numpy(masks), points=torch.from_numpy(f["points"]),
                             valid=torch.from_numpy(f["valid"]), empty=torch.from_numpy(f["empty"]),
                             sequence=torch.from_numpy(f["sequence"]), names=[str(n) for n in f["names"]])
