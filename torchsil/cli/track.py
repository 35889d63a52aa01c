"""``torchsil track``: a video (or masks) in, tracked 3D motion out (the paper's §5 real-video run).

    torchsil track --model runs/default/model.pt --video walk.mp4 --out walk.bvh --overlay walk_overlay.mp4
    torchsil track --model runs/default/model.pt --masks masks/ --out walk.bvh
    torchsil track --model runs/default/model.pt --frames shots/ --segmenter median --out walk.bvh
    torchsil track --onnx exports/default --video walk.mp4 --out walk.bvh        # no torch needed

Pipeline: read the video (or the images of ``--frames``, natural name order, one size) → the person segmenter
``--segmenter`` (:mod:`torchsil.runtime.segment`: ``learned``, the default where its models are installed, or
background subtraction ``median`` / ``mog2``; ``--background`` is a deprecated alias that still works and says so
on stderr) → silhouettes reframed as the training renders are framed →
:meth:`torchsil.tracking.tracker.Tracker.track` (or the ONNX runtime) →
decode → BVH on the model's skeleton. Next to ``--out X.bvh`` it writes ``X.npz`` (pose vectors, kernel activity,
flags, ``reprojection_iou``) and ``X.csv`` (one row per input frame). Every input frame gives one output frame:
frames without a silhouette coast on the dynamics and are flagged (``found = 0``, ``coasted = 1``).

The stages (:func:`_run`): check the flags and paths, open the model(s) as
:class:`~torchsil.runtime.backend.TrackBackend` s, read, segment and frame the input frame by frame with the model's
stored training framing (:mod:`torchsil.cli.track_input`, streamed: no frame is kept, only the framed silhouettes;
:class:`torchsil.runtime.framing.Framing`, measured once at training: tracking never renders to find it), track,
render the track back (reprojection), write the outputs (:mod:`torchsil.cli.track_output`), the overlay (a second
pass over the input, decoded again), and the summary; each timed by :class:`torchsil.runtime.stages.StageTimer`.

With ``--onnx DIR`` and no ``--model`` nothing imports torch (:class:`torchsil.runtime.backend.OnnxBackend`): the
poses decode with :class:`torchsil.runtime.PoseDecoder`, the BVH is written by :mod:`torchsil.runtime.bvh`, and the
training framing comes from meta.json (written there by ``torchsil export`` from the model). ``--overlay`` draws the
skeleton with torchsil's renderer and needs ``--model`` (and torch). With both ``--model`` and ``--onnx`` they must
come from the same model (same pose layout, angle names, descriptor and kernel counts).

Quality: each tracked pose is rendered with the training renderer and compared with the normalised silhouette
the tracker saw (:func:`torchsil.tracking.quality.reprojection_iou`): ``reprojection_iou`` per frame (NaN, an empty
CSV cell, where a frame coasted; all NaN with one note on stderr under ``--onnx`` alone, which has no renderer), on
the overlay's text line, and summarised at the end (median, 10th percentile, fraction below 0.5). A run that looks
lost (:mod:`torchsil.runtime.quality`) is refused (exit 2, one line, before tracking) when no frame has a person or
when at least 90 % of the frames with a mask have one covering >= 85 % of the frame (or a box spanning >= 98 % of
its width and height); it is warned about (one line each on stderr, even with --quiet; the outputs are written)
when at least 90 % of the frames with a silhouette have a total kernel activity below the model's
``activity_floor``, or when the median reprojection IoU is below 0.3 (the model's own rendered test sequence
reaches about 0.8).

The BVH's root stays at the origin and its heading is relative to the camera (azimuth 0): a silhouette carries
neither the global position nor the camera's direction.

Checked before any work: the inputs exist, are files (or folders) of the right kind and can be read; no output
(BVH, .npz, .csv, overlay) is an input file; the output folders exist or can be created and are writable;
--fps (and a video's own rate) in [1, 1000]; --init finite and of shape [2, m]; --device available. Then --out and
--overlay are locked for the rest of the run (:func:`torchsil.runtime.atomic.output_lock`: a second run onto them
is refused with exit status 2, naming the other run's pid). The outputs are one
:func:`~torchsil.runtime.atomic.output_set`: each is written to a temporary file and read back (the BVH parsed, the
.npz reopened, the CSV's rows counted, the overlay's frames counted by OpenCV), and all are renamed in together at
the end, or none is: an interrupted run, a full disk or a write error leaves the previous outputs as they were (a
write error is one line naming the output). User errors print one line ``torchsil track: error: ...`` and exit
with status 2.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import cv2
import numpy as np

from torchsil.cli._common import (CLIError, FPS_BOUNDS, check_device, check_fps, check_init_poses, check_input_dir,
                                  check_input_file, check_not_overwriting, check_output_file, load_checked_model,
                                  lock_outputs, require_torch, say)
from torchsil.cli.track_input import TrackInput, check_frames_folder, load_input
from torchsil.cli.track_output import OVERLAY_FOURCC, write_overlay, write_tables
from torchsil.runtime import quality as Q
from torchsil.runtime import segment as S
from torchsil.runtime.atomic import OutputError, OutputSet, check_bvh, check_video, output_set
from torchsil.runtime.backend import OnnxBackend, TrackBackend, TrackOutput, x_names
from torchsil.runtime.bvh import write_bvh
from torchsil.runtime.framing import Framing
from torchsil.runtime.stages import StageTimer
from torchsil.runtime.video import VideoError

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("track", help="track a video or a mask sequence; write BVH, .npz, .csv and an overlay",
                              description="Track a video (or a folder / .npz of masks) with a trained model or "
                                          "its ONNX export.")
    p.add_argument("--model", type=Path, help="model.pt written by torchsil train (optional with --onnx)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", type=Path, help="a video file from a static camera (any format OpenCV reads)")
    src.add_argument("--masks", type=Path, help="a folder of mask PNGs (name order) or an .npz with array 'masks'")
    src.add_argument("--frames", type=Path, help="a folder of images (.png .jpg ...; natural name order, as "
                                                 "'torchsil segment --frames'), all of one size")
    p.add_argument("--out", required=True, type=Path, help="output .bvh (the .npz and .csv go next to it)")
    p.add_argument("--onnx", type=Path, help="track with the exported ONNX graphs in this folder (onnxruntime)")
    p.add_argument("--overlay", type=Path, help="write an overlay video (.mp4 or .avi): frame, silhouette, skeleton")
    p.add_argument("--init", default="auto",
                   help="'auto' (paper §6: observation-only start, then forwards and backwards), or a .npy file "
                        "with the pose vectors [2, m] of frames 0 and 1")
    p.add_argument("--mode", choices=("auto", "offline", "online", "single"), default="auto",
                   help="offline: exact Viterbi over the K training examples nearest in z and their mirrors (the "
                        "whole video at once); online: fixed-lag beam of K hypotheses; single: the closed-loop "
                        "tracker; auto (default): offline when the model carries its training examples, else single")
    p.add_argument("--hypotheses", type=int, default=20,
                   help="K: offline, nearest training examples per frame; online, the beam width (default 20)")
    p.add_argument("--fps", type=float, help=f"frame rate, {FPS_BOUNDS[0]:g} to {FPS_BOUNDS[1]:g} "
                                             f"(default: the video's; 30 for masks)")
    p.add_argument("--max-frames", type=int, help="use only the first N frames")
    p.add_argument("--max-height", type=int, default=480,
                   help="downscale taller videos to this height before segmentation (default 480)")
    p.add_argument("--segmenter", choices=S.SEGMENTERS, default=None,
                   help=f"person segmenter for --video / --frames (default: {S.default_segmenter()}, i.e. "
                        f"'learned' where its models are installed; median / mog2: background subtraction, "
                        f"static camera only)")
    p.add_argument("--background", choices=("median", "mog2"), default=None,
                   help="deprecated alias of --segmenter median / mog2 (kept for old scripts; says so on stderr)")
    p.add_argument("--device", default="cpu", help="torch device of the --model tracker (cpu, cuda, cuda:N)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or stage messages")
    return p


@dataclass
class _Models:
    """The backends of one run: ``tracking`` tracks; ``torch`` (with --model) decodes, reprojects and draws."""

    tracking: TrackBackend
    torch: Any | None  # torchsil.tracking.backend.TorchBackend
    framing: Framing

    @property
    def decoding(self) -> TrackBackend:
        return self.torch if self.torch is not None else self.tracking


def run(args: argparse.Namespace) -> int:
    """Run ``track`` (see the module docstring); return the exit status."""
    try:
        with contextlib.ExitStack() as held:  # the outputs' lock, held until the command ends
            return _run(args, held)
    except VideoError as err:
        raise CLIError(str(err)) from None


def _run(args: argparse.Namespace, held: contextlib.ExitStack) -> int:
    quiet = bool(args.quiet)
    _check_arguments(args)
    segmenter = _segmenter_choice(args)
    _check_paths(args)
    _lock_outputs(args, held)
    models = _open_models(args, quiet)
    init = _load_init(args.init, models.tracking.pose_dim)
    if not isinstance(init, str):
        check_init_poses(init, models.tracking)  # within the codec's range, before the input is read
    clock = StageTimer()

    say(quiet, f"input {args.video or args.masks or args.frames}" + (f", segmenter {segmenter}" if args.masks is None
                                                                      else ""))
    with clock.stage("input"):  # read, segment and frame, streamed: no frame is kept (cli/track_input.py)
        inp = _read_input(args, segmenter, quiet, models.framing)
    T = len(inp)
    say(quiet, f"{T} frames at {inp.fps:g} fps, person found in {int(inp.found.sum())}")
    norm, transforms = inp.norm, inp.transforms
    say(quiet, "tracking" + (f" with ONNX graphs in {args.onnx}" if args.onnx else ""))
    with clock.stage("track"):
        track = _track(models.tracking, norm, init, args, inp)
    with clock.stage("reprojection"):
        iou = _reprojection_iou(models, track.x, norm)
    with _output_set(args) as outs:  # the BVH, .npz, .csv and overlay are renamed in together, or none is
        with clock.stage("write"):
            npz, csv_path = _write_outputs(args, models, inp, track, transforms, iou, outs)
        if args.overlay is not None:
            with clock.stage("overlay"):
                _write_overlay(args, models, inp, track, transforms, iou, quiet, outs)
    say(quiet, f"wrote {args.out}, {npz.name}, {csv_path.name} ({T} frames, started at frame {track.start_frame}, "
               f"{int(track.coasted.sum())} coasted, {int(track.reinitialised.sum())} re-initialised)")
    if args.overlay is not None:
        say(quiet, f"wrote {args.overlay}")
    _summarise(quiet, models, inp, track, iou, clock)
    return 0


def _check_arguments(args: argparse.Namespace) -> None:
    """The flags on their own, before any I/O."""
    if args.model is None and args.onnx is None:
        raise CLIError("one of --model and --onnx is required")
    if args.hypotheses < 1:
        raise CLIError(f"--hypotheses must be at least 1, got {args.hypotheses}")
    if args.out.suffix.lower() != ".bvh":
        raise CLIError(f"--out must name a .bvh file, got '{args.out}'")
    if args.max_frames is not None and args.max_frames < 1:
        raise CLIError(f"--max-frames must be at least 1, got {args.max_frames}")
    if args.max_height is not None and args.max_height < 8:
        raise CLIError(f"--max-height must be at least 8, got {args.max_height}")
    check_fps(args.fps)
    if args.overlay is not None and args.overlay.suffix.lower() not in OVERLAY_FOURCC:
        raise CLIError(f"--overlay '{args.overlay}' must end in one of {sorted(OVERLAY_FOURCC)}")
    if args.overlay is not None and args.model is None:
        raise CLIError("--overlay draws the skeleton with torchsil's renderer: it needs --model (and torch)")


def _check_paths(args: argparse.Namespace) -> None:
    """Inputs readable, outputs writable and distinct from the inputs, the video's own frame rate in bounds."""
    if args.model is not None:
        check_input_file(args.model, "--model", "model.pt file")
    if args.video is not None:
        check_input_file(args.video, "--video", "video file")
    elif args.frames is not None:
        check_input_dir(args.frames, "--frames", "folder of images")
        check_frames_folder(args.frames, args.max_frames)  # every image opens: a text file named .png fails here
    elif args.masks.is_dir():
        check_input_dir(args.masks, "--masks")
    else:
        check_input_file(args.masks, "--masks", "folder of PNGs or an .npz file")
    out = args.out
    init_path = None if args.init == "auto" else Path(args.init)
    outputs = {"--out": [out, out.with_suffix(".npz"), out.with_suffix(".csv")]}
    if args.overlay is not None:
        outputs["--overlay"] = [args.overlay]
    check_not_overwriting(outputs, {"--video": args.video, "--masks": args.masks, "--frames": args.frames,
                                    "--model": args.model, "--onnx": args.onnx, "--init": init_path})
    for flag, paths in outputs.items():
        for p in paths:
            check_output_file(p, flag)
    if args.video is not None and args.fps is None:
        video_fps = _probe_video_fps(args.video)
        if video_fps is not None and not FPS_BOUNDS[0] <= video_fps <= FPS_BOUNDS[1]:
            raise CLIError(f"--video '{args.video}' records {video_fps:g} fps, outside {FPS_BOUNDS[0]:g} .. "
                           f"{FPS_BOUNDS[1]:g}: give the real rate with --fps")


def _open_models(args: argparse.Namespace, quiet: bool) -> _Models:
    """The ONNX export (--onnx) and/or the torch model (--model), checked against each other, and the framing."""
    onnx = OnnxBackend(_open_onnx(args.onnx)) if args.onnx is not None else None
    torch_backend = None
    if args.model is not None:
        require_torch("--model")
        check_device(args.device)
        from torchsil.tracking.backend import TorchBackend
        from torchsil.tracking.model_io import training_camera

        say(quiet, f"model {args.model}")
        payload, tracker = load_checked_model(args.model)
        torch_backend = TorchBackend(tracker, training_camera(payload), device=args.device)
        if onnx is not None:
            _check_same_model(onnx.tracker, tracker, args.model, args.onnx)
    if onnx is not None and onnx.framing is None and torch_backend is None:
        raise CLIError(f"--onnx '{args.onnx}': meta.json has no 'framing' (written by 'torchsil export'; this "
                       f"folder comes from export_onnx alone): export again, or pass --model too")
    tracking = onnx if onnx is not None else torch_backend
    framing = tracking.framing if tracking.framing is not None else torch_backend.framing
    return _Models(tracking, torch_backend, framing)


def _read_input(args: argparse.Namespace, segmenter: str, quiet: bool, framing: Framing) -> TrackInput:
    """The frames read, segmented and framed, streamed (or the masks read and framed); the full-frame masks kept
    (packed) only for the overlay; refused when there is nothing to track."""
    try:
        inp = load_input(args.video, args.masks, framing=framing, frames=args.frames, fps=args.fps,
                         max_frames=args.max_frames, max_height=args.max_height, segmenter=segmenter,
                         keep_masks=args.overlay is not None, progress=not quiet)
    except S.SegmenterError as err:
        raise CLIError(f"--segmenter {segmenter}: {err}") from None
    T = len(inp)
    if T < 2:
        raise CLIError(f"'{inp.source}' has {T} frame; tracking needs at least 2 frames")
    check_fps(inp.fps, "the input's frame rate")
    _refuse_lost_masks(inp)
    return inp


def _track(backend: TrackBackend, norm: np.ndarray, init: str | np.ndarray, args: argparse.Namespace,
           inp: TrackInput) -> TrackOutput:
    """The backend's track of the framed silhouettes, one output frame per input frame."""
    try:
        track = backend.track(norm, init, mode=args.mode, hypotheses=args.hypotheses)
    except ValueError as err:  # e.g. no two consecutive frames with a usable silhouette
        raise CLIError(f"cannot track '{inp.source}': {err}") from None
    if track.x.shape[0] != norm.shape[0]:
        raise RuntimeError(f"the tracker returned {track.x.shape[0]} frames for {norm.shape[0]} input frames")
    return track


_IOU_NOTE = ("reprojection IoU needs torch's renderer (--model): written as NaN")


def _reprojection_iou(models: _Models, x: np.ndarray, norm: np.ndarray) -> np.ndarray:
    """Per-frame reprojection IoU of the track against the framed silhouettes; all NaN, with one note on stderr,
    without torch (``--onnx`` alone)."""
    if models.torch is None:
        warn(_IOU_NOTE)
        return np.full(x.shape[0], np.nan)
    return models.torch.reproject(x, norm)


def _output_files(args: argparse.Namespace) -> dict[Path, str]:
    """Every output of the run → the flag that names it."""
    files = {p: "--out" for p in (args.out, args.out.with_suffix(".npz"), args.out.with_suffix(".csv"))}
    if args.overlay is not None:
        files[args.overlay] = "--overlay"
    return files


def _lock_outputs(args: argparse.Namespace, held: contextlib.ExitStack) -> None:
    """Lock --out and --overlay for the rest of the command (:func:`torchsil.cli._common.lock_outputs`); a second
    run onto them is refused."""
    lock_outputs({args.out: "--out", **({args.overlay: "--overlay"} if args.overlay is not None else {})}, held)


@contextlib.contextmanager
def _output_set(args: argparse.Namespace) -> Iterator[OutputSet]:
    """The run's outputs as one :func:`~torchsil.runtime.atomic.output_set`; a write error (disk full, EACCES,
    EIO, a failed read-back) as one line naming the output."""
    files = _output_files(args)
    try:
        with output_set(list(files)) as outs:
            yield outs
    except OutputError as err:
        flag, path = next(((f, p) for p, f in files.items() if os.path.abspath(p) == str(err.path)),
                          ("--out", err.path))
        kept = "" if err.partial else "; the earlier outputs are unchanged"
        raise CLIError(f"cannot write {flag} '{path}': {err.reason}{kept}") from None
    except OSError as err:
        raise CLIError(f"cannot write the outputs of --out '{args.out}': {err.strerror or err}; the earlier "
                       f"outputs are unchanged") from None


def _write_outputs(args: argparse.Namespace, models: _Models, inp: TrackInput, track: TrackOutput,
                   transforms: np.ndarray, iou: np.ndarray, outs: OutputSet) -> tuple[Path, Path]:
    """The BVH (decoded by the torch model where there is one, else from the export's codec), .npz and .csv, into
    the output set's temporaries, each read back."""
    out: Path = args.out
    backend = models.decoding
    try:
        motion = backend.decode(track.x, fps=inp.fps, name=inp.source.stem)
    except ValueError as err:  # only the export's codec json can fail here
        raise CLIError(f"--onnx '{args.onnx}': meta.json 'codec': {err}") from None
    with outs.writing(out) as tmp:
        write_bvh(tmp, motion.hierarchy, motion.root_positions, motion.euler_deg, motion.frame_time, name=motion.name)
        check_bvh(tmp, frames=track.x.shape[0])
    return write_tables(out, x=track.x, activity=track.activity, found=inp.found, coasted=track.coasted,
                        reinitialised=track.reinitialised, start_frame=track.start_frame, fps=inp.fps,
                        names=x_names(backend.angle_names), transforms=transforms, reprojection_iou=iou, outs=outs)


def _write_overlay(args: argparse.Namespace, models: _Models, inp: TrackInput, track: TrackOutput,
                   transforms: np.ndarray, iou: np.ndarray, quiet: bool, outs: OutputSet) -> None:
    """The overlay video: the skeleton projected by the torch model, mapped back through each frame's framing;
    written to the output set's temporary and its frames counted back (OpenCV's writer fails silently)."""
    uv = models.torch.skeleton_uv(track.x, fps=inp.fps)
    with outs.writing(args.overlay) as tmp:
        write_overlay(tmp, inp, uv, transforms, models.torch.skeleton_edges(), track.coasted,
                      track.reinitialised, track.activity.sum(axis=1), progress=not quiet, reprojection_iou=iou)
        check_video(tmp, frames=track.x.shape[0])


def _summarise(quiet: bool, models: _Models, inp: TrackInput, track: TrackOutput, iou: np.ndarray,
               clock: StageTimer) -> None:
    """The IoU summary and stage times; the lost-run warnings (printed even with --quiet; the outputs are
    written either way)."""
    say(quiet, Q.format_iou_summary(Q.iou_summary(iou)) + f"; times: {clock}")
    for w in Q.check_track(inp.found, track.activity.sum(axis=1), iou, activity_floor=models.decoding.activity_floor):
        warn(f"{w}" + (f"; try another --segmenter than '{inp.segmenter}'" if inp.segmenter else
                       "; check the masks (255 = person)"))


def _load_init(spec: str, dim: int) -> str | np.ndarray:
    """``"auto"`` or the float64 array [2, dim] of a .npy file (finite), else CLIError naming --init."""
    if spec == "auto":
        return "auto"
    path = Path(spec)
    if path.is_dir() or not path.exists():
        raise CLIError(f"--init must be 'auto' or a .npy file of pose vectors [2, {dim}], got '{spec}'")
    check_input_file(path, "--init", ".npy file")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise CLIError(f"--init file '{path}' cannot be read as .npy: {err}") from None
    if not isinstance(arr, np.ndarray) or arr.shape != (2, dim) or not np.issubdtype(arr.dtype, np.floating):
        raise CLIError(f"--init file '{path}' must hold float pose vectors [2, {dim}], got "
                       f"{getattr(arr, 'dtype', type(arr).__name__)} {list(getattr(arr, 'shape', []))}")
    if not np.isfinite(arr).all():
        raise CLIError(f"--init file '{path}' must hold finite pose vectors [2, {dim}], got nan/inf")
    return arr.astype(np.float64)


def _open_onnx(folder: Path):
    """The :class:`~torchsil.runtime.OnnxTracker` of ``folder``; a missing, corrupt or mixed export as a CLIError."""
    check_input_dir(folder, "--onnx", "folder of exported ONNX graphs")
    from onnxruntime.capi.onnxruntime_pybind11_state import Fail, InvalidArgument, InvalidGraph, InvalidProtobuf

    from torchsil.runtime import OnnxTracker, RuntimeFormatError

    try:
        return OnnxTracker(folder)
    except (FileNotFoundError, RuntimeFormatError) as err:
        raise CLIError(f"--onnx '{folder}': {err}") from None
    except (Fail, InvalidArgument, InvalidGraph, InvalidProtobuf) as err:  # onnxruntime cannot load a graph
        msg = str(err).split("\n")[0][:300]
        raise CLIError(f"--onnx '{folder}': a graph file is not a loadable ONNX model ({msg})") from None
    except (KeyError, TypeError, ValueError) as err:  # meta.json of the right format with a missing/bad entry
        raise CLIError(f"--onnx '{folder}': meta.json is damaged ({type(err).__name__}: {err})") from None


def _check_same_model(trk, tracker, model: Path, onnx: Path) -> None:
    """The ONNX export and the model describe the same tracker (layout, names, sizes, codec means)."""
    meta = trk.meta
    mine = {"pose_dim": tracker.pose_dim, "obs_dim": tracker.regressor.obs_dim,
            "num_relevance": tracker.regressor.num_relevance, "angle_names": list(tracker.codec.angle_names)}
    for key, value in mine.items():
        if meta.get(key) != value:
            raise CLIError(f"--onnx '{onnx}' and --model '{model}' are not the same model ({key}: "
                           f"{_short(meta.get(key))} in meta.json, {_short(value)} in the model)")
    defaults = tracker.codec.defaults.detach().cpu().double().numpy()
    if not np.allclose(trk.decoder.defaults, defaults, rtol=1e-6, atol=1e-9):
        raise CLIError(f"--onnx '{onnx}' and --model '{model}' are not the same model (the codec's mean angles "
                       f"differ)")
    if trk.framing is not None and tracker.framing is not None and trk.framing != tracker.framing:
        raise CLIError(f"--onnx '{onnx}' and --model '{model}' are not the same model (training framing "
                       f"{trk.framing} in meta.json, {tracker.framing} in the model)")


def _short(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _probe_video_fps(path: Path) -> float | None:
    """The frame rate the container records (None if none), without decoding frames."""
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            return None
        fps = float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()
    return fps if np.isfinite(fps) and fps > 0 else None


def warn(msg: str) -> None:
    """One warning line on stderr (printed even with --quiet): ``torchsil track: warning: ...``."""
    print(f"torchsil track: warning: {msg}", file=sys.stderr, flush=True)


def _segmenter_choice(args: argparse.Namespace) -> str:
    """--segmenter, or the deprecated --background (with a note on stderr), or the default segmenter."""
    if args.masks is not None and (args.segmenter or args.background):
        flag = "--segmenter" if args.segmenter else "--background"
        raise CLIError(f"{flag} finds the person in --video or --frames; --masks are used as they are: drop {flag}")
    if args.background is not None:
        if args.segmenter is not None and args.segmenter != args.background:
            raise CLIError(f"--background {args.background} (deprecated) contradicts --segmenter {args.segmenter}: "
                           f"give --segmenter alone")
        warn(f"--background is deprecated and will be removed: use --segmenter {args.background}")
        return args.background
    return args.segmenter or S.default_segmenter()


def _refuse_lost_masks(inp: TrackInput) -> None:
    """CLIError when the masks cannot hold a person (:func:`torchsil.runtime.quality.check_masks`)."""
    # the input stage keeps, per frame, whether the mask covers the whole frame (Q.full_frame_masks), not the mask:
    # a [T, 1, 1] stand-in holding that flag is "full frame" exactly where the mask was, so the verdict is the same
    problem = Q.check_masks(inp.full_frame[:, None, None], inp.found)
    if problem is None:
        return
    if inp.segmenter is not None:
        others = [n for n in S.SEGMENTERS if n != inp.segmenter]
        hint = f"the '{inp.segmenter}' segmenter failed here: try --segmenter {' or '.join(others)}"
    else:
        hint = "the masks must be white (255) on the person only"
    raise CLIError(f"'{inp.source}': {problem}; {hint}")
