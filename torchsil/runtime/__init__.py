"""The torch-free core: numpy + OpenCV + onnxruntime, never torch (a test imports every module with torch blocked).

Everything that a deployed tracker needs lives here, and the torch side builds on it rather than re-writing it:

``checks``        argument contracts (the torch side adds tensor checks in :mod:`torchsil._checks`)
``conventions``   axes (up → heading and tilt axes), Euler orders, file format names and versions
``rotations``     the rotation maths of decoding (numpy core of :mod:`torchsil.mocap.rotations`)
``pose``          :class:`PoseDecoder`: pose vectors → angles, Euler angles (``PoseCodec.decode`` wraps it)
``sequence``      the tracking loop over any batched step (both trackers run it): :func:`track_sequence`, and the
                  tracking modes offline / online / single behind one entry point, :func:`track_modes`
``outline``       outline points of masks (numpy + OpenCV); :mod:`torchsil.descriptors.contour` is its torch shell
``video``         reading a video file or a folder / .npz of masks
``background``    the person by background subtraction (median or MOG2, shadows removed, person component)
``framing``       :class:`Framing` (stored in the model): silhouettes framed like the training renders
``onnx_tracker``  :class:`OnnxTracker`: the tracker on ONNX Runtime
``segment``       person masks from frames: a learned backend (MediaPipe models on ONNX Runtime, shipped in
                  ``models/``) and the background subtraction of ``background``, behind one :class:`Segmenter`
``hypotheses``    multiple-hypothesis tracking over candidate poses: proposals, scores, second-order Viterbi, beam,
                  and the :class:`HypothesisTables` a model carries for it
``refinement``    the offline path moved off its candidates on the same cost (majorise-minimise, banded smoother)
``calibration``   the scores' noise scales σ_z², π_x, π_d and the copy penalty δ, measured on a validation sequence
``quality``       is a run lost? checks on masks (refuse) and tracks (warn), the reprojection IoU summary
``bvh``           the BVH writer (numpy core; :func:`torchsil.mocap.bvh.save_bvh` is its torch shell)
``atomic``        outputs written atomically (temp file, fsync, rename; removed on failure and interrupt)
``stages``        :class:`~torchsil.runtime.stages.StageTimer`: wall-clock seconds of named stages (train and track)
``backend``       :class:`~torchsil.runtime.backend.TrackBackend`: what ``torchsil track`` needs of a tracker, and
                  :class:`~torchsil.runtime.backend.OnnxBackend`, its ONNX Runtime implementation
``greenscreen``   keying a green-screen clip: the person's matte, the truth segmenters are held to
``composite``     the keyed person pasted over moving backgrounds (segmenter test clips with a known truth)

The names below are imported lazily, so ``import torchsil.runtime.video`` does not load onnxruntime.
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {"OnnxTracker": "onnx_tracker", "OnnxTrackResult": "onnx_tracker", "PoseDecoder": "pose",
            "RuntimeFormatError": "conventions", "RUNTIME_FORMAT": "onnx_tracker", "SequenceResult": "sequence",
            "track_sequence": "sequence", "run_sequence": "sequence", "track_modes": "sequence",
            "HypothesisTables": "hypotheses", "Framing": "framing"}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'torchsil.runtime' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
