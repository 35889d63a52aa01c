"""Pose vectors → angles and per-joint Euler angles: the one pose decoder (numpy; paper §4's representation).

A pose vector x [m] holds ``heading_scale·(cos θ, sin θ)`` (θ the camera-relative heading), the root's tilt as
the two horizontal components of its rotation vector (degrees, the (a, b) axes of
:data:`torchsil.runtime.conventions.HORIZONTAL_FRAME`), then the Euler angles (degrees) of the selected joint
channels (see :mod:`torchsil.mocap.pose`, which encodes). :class:`PoseDecoder` inverts that:

* :meth:`PoseDecoder.angles`: the angles the error measure compares (paper eq. 5): θ = atan2, then x[2:];
* :meth:`PoseDecoder.euler`: every joint's Euler angles, unselected channels at their training means, the root
  rebuilt as ``R_up(θ + azimuth) · tilt`` and decoded to its channel order without jumps over time.

:meth:`torchsil.mocap.pose.PoseCodec.decode` and ``.angles`` are torch shells over this class, and
:class:`torchsil.runtime.OnnxTracker` builds one from the ``"codec"`` entry of meta.json.

Example:
    >>> codec = {"skeleton": {"joint_names": ["hips", "knee"], "rotation_orders": ["ZXY", "X"], "up": "y"},
    ...          "channels": [[1, 0]], "defaults": [[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]], "heading_scale": 57.3}
    >>> dec = PoseDecoder(codec)
    >>> dec.angles(np.array([0.0, 57.3, 0.0, 0.0, 30.0]))
    array([90.,  0.,  0., 30.])
    >>> dec.euler(np.array([[57.3, 0.0, 0.0, 0.0, 30.0]]))[0, 1]
    array([30.,  0.,  0.])
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from torchsil.runtime.checks import as_array
from torchsil.runtime.conventions import HORIZONTAL_FRAME, TAIT_BRYAN_ORDERS, RuntimeFormatError
from torchsil.runtime.rotations import axis_angle_to_matrix, elementary, matrix_to_euler_continuous

__all__ = ["PoseDecoder"]


class PoseDecoder:
    """Pose vectors x → angles and per-joint Euler angles, from a codec description (no torch).

    Args:
        codec: ``{"skeleton": {"joint_names", "rotation_orders", "up", ...}, "channels", "defaults",
            "heading_scale"}``: the ``"codec"`` entry of meta.json (:func:`torchsil.deploy.onnx_export.codec_to_json`)
            or :meth:`torchsil.mocap.pose.PoseCodec.to_dict` (defaults may be any array-like).

    Raises:
        RuntimeFormatError: a field is missing or malformed (a ValueError).

    Attributes:
        joint_names, rotation_orders, up, channels ((joint, channel) pairs in x order), defaults (ndarray[J, 3]),
        heading_scale, dim (m), angle_names.
    """

    def __init__(self, codec: dict):
        try:
            sk = codec["skeleton"]
            joint_names, rotation_orders, up = sk["joint_names"], sk["rotation_orders"], sk["up"]
            channels, defaults, heading_scale = codec["channels"], codec["defaults"], codec["heading_scale"]
        except (KeyError, TypeError) as e:
            raise RuntimeFormatError(f"the 'codec' lacks {e}: expected skeleton (joint_names, "
                                   f"rotation_orders, up), channels, defaults, heading_scale "
                                   f"(torchsil.deploy.onnx_export.codec_to_json)") from None
        self._setup(joint_names, rotation_orders, up, channels, defaults, heading_scale)

    @classmethod
    def from_fields(cls, *, joint_names: Sequence[str], rotation_orders: Sequence[str], up: str,
                    channels: Sequence[Sequence[int]], defaults, heading_scale: float) -> "PoseDecoder":
        """A decoder from its fields directly (what :class:`torchsil.mocap.pose.PoseCodec` holds)."""
        self = cls.__new__(cls)
        self._setup(joint_names, rotation_orders, up, channels, defaults, heading_scale)
        return self

    def _setup(self, joint_names, rotation_orders, up, channels, defaults, heading_scale) -> None:
        try:
            self.joint_names = tuple(str(n) for n in joint_names)
            self.rotation_orders = tuple(str(o).upper() for o in rotation_orders)
            self.up = str(up).lower()
            self.channels = tuple((int(j), int(c)) for j, c in channels)
            self.defaults = np.array(defaults, dtype=np.float64)  # [J, 3], a copy
            self.heading_scale = float(heading_scale)
        except (TypeError, ValueError) as e:
            raise RuntimeFormatError(f"the codec has a malformed field ({e})") from None
        if self.up not in HORIZONTAL_FRAME:
            raise RuntimeFormatError(f"the codec's 'up' must be 'y' or 'z', got {self.up!r} instead")
        J = len(self.joint_names)
        if len(self.rotation_orders) != J:
            raise RuntimeFormatError(f"the codec's 'rotation_orders' must hold {J} orders, got {len(self.rotation_orders)}")
        if self.defaults.shape != (J, 3):
            raise RuntimeFormatError(f"the codec's 'defaults' must have shape [{J}, 3], "
                                   f"got {list(self.defaults.shape)} instead")
        bad = [(j, c) for j, c in self.channels if not (0 <= j < J and 0 <= c < len(self.rotation_orders[j]))]
        if bad:
            raise RuntimeFormatError(f"the codec's 'channels' {bad} name no channel of the skeleton")
        self._jj = np.array([j for j, _ in self.channels], dtype=np.int64)
        self._cc = np.array([c for _, c in self.channels], dtype=np.int64)

    @property
    def dim(self) -> int:
        """m: the length of a pose vector (4 root numbers + the selected channels)."""
        return 4 + len(self.channels)

    @property
    def angle_names(self) -> tuple[str, ...]:
        """Heading, the two tilt components, then ``joint.channel``: the columns of :meth:`angles`."""
        return ("heading", "tilt_a", "tilt_b") + tuple(
            f"{self.joint_names[j]}.{self.rotation_orders[j][c]}" for j, c in self.channels)

    def angles(self, x) -> np.ndarray:
        """Pose vectors → the angles the error measure compares (paper eq. 5), degrees, float64.

        Shape:
            ``[..., m]`` → ``[..., m − 1]``: heading (atan2 of the first two numbers), then x[2:].
        """
        x, _ = as_array(x, "x", ["*", self.dim], dtype=np.float64)
        heading = np.rad2deg(np.arctan2(x[..., 1], x[..., 0]))
        return np.concatenate([heading[..., None], x[..., 2:]], axis=-1)

    def euler(self, x, camera_azimuth_deg: float | np.ndarray = 0.0) -> np.ndarray:
        """Pose vectors → Euler angles (degrees, each joint's BVH channel order, zero-padded to 3) per joint.

        Args:
            x: [T, m] pose vectors.
            camera_azimuth_deg: scalar or [T]; added back to the camera-relative heading.

        Returns:
            ndarray[T, J, 3] float64 (``PoseCodec.decode(x).euler_deg``).
        """
        x, b = as_array(x, "x", ["T", self.dim], dtype=np.float64)
        T = b["T"]
        az = np.asarray(camera_azimuth_deg, dtype=np.float64)
        az = np.broadcast_to(az, (T,)) if az.ndim == 0 else as_array(az, "camera_azimuth_deg", [T])[0]
        order = self.rotation_orders[0]
        if order not in TAIT_BRYAN_ORDERS:
            raise ValueError(f"the root's rotation order must be one of {list(TAIT_BRYAN_ORDERS)} to decode, "
                             f"got {order!r}")
        euler = np.repeat(self.defaults[None], T, axis=0)  # [T, J, 3]
        if self.channels:
            euler[:, self._jj, self._cc] = x[:, 4:]
        theta = np.rad2deg(np.arctan2(x[:, 1], x[:, 0])) + az  # [T] absolute heading
        a, b_, up = HORIZONTAL_FRAME[self.up]
        tilt = np.zeros((T, 3))
        tilt[:, a], tilt[:, b_] = x[:, 2], x[:, 3]
        R_root = elementary(up, np.deg2rad(theta)) @ axis_angle_to_matrix(np.deg2rad(tilt))  # [T, 3, 3]
        euler[:, 0, : len(order)] = matrix_to_euler_continuous(R_root, order)
        return euler

    def __repr__(self) -> str:
        return f"PoseDecoder({len(self.joint_names)} joints, dim={self.dim}, up={self.up!r})"

