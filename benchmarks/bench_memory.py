"""Peak memory of `torchsil track` and `torchsil segment` against the video's length (the issue 27 target).

    OMP_NUM_THREADS=1 python benchmarks/bench_memory.py --model runs/default/model.pt           # 500 and 2,000 frames
    OMP_NUM_THREADS=1 python benchmarks/bench_memory.py --model runs/default/model.pt --quick   # 50 and 200 frames
    OMP_NUM_THREADS=1 PYTHONPATH=/path/to/other/checkout python benchmarks/bench_memory.py ...   # another version

Two synthetic 640 x 360 MJPG videos are written to a temporary folder: a static textured background (colour blotches,
a tiled floor, sensor noise) and a drawn figure (head, torso, swinging arms and legs, in flat clothing colours)
walking back and forth across it, so that the background segmenters find a person in every frame. Each command runs
as its own subprocess (`python -m torchsil`, the environment's PYTHONPATH: the version measured) and its peak
resident set is read from the kernel's accounting of that child alone (`os.wait4`: the `ru_maxrss` that
`getrusage(RUSAGE_CHILDREN)` reports, per child). Rows: peak RSS (MB) per command and length, with the long video's
row as a ratio to the short one's (target <= 1.2), and the wall time per frame.

Commands: `track --segmenter S` (BVH, npz, csv), the same with `--overlay`, and `segment --segmenter S`. The
segmenter is `median` by default (`--segmenter`); without `--model` only `segment` is measured.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

import harness

H, W, FPS = 360, 640, 25.0


def background(rng: np.random.Generator) -> np.ndarray:
    """Colour blotches, a tiled floor with grout lines and a few hard-edged boxes (uint8 BGR [H, W, 3])."""
    bg = cv2.resize(rng.uniform(70, 190, (9, 16, 3)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    bg += cv2.resize(rng.normal(0, 10, (H // 4, W // 4, 3)).astype(np.float32), (W, H))
    floor = slice(int(0.8 * H), H)
    bg[floor] = 0.6 * bg[floor] + 0.4 * np.array([150, 160, 170], np.float32)
    bg[floor, ::32] *= 0.6
    bg[int(0.8 * H)::12] *= 0.7
    for _ in range(5):
        x0, y0 = int(rng.integers(0, W - 80)), int(rng.integers(0, H // 2))
        bg[y0:y0 + int(rng.integers(20, 70)), x0:x0 + int(rng.integers(20, 70))] = rng.uniform(40, 220, 3)
    return np.clip(bg, 0, 255).astype(np.uint8)


def draw_walker(img: np.ndarray, t: int) -> None:
    """A figure about 60 % of the frame tall, walking across and back (period 200 frames), limbs swinging."""
    phase = (t % 200) / 100.0
    x = int(80 + (W - 160) * (phase if phase <= 1 else 2 - phase))
    swing = 0.5 * np.sin(2 * np.pi * t / 24)
    hip, shoulder, foot_y = (x, int(0.52 * H)), (x, int(0.3 * H)), int(0.78 * H)
    leg = foot_y - hip[1]
    cloth, skin, trousers = (70, 50, 165), (120, 150, 200), (90, 60, 40)
    cv2.circle(img, (x, int(0.22 * H)), int(0.045 * H), skin, -1, cv2.LINE_AA)
    cv2.line(img, shoulder, hip, cloth, int(0.08 * H), cv2.LINE_AA)
    for s in (swing, -swing):
        cv2.line(img, hip, (int(x + leg * np.sin(s)), int(hip[1] + leg * np.cos(s))), trousers, int(0.045 * H),
                 cv2.LINE_AA)
        arm = 0.8 * leg
        cv2.line(img, shoulder, (int(x - arm * np.sin(s)), int(shoulder[1] + arm * np.cos(s))), cloth,
                 int(0.03 * H), cv2.LINE_AA)


def write_video(path: Path, frames: int) -> None:
    rng = np.random.default_rng(0)
    bg = background(rng)
    noise = [rng.integers(-4, 5, (H, W, 3), dtype=np.int16) for _ in range(7)]  # a bank: cheap per-frame noise
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H))
    if not wr.isOpened():
        raise SystemExit("OpenCV cannot write MJPG .avi here")
    for t in range(frames):
        img = bg.copy()
        draw_walker(img, t)
        wr.write(np.clip(img + noise[t % 7], 0, 255).astype(np.uint8))
    wr.release()


def peak_rss(cmd: list[str], cwd: Path) -> tuple[float, float, int, str]:
    """Run ``cmd`` in ``cwd`` (not the checkout: ``python -m`` puts the working folder first on ``sys.path``, which
    would shadow PYTHONPATH); returns (peak RSS in MB of that child alone, wall seconds, exit status, stderr's
    tail)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=cwd)
    err = proc.stderr.read() if proc.stderr is not None else ""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return usage.ru_maxrss / 1024.0, time.perf_counter() - t0, proc.returncode, err.strip()[-300:]


def main(argv: list[str] | None = None) -> int:
    ap = harness.parser(__doc__, repeats=1, quick="videos of 50 and 200 frames instead of 500 and 2,000")
    ap.add_argument("--model", type=Path, help="model.pt for the track rows (without it: segment only)")
    ap.add_argument("--segmenter", default="median", choices=("median", "mog2", "learned"))
    ap.add_argument("--frames", type=int, nargs=2, default=(500, 2000), metavar=("SHORT", "LONG"))
    args = ap.parse_args(argv)
    sizes = (50, 200) if args.quick else tuple(args.frames)
    report = harness.Report("bench_memory", args)
    env_note = os.environ.get("PYTHONPATH", "") or "the installed torchsil"
    probe = subprocess.run([sys.executable, "-c", "import torchsil; print(torchsil.__file__)"], capture_output=True,
                           text=True, cwd=tempfile.gettempdir())
    env_note += f" ({probe.stdout.strip() or probe.stderr.strip()[-100:]})"
    report.note(f"torchsil from {env_note}; segmenter {args.segmenter}; {W}x{H} MJPG; one subprocess per row; "
                f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")
    py = [sys.executable, "-m", "torchsil"]
    with tempfile.TemporaryDirectory(prefix="bench_memory_") as tmp:
        d = Path(tmp)
        videos = {}
        for n in sizes:
            videos[n] = d / f"walk{n}.avi"
            _, secs = harness.timed(write_video, videos[n], n)
            report.note(f"wrote a {n}-frame video in {secs:.1f} s ({videos[n].stat().st_size / 1e6:.0f} MB)")
        commands = {}
        if args.model is not None:
            commands["track"] = lambda v, o: [*py, "track", "--model", str(args.model), "--video", str(v), "--out",
                                              str(o / "t.bvh"), "--segmenter", args.segmenter, "--quiet"]
            commands["track --overlay"] = lambda v, o: [*commands["track"](v, o), "--overlay", str(o / "ov.avi")]
        else:
            report.note("no --model: the track rows are skipped")
        commands["segment"] = lambda v, o: [*py, "segment", "--video", str(v), "--out", str(o / "masks"),
                                            "--segmenter", args.segmenter, "--quiet"]
        for name, make in commands.items():
            for n in sizes:
                rss, wall = [], []
                for r in range(args.repeats):
                    out = d / f"out_{name.replace(' ', '_')}_{n}_{r}"
                    out.mkdir()
                    mb, secs, rc, err = peak_rss(make(videos[n], out), cwd=d)
                    if rc != 0:
                        raise SystemExit(f"{name} on {n} frames failed (exit {rc}): {err}")
                    rss.append(mb)
                    wall.append(secs)
                base = None if n == sizes[0] else f"{sizes[0]} frames"
                report.add(f"{n} frames", max(rss), "MB peak RSS", baseline=base, group=name,
                           ms_per_frame=round(1e3 * min(wall) / n, 2), wall_s=round(min(wall), 1))
    report.note(f"target: the {sizes[1]}-frame row's ratio <= 1.2 (issue 27)")
    return report.finish()


if __name__ == "__main__":
    sys.exit(main())
