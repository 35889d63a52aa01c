"""What every subcommand shares: the one-line user error, stage messages, and the checks made before any work.

Nothing here imports torch at module level (``torchsil track --onnx`` runs without it); :func:`check_device`
imports it when called.
"""
from __future__ import annotations

import importlib
import os
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Iterable, Mapping

__all__ = ["CLIError", "EXIT_USAGE", "say", "check_input_file", "check_input_dir", "check_output_file",
           "check_output_dir", "check_not_overwriting", "check_device", "check_fps", "require_torch",
           "load_checked_model", "FPS_BOUNDS", "check_initial_poses", "check_init_poses", "INIT_HEADING_TOLERANCE",
           "INIT_ANGLE_TOLERANCE_DEG"]

EXIT_USAGE = 2  # bad input: the user's to fix
FPS_BOUNDS = (1.0, 1000.0)  # frame rates accepted by --fps (and BVH Frame Time 0.001 .. 1 s)


class CLIError(Exception):
    """A user-facing failure: printed as one line ``torchsil <command>: error: ...``, exit status 2."""


def say(quiet: bool, msg: str) -> None:
    """A stage message on stderr (``[torchsil] ...``) unless ``quiet``."""
    if not quiet:
        print(f"[torchsil] {msg}", file=sys.stderr, flush=True)


def require_torch(why: str) -> None:
    """CLIError unless torch imports (the deployment install has no torch)."""
    try:
        importlib.import_module("torch")
    except ImportError:
        raise CLIError(f"{why} needs torch, which is not installed here (pip install 'torchsil[train]'), "
                       f"or track with --onnx alone") from None


def check_input_file(path: Path, flag: str, what: str = "file") -> Path:
    """``path`` exists, is a file (not a folder) and can be opened for reading."""
    if path.is_dir():
        raise CLIError(f"{flag} '{path}' is a directory, expected a {what}")
    if not path.exists():
        raise CLIError(f"{flag} '{path}' does not exist")
    try:
        with open(path, "rb") as fh:
            fh.read(1)
    except OSError as err:
        raise CLIError(f"{flag} '{path}' cannot be read ({err.strerror or err})") from None
    return path


def check_input_dir(path: Path, flag: str, what: str = "folder") -> Path:
    """``path`` exists and is a readable folder."""
    if not path.exists():
        raise CLIError(f"{flag} '{path}' does not exist")
    if not path.is_dir():
        raise CLIError(f"{flag} '{path}' is not a folder, expected a {what}")
    try:
        os.listdir(path)
    except OSError as err:
        raise CLIError(f"{flag} '{path}' cannot be read ({err.strerror or err})") from None
    return path


def _writable_folder(folder: Path, flag: str, path: Path) -> None:
    """The folder exists and a file can be created in it, or its nearest existing ancestor allows creating it."""
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise CLIError(f"{flag} '{path}': '{probe}' is a file, not a folder")
    try:  # os.access is wrong for root and on some file systems: try it
        fd, tmp = tempfile.mkstemp(prefix=".torchsil-write-test-", dir=probe)
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise CLIError(f"{flag} '{path}': the folder '{probe}' is not writable ({err.strerror or err})") from None


def check_output_file(path: Path, flag: str) -> Path:
    """``path`` is not a folder and its folder exists (or can be created) and is writable."""
    if path.is_dir():
        raise CLIError(f"{flag} '{path}' is a directory, expected a file name")
    _writable_folder(path.parent, flag, path)
    return path


def check_output_dir(path: Path, flag: str) -> Path:
    """``path`` is a folder or absent, and its parent exists (or can be created) and is writable."""
    if path.exists() and not path.is_dir():
        raise CLIError(f"{flag} '{path}' is a file, expected a folder")
    _writable_folder(path.parent, flag, path)
    return path


def _files(path: Path) -> Iterable[Path]:
    if path.is_dir():
        return [p for p in path.iterdir() if p.is_file()]
    return [path]


def _same(a: Path, b: Path) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)  # hard links
    except OSError:
        return False


def check_not_overwriting(outputs: Mapping[str, Iterable[Path]], inputs: Mapping[str, Path | None]) -> None:
    """No output path resolves to an input file (a folder input: any file in it, or the folder itself).

    Args:
        outputs: flag → the paths it writes (``--out`` writes the .bvh, .npz and .csv).
        inputs: flag → the input path (``None``: not given).
    """
    for in_flag, in_path in inputs.items():
        if in_path is None:
            continue
        targets = [in_path] + (list(_files(in_path)) if in_path.is_dir() else [])
        for out_flag, paths in outputs.items():
            for out in paths:
                for t in targets:
                    if _same(out, t):
                        shown = f"'{out}'" if t == in_path else f"'{out}' (a file of {in_flag} '{in_path}')"
                        raise CLIError(f"{out_flag} would overwrite the input {in_flag}: {shown}")


def check_fps(fps: float | None, flag: str = "--fps") -> None:
    """``fps`` within :data:`FPS_BOUNDS` (None passes)."""
    lo, hi = FPS_BOUNDS
    if fps is not None and not (lo <= fps <= hi):  # nan fails too
        raise CLIError(f"{flag} must be between {lo:g} and {hi:g} frames per second, got {fps:g}")


#: how far a given initial pose may lie from the codec's range (see :func:`check_initial_poses`)
INIT_HEADING_TOLERANCE = 2.0  # the heading pair's norm within [scale / 2, 2 scale]
INIT_ANGLE_TOLERANCE_DEG = 360.0  # every angle within one full turn of its training mean


def check_initial_poses(init, decoder, name: str = "--init") -> None:
    """Initial poses ``init [2, m]`` within the codec's range, else a ValueError naming ``name``, the frame and the
    entry.

    A pose vector is ``heading_scale·(cos θ, sin θ)``, the root tilt (a rotation vector's two components, degrees,
    at most 180 in magnitude) and unwrapped Euler angles (degrees). So:

    * the heading pair's norm must be within a factor :data:`INIT_HEADING_TOLERANCE` (2) of ``heading_scale``:
      an encoded pose (``PoseCodec.encode``) and every tracked state (the tracker keeps the pair on its circle,
      ``heading_radius``) have it to float rounding, a pair written to two digits or left unnormalised by a model
      without ``heading_radius`` (the regressed pair shrinks, paper §4) stays well inside the factor, and the pair
      must not be near 0 (θ = atan2 is undefined there);
    * every other entry within :data:`INIT_ANGLE_TOLERANCE_DEG` (360°) of its training mean (the codec's
      ``defaults``; 0 for the tilt): a human joint's unwrapped angle stays within half a turn of its mean, so one
      full turn accepts every pose of the training range also when written with another branch (θ ± 360°), and
      refuses what is no pose (1e30, or radians scaled as degrees a hundredfold).

    Args:
        init: [2, m] pose vectors of frames 0 and 1.
        decoder: the model's :class:`torchsil.runtime.pose.PoseDecoder` (its ``heading_scale``, and ``defaults`` at
            its ``channels``: the training means of x[4:]).
    """
    import numpy as np

    heading_scale = float(decoder.heading_scale)
    means = np.array([0.0, 0.0] + [decoder.defaults[j, c] for j, c in decoder.channels], dtype=np.float64)
    init = np.asarray(init, dtype=np.float64)
    if not np.isfinite(init).all():
        raise ValueError(f"{name} must hold finite pose vectors, got nan/inf")
    norms = np.hypot(init[:, 0], init[:, 1])
    lo, hi = heading_scale / INIT_HEADING_TOLERANCE, heading_scale * INIT_HEADING_TOLERANCE
    for t, r in enumerate(norms):
        if not lo <= r <= hi:
            raise ValueError(f"{name} frame {t}: the heading pair x[:2] = heading_scale * (cos, sin) must have a "
                             f"norm near heading_scale = {heading_scale:g} (within {lo:g} .. {hi:g}), got {r:g}")
    dev = np.abs(init[:, 2:] - means[None])
    if dev.size and dev.max() > INIT_ANGLE_TOLERANCE_DEG:
        t, k = np.unravel_index(int(np.argmax(dev)), dev.shape)
        raise ValueError(f"{name} frame {t}: x[{k + 2}] = {init[t, k + 2]:g} degrees is more than "
                         f"{INIT_ANGLE_TOLERANCE_DEG:g} from the training mean {means[k]:g}: not a pose of this "
                         f"model's codec (angles are degrees)")


def check_init_poses(init, backend, flag: str = "--init") -> None:
    """CLIError unless the poses of ``--init`` lie within the model's codec range (:func:`check_initial_poses`);
    ``backend``: the run's tracking backend (an ONNX export's decoder, or the torch model's codec)."""
    trk = backend.tracker
    decoder = trk.decoder if hasattr(trk, "decoder") else trk.codec.decoder()
    try:
        check_initial_poses(init, decoder, flag)
    except ValueError as err:
        raise CLIError(str(err)) from None


def check_device(name: str, flag: str = "--device") -> str:
    """A torch device name that exists here: ``cpu``, ``cuda``, ``cuda:N`` (N < the GPU count) or ``mps``."""
    import torch

    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise CLIError(f"{flag} '{name}' is not a torch device name (expected cpu, cuda, cuda:N or mps)") from None
    if dev.type == "cpu":
        return name
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise CLIError(f"{flag} '{name}': this torch has no CUDA device (torch {torch.__version__}); use cpu")
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise CLIError(f"{flag} '{name}': there are {n} CUDA device(s) here (cuda:0 .. cuda:{n - 1})")
        return name
    if dev.type == "mps":
        if not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
            raise CLIError(f"{flag} '{name}': MPS is not available here; use cpu")
        return name
    raise CLIError(f"{flag} '{name}': torchsil runs on cpu, cuda or mps, got device type '{dev.type}'")


def load_checked_model(path: Path, flag: str = "--model"):
    """``(payload, tracker)`` of a model file, every user error (missing, a folder, not a model) as a CLIError."""
    from torchsil.tracking.model_io import ModelFormatError, load_model, read_model_file

    check_input_file(path, flag, "model.pt file")
    try:
        payload = read_model_file(path)
        with warnings.catch_warnings(record=True) as caught:  # e.g. an older model's framing, measured now
            warnings.simplefilter("always")
            tracker = load_model(path)
        for w in caught:
            print(f"torchsil: warning: {w.message}", file=sys.stderr, flush=True)
    except ModelFormatError as err:
        raise CLIError(str(err)) from None
    except (KeyError, TypeError, ValueError, RuntimeError) as err:  # a payload of the right format, damaged inside
        raise CLIError(f"{flag} '{path}' is damaged or from another torchsil ({type(err).__name__}: {err})") from None
    return payload, tracker


def lock_outputs(outputs: Mapping[Path, str], held, *, writable: Iterable[Path] = ()) -> None:
    """Lock every output (``{path: its flag}``) until ``held`` (a :class:`contextlib.ExitStack`) closes
    (:func:`torchsil.runtime.atomic.output_lock`: a second run onto one is refused; the leftovers of killed runs
    beside them are cleaned), and create a file in each existing folder of ``writable`` (an existing read-only
    folder fails here, before any work)."""
    from torchsil.runtime.atomic import OutputBusy, check_writable, output_lock

    outputs = {Path(p): f for p, f in outputs.items()}
    try:
        held.enter_context(output_lock(list(outputs)))
    except OutputBusy as err:
        flag, path = next(((f, p) for p, f in outputs.items() if os.path.abspath(p) == os.path.abspath(err.path)),
                          next(iter(outputs.items()))[::-1])
        who = f" (pid {err.pid})" if err.pid is not None else ""
        raise CLIError(f"{flag} '{path}' is being written by another torchsil run{who}: wait for it to end or "
                       f"choose another {flag}") from None
    except OSError as err:
        flag, path = next(iter(outputs.items()))[::-1]
        raise CLIError(f"cannot lock {flag} '{path}' ({err.strerror or err})") from None
    for folder in writable:
        folder = Path(folder)
        flag = outputs.get(folder, "--out")
        try:
            if folder.is_dir():
                check_writable(folder)
        except OSError as err:
            raise CLIError(f"{flag} '{folder}' is not writable ({err.strerror or err})") from None

