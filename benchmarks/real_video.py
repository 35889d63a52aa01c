"""Real video, right poses? The tracked joints on each clip against an independent 2D pose reference.

Protocol (issue 24). Each clip in ``../shared/data/video/`` is segmented by the learned segmenter and tracked by the
model in its default mode, as ``torchsil track`` does. The recovered joints are projected into the video through
the track's own normalisation (:mod:`torchsil.tracking.projection`: rendered, reframed as the reprojection IoU
reframes, mapped back through each frame's similarity) and compared, joint by joint, with the 2D landmarks of the
pose-landmarker model the package ships (MediaPipe Pose, run by the learned segmenter on every frame). The reference
is independent of the tracker, but not of the segmenter: the learned segmenter's mask comes from the same network
(where a clip has ground-truth masks, ``--truth-masks`` tracks those too).

Scored on the 12 limb joints (shoulders, elbows, wrists, hips, knees, ankles): the error of a frame is the mean
joint distance divided by the person's box height (the mask's), both plain and left/right-swap-invariant (the
smaller over swapping every left label with its right: a silhouette cannot tell them apart), and PCK@0.1 (the
fraction of joints within 0.1 box heights, swap-invariant). Frames count where the segmenter found the person and
the landmarker's presence is at least 0.5. Beside the tracker, with the same framing and projection:

- **mean pose**: the training mean pose held still, its best of 8 headings per clip (the baseline to beat);
- **peers**: kNN, kNN + 5-frame median and an MLP from the descriptor z of each frame, fitted on the model's own
  training examples (the hypothesis model's z and x; the MLP's early stopping on every 10th example held out);
  with ``--cnn``, the ``cnn`` peer (:mod:`torchsil.learning.cnn_peer`) on the framed silhouettes themselves,
  trained on the model's training renders (rendered again from its ``train_config``: the render cache makes that
  quick) for ``--cnn-epochs`` epochs, the best epoch on its validation renders; its error on the default test
  renders is reported beside.

The rendered test sequence (the model's test motion, rendered at 640 × 360 by a camera following the walker) is
scored the same way against its true joints, projected by the rendering camera: the figure the real clips are read
against. Per clip a contact sheet (``--sheets DIR``) shows frames with the reference (white), the tracked joints
(red) and the mean pose's (grey).

    python benchmarks/real_video.py --model runs/default/model.pt --sheets docs/real_video
    python benchmarks/real_video.py --model runs/default/model.pt --quick        # 1 clip, 40 frames
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import harness
import numpy as np
import torch

from torchsil.learning.peers import fit_peers
from torchsil.mocap.sources import load_motion
from torchsil.render.body import body_model, body_points
from torchsil.render.camera import Camera, project
from torchsil.render.framing import mean_pose
from torchsil.render.silhouettes import render_silhouettes
from torchsil.runtime import segment as S
from torchsil.runtime.video import load_masks, read_video
from torchsil.tracking.backend import TorchBackend
from torchsil.tracking.model_io import load_model, read_model_file, training_camera
from torchsil.tracking.keypoints import MEDIAPIPE_INDEX, box_heights, keypoint_errors, keypoint_indices
from torchsil.tracking.projection import framed_points, to_frame

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
VIDEOS = SHARED / "video"
PCK_AT = 0.1
MIN_PRESENCE = 0.5
HEADINGS = 8


@dataclass
class Clip:
    """One scored sequence: the framed silhouettes, the frames' transforms and the reference joints."""

    name: str
    masks: np.ndarray          # [T, H, W] bool full-frame silhouettes
    found: np.ndarray          # [T] bool
    reference: np.ndarray      # [T, 12, 2] frame pixels (NaN where unknown)
    frames: np.ndarray | None  # [T, H, W, 3] BGR for the contact sheet


# ------------------------------------------------------------------------------------------------- the scores
def summary(errors: dict[str, np.ndarray], ok: np.ndarray) -> dict[str, float]:
    """Means over the scored frames."""
    keep = ok & np.isfinite(errors["swap"])
    return {k: float(np.mean(v[keep])) if keep.any() else float("nan") for k, v in errors.items()} | \
        {"frames": int(keep.sum())}


# ------------------------------------------------------------------------------------------------- the inputs
def video_clip(path: Path, max_frames: int | None, max_height: int) -> Clip:
    """A real clip: learned-segmenter masks and the landmarker's 12 joints per frame (frame pixels)."""
    frames, _ = read_video(path, max_frames, max_height=max_height)
    seg = S.make_segmenter("learned")
    masks, refs = [], []
    for r in seg.stream(iter(frames)):
        masks.append(r.mask)
        lm = getattr(r, "landmarks", None)
        ok = lm is not None and r.presence >= MIN_PRESENCE and r.mask.any()
        refs.append(np.asarray(lm, np.float64)[list(MEDIAPIPE_INDEX)] if ok else np.full((12, 2), np.nan))
    masks = np.stack(masks)
    return Clip(path.stem, masks, masks.reshape(len(masks), -1).any(axis=1), np.stack(refs), frames)


def rendered_clip(tracker, test_spec: str, fps: float, max_frames: int | None) -> Clip:
    """The model's test motion rendered at 640 × 360 by a camera following the walker; its true 2D joints."""
    codec = tracker.codec
    motion = load_motion(test_spec, fps=fps)
    x = codec.encode(motion)
    if max_frames is not None:
        x = x[:max_frames]
    m = codec.decode(x.double(), camera_azimuth_deg=0.0)
    pts = body_points(m)
    body = body_model(m.skeleton)
    T = pts.shape[0]
    up = m.skeleton.up
    target = pts[:, 0].clone()
    target[:, 1 if up == "y" else 2] += 0.1 * m.skeleton.height()  # the camera a little above the hips
    camera = Camera(image_size=(360, 640), fill=0.6)
    az = torch.zeros(T, dtype=pts.dtype)
    masks = render_silhouettes(pts, body, az, camera=camera, up=up, height=m.skeleton.height(), target=target)
    uv, _ = project(pts, target, az, camera, up, m.skeleton.height())
    truth = uv.cpu().double().numpy()[:, keypoint_indices(m.skeleton)]
    masks = masks.cpu().numpy()
    return Clip("rendered test walk", masks, masks.reshape(T, -1).any(axis=1), truth, None)


def mask_clip(path: Path, name: str, reference: np.ndarray, frames: np.ndarray | None) -> Clip:
    """Ground-truth masks of a clip (a folder of PNGs or an .npz), scored against the clip's landmarks."""
    masks = load_masks(path)
    T = min(len(masks), len(reference))
    return Clip(name, masks[:T], masks[:T].reshape(T, -1).any(axis=1), reference[:T],
                None if frames is None else frames[:T])


# ------------------------------------------------------------------------------------------------- the models
class Scorer:
    """Everything scored through one framing and one projection."""

    def __init__(self, model: Path, quick: bool, cnn_epochs: int | None = None):
        self.tracker = load_model(model)
        payload = read_model_file(model)
        self.camera = training_camera(payload)
        self.backend = TorchBackend(self.tracker, self.camera)
        self.framing = self.tracker.framing
        self.kp = keypoint_indices(self.tracker.codec.skeleton)
        self.train_config = payload.get("train_config") or {}
        hyp = self.tracker.hypothesis_model
        z, x = hyp.z.double(), hyp.x.double()
        val = torch.zeros(len(z), dtype=torch.bool)
        val[::10] = True
        names = ("knn", "knn_median") if quick else ("knn", "knn_median", "mlp")
        self.peers, _ = fit_peers(z[~val], x[~val], z[val], x[val], names=names,
                                  mlp_max_epochs=30 if quick else 300)
        self.cnn = None
        if cnn_epochs is not None:
            self.cnn, self.cnn_info = self._fit_cnn(cnn_epochs)

    def _fit_cnn(self, epochs: int):
        """The cnn peer on the model's training renders; its eq.-5 error on the test renders."""
        from torchsil.learning.cnn_peer import fit_cnn_peer, flip_map
        from torchsil.mocap.pose import angle_error
        from torchsil.training.config import TrainConfig
        from torchsil.training.data import load_data, render_sets

        cfg = TrainConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in self.train_config.items()})
        data = load_data(cfg, progress=False)
        renders = render_sets(cfg, data, progress=False)
        tr, va, te = renders.train, renders.val, renders.test
        cnn, info = fit_cnn_peer(tr.masks, tr.x.float(), va.masks, va.x.float(), epochs=epochs,
                                 mirror=flip_map(self.tracker.codec), seed=cfg.seed)
        info["test_error_deg"] = angle_error(cnn.predict(te.masks), te.x.to(cnn.x_mean))
        print(f"[real_video] cnn peer: {info['epochs']} epochs in {info['seconds']} s, validation "
              f"{info['val_error_deg']:.2f} deg, default test {info['test_error_deg']:.2f} deg", flush=True)
        return cnn, info

    def joints(self, x: torch.Tensor, transforms: np.ndarray) -> np.ndarray:
        """The 12 joints of poses ``x`` in frame pixels, through the track's normalisation."""
        pts = framed_points(self.tracker, x.double(), self.framing, self.camera)[:, self.kp]
        return to_frame(pts, transforms)

    def mean_pose_joints(self, transforms: np.ndarray, heading_deg: float) -> np.ndarray:
        x = mean_pose(self.tracker.codec).clone()
        r, norm = math.radians(heading_deg), float(torch.hypot(x[0, 0], x[0, 1]))
        x[0, 0], x[0, 1] = norm * math.cos(r), norm * math.sin(r)
        one = framed_points(self.tracker, x, self.framing, self.camera)[:, self.kp]  # [1, 12, 2]
        return to_frame(np.repeat(one, len(transforms), axis=0), transforms)

    def score(self, clip: Clip, report: harness.Report) -> dict:
        norm = self.framing.normalise(clip.masks, clip.found)
        transforms = self.framing.transforms(clip.masks, clip.found)
        track = self.backend.track(norm, "auto", mode="auto", hypotheses=20)
        iou = self.backend.reproject(track.x, norm)
        box_h = box_heights(clip.masks)
        ok = clip.found & np.isfinite(clip.reference).all(axis=(1, 2))
        rows: dict[str, dict] = {}
        preds = {"tracker": self.joints(torch.as_tensor(track.x), transforms)}
        best = None
        for k in range(HEADINGS):
            p = self.mean_pose_joints(transforms, 360.0 * k / HEADINGS)
            s = summary(keypoint_errors(p, clip.reference, box_h, PCK_AT), ok)
            if best is None or s["swap"] < best[1]["swap"]:
                best = (p, s)
        preds["mean pose"] = best[0]
        z, _ = self.tracker.describe(norm)
        for name, peer in self.peers.items():
            preds[name] = self.joints(peer.predict(z.double()), transforms)
        if self.cnn is not None:
            preds["cnn"] = self.joints(self.cnn.predict(torch.as_tensor(norm)), transforms)
        for name, p in preds.items():
            rows[name] = summary(keypoint_errors(p, clip.reference, box_h, PCK_AT), ok)
        group = f"{clip.name}: swap-invariant 2D error / box height ({rows['tracker']['frames']} frames)"
        for name, r in rows.items():
            report.add(name, r["swap"], "box heights", group=group, baseline=None if name == "mean pose" else
                       "mean pose", plain=round(r["plain"], 4), pck=round(r["pck"], 3))
        ious = iou[np.isfinite(iou)]
        report.add("reprojection IoU (median)", float(np.median(ious)) if ious.size else float("nan"), "IoU",
                   group=group)
        return {"rows": rows, "preds": preds, "iou": iou, "ok": ok}


# ------------------------------------------------------------------------------------------------- the picture
def contact_sheet(clip: Clip, preds: dict[str, np.ndarray], ok: np.ndarray, path: Path, n: int = 6) -> None:
    """``n`` evenly spaced scored frames: reference joints white, tracked red, mean pose grey (a JPEG: photos)."""
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return
    pick = idx[np.linspace(0, idx.size - 1, min(n, idx.size)).round().astype(int)]
    tiles = []
    for t in pick:
        img = (clip.frames[t].copy() if clip.frames is not None else
               np.where(clip.masks[t][..., None], 120, 30).astype(np.uint8).repeat(3, axis=2))
        for pts, colour in ((preds["mean pose"][t], (150, 150, 150)), (clip.reference[t], (255, 255, 255)),
                            (preds["tracker"][t], (0, 0, 255))):
            for u, v in pts:
                if np.isfinite(u) and np.isfinite(v):
                    c = (int(round(u - 0.5)), int(round(v - 0.5)))
                    cv2.circle(img, c, 5, (0, 0, 0), -1, cv2.LINE_AA)
                    cv2.circle(img, c, 4, colour, -1, cv2.LINE_AA)
        cv2.putText(img, f"{clip.name} {t}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1,
                    cv2.LINE_AA)
        tiles.append(cv2.resize(img, (320, int(round(320 * img.shape[0] / img.shape[1])))))
    h = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    rows = [np.concatenate(tiles[i:i + 3], axis=1) for i in range(0, len(tiles), 3)]
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0))) for r in rows]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate(rows, axis=0), [cv2.IMWRITE_JPEG_QUALITY, 85])


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=1, quick="the first clip, 40 frames, no MLP")
    ap.add_argument("--model", type=Path, default=Path("runs/default/model.pt"), help="model.pt to track with")
    ap.add_argument("--clips", nargs="*", type=Path, help="videos to score (default: every clip in shared/data/video)")
    ap.add_argument("--truth-masks", nargs="*", default=[], metavar="CLIP=MASKS",
                    help="ground-truth masks of a clip (a folder of PNGs or an .npz), tracked beside its segmenter")
    ap.add_argument("--max-frames", type=int, help="use only the first N frames of each clip")
    ap.add_argument("--max-height", type=int, default=480, help="downscale taller videos (as torchsil track)")
    ap.add_argument("--sheets", type=Path, help="write a contact sheet per clip into this folder")
    ap.add_argument("--cnn", action="store_true", help="also the cnn peer on the framed silhouettes")
    ap.add_argument("--cnn-epochs", type=int, default=10, help="the cnn peer's training epochs (default 10)")
    args = ap.parse_args(argv)
    harness.set_threads(args.threads[0])
    clips = args.clips if args.clips else sorted(VIDEOS.glob("*.avi")) if VIDEOS.is_dir() else []
    max_frames = 40 if args.quick else args.max_frames
    if args.quick:
        clips = clips[:1]
    report = harness.Report("real_video", args)
    if not clips:
        report.note(f"no clip given and none found at {VIDEOS}: only the rendered test sequence is scored")
    scorer = Scorer(args.model, args.quick, (1 if args.quick else args.cnn_epochs) if args.cnn else None)
    if scorer.cnn is not None:
        report.add("cnn peer", scorer.cnn_info["test_error_deg"], "deg", group="the cnn peer on the default test "
                   "renders (eq. 5)", epochs=scorer.cnn_info["epochs"], seconds=scorer.cnn_info["seconds"],
                   val_error_deg=round(scorer.cnn_info["val_error_deg"], 3))
    truth = dict(spec.split("=", 1) for spec in args.truth_masks)
    cfg = scorer.train_config
    sequences = [rendered_clip(scorer.tracker, cfg.get("test", "walker/turn_left1:x7"), float(cfg.get("fps", 30.0)),
                               max_frames)]
    for path in clips:
        clip = video_clip(path, max_frames, args.max_height)
        sequences.append(clip)
        if path.stem in truth:
            sequences.append(mask_clip(Path(truth[path.stem]), f"{path.stem} (true masks)", clip.reference,
                                       clip.frames))
    for clip in sequences:
        print(f"[real_video] {clip.name}: {len(clip.masks)} frames", flush=True)
        res = scorer.score(clip, report)
        if args.sheets is not None:
            contact_sheet(clip, res["preds"], res["ok"], args.sheets / f"{clip.name.replace(' ', '_')}.jpg")
    report.note("error: mean over the 12 limb joints of the distance to the reference / the mask's box height, the "
                "smaller of plain and left/right-swapped per frame; plain and PCK@0.1 in the columns; ratio: / the "
                "mean pose's (best of 8 headings per clip)")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
