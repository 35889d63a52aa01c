"""The package's conventions, written once: axes, Euler orders, file formats (torch-free; everything imports these).

Axes
    The world is ``"y"``-up (BVH, DeepMimic) or ``"z"``-up. :data:`HORIZONTAL_FRAME` maps the up axis to the
    coordinate indices ``(a, b, up)`` with ``(a, b, up)`` right-handed and cyclic (``up="y"``: a = z, b = x;
    ``up="z"``: a = x, b = y). The heading θ is the rotation about ``up`` (paper §4's azimuth); ``a`` and ``b``
    are the two horizontal axes: the camera's azimuth is measured in the (a, b) plane
    (:mod:`torchsil.render.camera`) and a pose vector stores the root's tilt as the (a, b) components of its
    rotation vector in x[2], x[3] (:mod:`torchsil.mocap.pose`, :mod:`torchsil.runtime.pose`).

Euler angles
    Degrees, BVH order (outermost first); :data:`TAIT_BRYAN_ORDERS` are the orders that decode to a unique
    principal triple (:func:`torchsil.runtime.rotations.matrix_to_euler`).

Formats
    ``model.pt`` (:mod:`torchsil.tracking.model_io`) and the ONNX export's ``meta.json``
    (:mod:`torchsil.deploy.onnx_export`, read by :class:`torchsil.runtime.OnnxTracker`) carry a format name and
    version; a reader accepts exactly its version.

Example:
    >>> horizontal_axes("y")
    (2, 0, 1)
    >>> axis_index("Z")
    2
"""
from __future__ import annotations

__all__ = ["UP_AXES", "AXIS_INDEX", "HORIZONTAL_FRAME", "TAIT_BRYAN_ORDERS", "axis_index", "horizontal_axes",
           "check_up", "MODEL_FORMAT", "MODEL_FORMAT_VERSION", "ONNX_FORMAT", "ONNX_FORMAT_VERSION",
           "RuntimeFormatError", "MAX_MOTION_FRAMES"]

#: the vertical axes a world may have
UP_AXES = ("y", "z")
#: coordinate index of an axis letter (either case)
AXIS_INDEX = {"x": 0, "y": 1, "z": 2, "X": 0, "Y": 1, "Z": 2}
#: up -> (a, b, up) coordinate indices, (a, b, up) right-handed and cyclic; a, b: the horizontal (tilt) axes
HORIZONTAL_FRAME = {"y": (2, 0, 1), "z": (0, 1, 2)}
#: Euler orders with three distinct axes (outermost first), the ones matrix_to_euler decodes
TAIT_BRYAN_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")

#: frames one motion may have after Motion.resample or Motion.repeat (a ':xN' spec): 1.9 h at 30 fps, about
#: 30 MB of float64 angles per 10 joints; checked before anything is allocated
MAX_MOTION_FRAMES = 200_000

#: model.pt "format" and the version this torchsil reads and writes
MODEL_FORMAT = "torchsil-model"
MODEL_FORMAT_VERSION = 1
#: the ONNX export's meta.json "format" and the version this torchsil reads and writes
ONNX_FORMAT = "torchsil-onnx"
ONNX_FORMAT_VERSION = 1


class RuntimeFormatError(ValueError):
    """A file or description is not of the torchsil format expected (missing files or fields, another format)."""


def check_up(up: object, name: str = "up") -> str:
    """``up`` itself when it is ``"y"`` or ``"z"``; otherwise a ValueError that names the argument."""
    if up not in UP_AXES:
        raise ValueError(f"'{name}' must be 'y' or 'z', got {up!r} instead")
    return up  # type: ignore[return-value]


def axis_index(axis: object, name: str = "axis") -> int:
    """The coordinate index (0, 1, 2) of ``"x"``, ``"y"`` or ``"z"`` (either case)."""
    if not isinstance(axis, str) or axis not in AXIS_INDEX:
        raise ValueError(f"'{name}' must be one of ['x', 'y', 'z'], got {axis!r} instead")
    return AXIS_INDEX[axis]


def horizontal_axes(up: object, name: str = "up") -> tuple[int, int, int]:
    """The coordinate indices ``(a, b, up)`` of a ``"y"``- or ``"z"``-up world (:data:`HORIZONTAL_FRAME`)."""
    return HORIZONTAL_FRAME[check_up(up, name)]
