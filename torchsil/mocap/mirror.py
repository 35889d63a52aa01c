"""The front/back ambiguity of a silhouette as a linear map on pose vectors: x' = sign · x[perm].

A silhouette is (up to perspective) unchanged when the body is reflected through the plane through the body
perpendicular to the camera's viewing direction (the depth reflection). A reflection is not a rotation: the
reflected body is the mirror image, with its left and right limbs exchanged. In the pose codec's terms
(:mod:`torchsil.mocap.pose`: heading θ relative to the camera; at θ = 0 the camera looks along the horizontal
axis ``a`` of :mod:`torchsil.render.camera`, and the body is in its rest orientation):

* the heading: with S_view the reflection of the viewing axis and S_lat that of the body's lateral axis L at rest
  (:func:`lateral_axis`, the axis its left and right hips are offset along), the reflected body is
  ``R_up(−θ) · S_view · body`` and ``S_view · body = (S_view S_lat) · (S_lat · body)``. ``S_lat · body`` is the
  body with its limbs exchanged (below); ``S_view S_lat`` is the identity when L is the viewing axis ``a`` (a
  body that is seen side-on at θ = 0, as DeepMimic's humanoid, hips along z) and a 180° turn about the vertical
  when L is the other horizontal axis ``b`` (a body seen from the front at θ = 0, as every BVH skeleton in
  ``../shared/data``: CMU, SFU, GAMES-105, hips along x in a y-up world). So θ → −θ, the pair (cos θ, sin θ) →
  (cos θ, −sin θ), for L = a, and θ → 180° − θ, the pair → (−cos θ, sin θ), for L = b. (θ → θ + 180° is a
  rotation: it flips the silhouette left-right in the image; the two maps differ by it, and the wrong one casts
  a silhouette about as unlike as an unrelated frame.)
* every other rotation R (the root's tilt and each joint's local rotation, whose rest frames are aligned with
  the world axes, as in BVH and DeepMimic files) goes to S_lat R S_lat: a rotation by φ about an axis u becomes a
  rotation by −φ about S_lat·u, so the Euler channel about the lateral axis keeps its value and the channels
  about the two other axes change sign;
* the channels of each ``left*`` joint trade places with those of the matching ``right*`` joint.

Measured with the renderer (``tests/mocap/test_mirror.py``, walker/turn_left1 at headings 0°, 30°, …, 330°):
the full map keeps a silhouette's IoU at 0.88-0.92 at every heading, against 0.35-0.70 for θ → −θ alone (no
limb swap), for θ → 180° − θ, and for θ → θ + 180°, and 0.65 between two frames of the walk 0.1 s apart. On the
BVH captures of ``../shared/data`` (L = b) the map keeps 0.82-0.93 at headings 20°-250°; the θ → −θ heading
that earlier releases used for every skeleton gave them 0.35-0.72 (``tests/mocap/test_mirror.py`` also checks
a skeleton turned so that L = b, and a Z-up one).

The map is plain index and sign data (numpy), so the torch-free runtime applies it with
:func:`torchsil.runtime.hypotheses.apply_mirror`.
"""
from __future__ import annotations

import numpy as np

import torch

from torchsil.mocap.motion import Motion
from torchsil.mocap.pose import PoseCodec, other_side as _other_side
from torchsil.runtime.hypotheses import apply_mirror

__all__ = ["mirror_map", "lateral_axis", "mirror_motion"]



def lateral_axis(codec: PoseCodec) -> int:
    """The world axis (0, 1, 2 = x, y, z) along which the skeleton's left and right hips are offset at rest:
    the axis the mirror reflects (the body's left-right axis at heading 0)."""
    sk = codec.skeleton
    names = list(sk.joint_names)
    offsets = np.asarray(sk.offsets, dtype=np.float64)
    pairs = [(j, names.index(_other_side(n))) for j, n in enumerate(names)
             if _other_side(n) != n and _other_side(n) in names]
    if not pairs:
        raise ValueError("the codec's skeleton has no left/right joint pairs; a mirror needs them")
    spread = np.zeros(3)
    for j, k in pairs:
        spread += np.abs(offsets[j] - offsets[k])
    up = "xyz".index(sk.up)
    spread[up] = -1.0
    return int(np.argmax(spread))


def mirror_map(codec: PoseCodec) -> tuple[np.ndarray, np.ndarray]:
    """The depth-reflection map of a codec's pose vectors (see the module docstring).

    Returns:
        perm (ndarray[m] int64) and sign (ndarray[m] float64): mirror(x) = sign * x[..., perm]; applying it
        twice gives x back.

    Raises:
        ValueError: a selected channel of a left/right joint has no counterpart among the selected channels.
    """
    if not isinstance(codec, PoseCodec):
        raise TypeError(f"'codec' must be a PoseCodec, got {type(codec).__name__} instead")
    sk = codec.skeleton
    names = list(sk.joint_names)
    lat = "XYZ"[lateral_axis(codec)]
    m = codec.dim
    perm = np.arange(m, dtype=np.int64)
    sign = np.ones(m, dtype=np.float64)
    # the root's tilt is stored as the rotation-vector components on the horizontal axes (a, b) of pose._AXES
    a, b = {"y": ("z", "x"), "z": ("x", "y")}[sk.up]
    if lat == a.upper():  # seen side-on at θ = 0: θ → −θ
        sign[1] = -1.0
    else:  # lat == b, seen from the front at θ = 0: θ → 180° − θ (module docstring)
        sign[0] = -1.0
    sign[2] = 1.0 if a.upper() == lat else -1.0
    sign[3] = 1.0 if b.upper() == lat else -1.0
    col = {ch: 4 + i for i, ch in enumerate(codec.channels)}
    for (j, c), i in col.items():
        other = _other_side(names[j])
        jo = names.index(other) if other in names else j
        axis = sk.rotation_orders[j][c]
        oc = sk.rotation_orders[jo].find(axis)
        if (jo, oc) not in col:
            raise ValueError(f"channel {names[j]}.{axis} has no mirror channel {other}.{axis} among the codec's "
                             "channels; build the codec with both sides selected")
        perm[i] = col[(jo, oc)]
        sign[i] = 1.0 if axis == lat else -1.0
    return perm, sign


def mirror_motion(motion: Motion, codec: PoseCodec, camera_azimuth_deg: "float | torch.Tensor") -> Motion:
    """The motion whose every frame is the depth reflection (:func:`mirror_map`) of ``motion``'s as seen from a
    camera at ``camera_azimuth_deg``: encode, map, decode, on ``motion``'s own skeleton (its bone offsets) and root
    positions, so that it renders like ``motion`` does (the camera follows the root). Channels the codec does not
    select take their training means, as in any decoded pose.

    Its use: rendering the mirror of every training pose, so that a mirrored pose is scored by its own silhouette
    (:func:`torchsil.training.data.mirror_features`) instead of borrowing the original's; the two differ by
    perspective and self-occlusion (rendered IoU 0.88-0.92, see the module docstring).

    Example:
        >>> from torchsil.mocap.sources import load_motion
        >>> walk = load_motion("walker/0walk_forward")
        >>> codec = PoseCodec.from_motions([walk])
        >>> back = mirror_motion(mirror_motion(walk, codec, 30.0), codec, 30.0)  # an involution
        >>> bool((codec.encode(back, 30.0) - codec.encode(walk, 30.0)).abs().max() < 1e-6)
        True
    """
    if not isinstance(motion, Motion):
        raise TypeError(f"'motion' must be a Motion, got {type(motion).__name__} instead")
    perm, sign = mirror_map(codec)
    x = codec.encode(motion, camera_azimuth_deg)
    xm = torch.from_numpy(apply_mirror(x.detach().cpu().numpy(), perm, sign)).to(x)  # the one mirror formula
    mm = codec.decode(xm, camera_azimuth_deg=camera_azimuth_deg, root_positions=motion.root_positions,
                      frame_time=motion.frame_time)
    return Motion(motion.skeleton, mm.root_positions.to(motion.root_positions), mm.euler_deg.to(motion.euler_deg),
                  motion.frame_time, name=f"{motion.name}~mirror", loop=motion.loop)
