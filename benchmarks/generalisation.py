"""Generalisation study (issue 10): the whole training pipeline on folds it was not tuned on, every row beside the
peers it must beat.

    python benchmarks/generalisation.py --suite loco --out /work/runs/loco
    python benchmarks/generalisation.py --suite bvh --out /work/runs/bvh
    python benchmarks/generalisation.py --suite loco --full   # the default CV grids
    python benchmarks/generalisation.py --suite bvh --views 24 --folds GAMES CMU
    python benchmarks/generalisation.py --quick               # smoke run: the first fold on the tests' tiny config

Suites:

* ``loco``: leave one DeepMimic walker clip out. The test is the clip left out; the validation is
  ``walker/turn_right1`` (``walker/turn_left1`` when turn_right1 is the one left out); the training set is the
  humanoid walk and run plus every other walker clip (the default repeats). The fold that leaves
  ``walker/turn_left1`` out is the default configuration.
* ``bvh``: own-data checks on the real captures in ``../shared/data/mocap`` (other skeletons, frame rates and
  conventions; skipped with a message where that folder is absent). The captures are straight-line walks and runs,
  so the validation and test walks are made to turn with the ``:turnD`` spec suffix (``Motion.turned``): e.g.
  training on a GAMES-105 walk, run and idle, validating on the walk turning at −60°/s and testing on the run
  turning at 90°/s (every heading, both turn directions seen only through the mirror). The test motions share
  poses with the training ones (there are too few captures per skeleton to hold a motion out), so these check
  skeletons, conventions and heading, not pose generalisation. The last fold repeats the CMU one from Z-up copies
  of its files (:func:`write_zup_copy`, written under ``--out``), which must give the same figures.

Per fold, :func:`torchsil.training.pipeline.train` runs with the default config except the motions; without
``--full`` the joint regressor's grids are fixed at the default run's chosen values (β_x 0.1, heading ×30, β_z 30,
ν 6·10⁴, C 0; observation-only β_z 3, ν by its own validation rule over the default ν grid: a fixed ν prunes a
small training set far harder than the default one, since ν is in absolute squared degrees) and there are no
closed-loop refits, to keep a fold to minutes:
this changes the single-hypothesis "joint" row only (the default mode, offline, does not use the regressor's
output). Each row: the tracker as shipped (its default mode, automatic start), the single-hypothesis joint tracker
(true initial poses), observation-only, every peer, and the tracker over the best peer (the baseline of the ratio,
fitted in the same fold). Writes ``results.json`` and ``results.md`` to ``--out`` after every fold.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import harness
import torch
from tqdm.auto import tqdm

from torchsil.mocap.bvh import load_bvh, save_bvh
from torchsil.mocap.motion import Motion
from torchsil.training.config import TrainConfig
from torchsil.training.pipeline import train

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "mocap"
WALKERS = {"walker/0walk_forward": 4, "walker/turn_left0": 12, "walker/turn_right0": 12, "walker/turn_left1": 7,
           "walker/turn_right1": 7}
HUMANOID = ("humanoid3d_walk:x4", "humanoid3d_run:x6")
FAST = dict(beta_x_scales=(0.1,), heading_weights=(30.0,), beta_z_scales=(30.0,), nus=(6e4,), dampings=(0.0,),
            obs_beta_z_scales=(3.0,), closed_loop_rounds=0, autoinit_stride=20)
#: ``--quick``: the tests' tiny configuration (2 views, a small descriptor and basis, plain renders), a smoke run
QUICK = dict(FAST, views=2, n_points=100, codebook_k=24, max_centres=200, nus=(3e4,), obs_nus=(3e3,),
             autoinit_stride=40, appearance_copies=0, view_sweep=0.0)


def loco_folds() -> list[dict]:
    folds = []
    for held, rep in WALKERS.items():
        val = "walker/turn_left1" if held == "walker/turn_right1" else "walker/turn_right1"
        train = HUMANOID + tuple(f"{c}:x{r}" for c, r in WALKERS.items() if c not in (held, val))
        folds.append({"name": f"leave out {held.split('/')[1]}", "train": train, "val": f"{val}:x{WALKERS[val]}",
                      "test": f"{held}:x{rep}"})
    return folds


#: Y-up → Z-up: world x → x, y → z, z → −y (90° about x); a channel about x, y, z becomes one about x, z, −y
_Y_TO_Z = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))
_CHANNEL_TO_Z = {"X": ("X", 1.0), "Y": ("Z", 1.0), "Z": ("Y", -1.0)}


def write_zup_copy(src: Path, dst: Path) -> Path:
    """``src`` (a Y-up BVH) rewritten as a genuine Z-up capture of the same motion: offsets, end sites and root
    positions turned by 90° about x, every rotation channel renamed to the world axis it now turns about (its
    angle negated where that axis is −y). Every joint lands at R·p (R = :data:`_Y_TO_Z`), and each channel keeps
    its value up to sign, so the pose error (eq. 5, on the channels) is the one the Y-up file gives."""
    m = load_bvh(src)
    sk = m.skeleton
    if sk.up != "y":
        raise ValueError(f"{src} is not a Y-up capture (its up axis is {sk.up!r})")
    R = torch.tensor(_Y_TO_Z, dtype=torch.float64)
    euler = m.euler_deg.clone()
    orders = []
    for j, order in enumerate(sk.rotation_orders):
        orders.append("".join(_CHANNEL_TO_Z[c][0] for c in order))
        for i, c in enumerate(order):
            euler[:, j, i] = _CHANNEL_TO_Z[c][1] * m.euler_deg[:, j, i]
    zup = replace(sk, offsets=sk.offsets @ R.T, end_sites={k: R @ v for k, v in sk.end_sites.items()},
                  rotation_orders=tuple(orders), up="z")
    return save_bvh(Motion(zup, m.root_positions @ R.T, euler, m.frame_time, name=m.name), dst)


def bvh_folds(out: Path) -> list[dict]:
    if not SHARED.is_dir():
        print(f"skipping the bvh suite: no {SHARED} (the shared real-capture folder is absent)")
        return []
    g, c = (lambda n: str(SHARED / f"games105_{n}.bvh")), (lambda n: str(SHARED / f"cmu_{n}.bvh"))
    zdir = out / "zup"
    zdir.mkdir(parents=True, exist_ok=True)
    cz = lambda n: str(write_zup_copy(SHARED / f"cmu_{n}.bvh", zdir / f"cmu_{n}.bvh"))  # noqa: E731
    return [
        {"name": "GAMES-105 (20 joints, 100/60 fps, metres): test run turning", "train": (g("walk_forward"),
         g("run_forward"), g("idle")), "val": g("walk_forward") + ":turn-60", "test": g("run_forward") + ":turn90"},
        {"name": "GAMES-105: test walk turning", "train": (g("walk_forward"), g("run_forward"), g("idle")),
         "val": g("run_forward") + ":turn-60", "test": g("walk_forward") + ":turn120"},
        {"name": "CMU (31 joints, 120 fps, T-pose frame): test walk turning", "train": (
            c("walk_trial_unidentified"), c("141_16_wave_hello")), "val": c("141_16_wave_hello") + ":turn-45",
         "test": c("walk_trial_unidentified") + ":turn90"},
        # the same fold from Z-up copies of the files, seen from the same physical cameras (az 0 of a y-up world
        # is az 270 of the z-up one): it must give the Y-up fold's figures (a held-out capture may be Z-up)
        {"name": "CMU as Z-up files (channels renamed): test walk turning", "train": (
            cz("walk_trial_unidentified"), cz("141_16_wave_hello")), "val": cz("141_16_wave_hello") + ":turn-45",
         "test": cz("walk_trial_unidentified") + ":turn90", "config": {"val_azimuth_deg": 270.0}},
    ]


def row(name: str, report: dict, seconds: float) -> dict:
    t = report["test"]
    e, peers = t["error_deg"], t["error_deg"].get("peers", {})
    best = min(peers, key=peers.get)
    trk = t["tracker"]
    return {"fold": name, "test": report["data"]["test"], "frames": report["data"]["sizes"]["test_frames"],
            "tracker_mode": trk["mode"], "tracker": trk["error_deg"], "tracker_heading_rms": trk["heading_rms_deg"],
            "joint_single": e["joint"], "observation_only": e["observation_only"],
            "peers": peers, "best_peer": best, "tracker_over_best_peer": round(trk["error_deg"] / peers[best], 3),
            "beats_all": trk["error_deg"] < min(e["observation_only"], *peers.values()),
            "autoinit_success": report["autoinit"]["success_rate"], "shipped": report["selection"]["shipped"],
            "mode_verdict": report["selection"]["mode_verdict"], "seconds": round(seconds)}


def markdown(rows: list[dict]) -> str:
    peers = list(rows[0]["peers"]) if rows else []
    head = ("| fold | tracker (mode) | heading RMS | joint, single | obs-only | " + " | ".join(peers)
            + " | tracker / best peer | beats all | auto-init ≤ 1° |")
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        out.append(f"| {r['fold']} | **{r['tracker']:.2f}** ({r['tracker_mode']}) | {r['tracker_heading_rms']:.1f} | "
                   f"{r['joint_single']:.2f} | {r['observation_only']:.2f} | "
                   + " | ".join(f"{r['peers'][p]:.2f}" for p in peers)
                   + f" | {r['tracker_over_best_peer']:.2f}× | {'yes' if r['beats_all'] else 'NO'} | "
                   f"{r['autoinit_success']:.0%} |")
    if rows:
        n = len(rows)
        mean = lambda k: sum(r[k] for r in rows) / n  # noqa: E731
        out.append(f"| mean of {n} | **{mean('tracker'):.2f}** | {mean('tracker_heading_rms'):.1f} | "
                   f"{mean('joint_single'):.2f} | {mean('observation_only'):.2f} | "
                   + " | ".join(f"{sum(r['peers'][p] for r in rows) / n:.2f}" for p in peers)
                   + f" | {mean('tracker_over_best_peer'):.2f}× | {sum(r['beats_all'] for r in rows)}/{n} | "
                   f"{mean('autoinit_success'):.0%} |")
    return "\n".join(out)


def quick_fold(fold: dict) -> dict:
    """A fold with every clip's repeat count cut to 2 (``--quick``)."""
    def short(spec: str) -> str:
        head, sep, tail = spec.rpartition(":x")
        return f"{head}:x2" if sep and tail.isdigit() else spec
    return dict(fold, train=tuple(short(s) for s in fold["train"]), val=short(fold["val"]), test=short(fold["test"]))


def main(argv=None) -> int:
    p = harness.parser(__doc__, repeats=1, quick="the first fold only, every clip at 2 repeats, the tests' tiny "
                       "training config (2 views, small descriptor and basis): a smoke run")
    p.add_argument("--suite", choices=["loco", "bvh"], default="loco")
    p.add_argument("--out", default="runs/generalisation")
    p.add_argument("--full", action="store_true", help="the default CV grids and closed-loop refits in every fold")
    p.add_argument("--folds", nargs="*", default=None, help="run only the folds whose name contains one of these")
    p.add_argument("--views", type=int, default=None,
                   help="training views in every fold (default: the pipeline's, 8); e.g. 24 renders every heading of "
                        "the straight BVH motions, so that every test pose is among the examples")
    args = p.parse_args(argv)
    if args.views is not None and args.views < 1:
        p.error(f"--views must be >= 1, got {args.views}")
    harness.set_threads(args.threads[0])
    report = harness.Report("generalisation", args)
    out = Path(args.out)
    folds = loco_folds() if args.suite == "loco" else bvh_folds(out)
    if args.folds:
        folds = [f for f in folds if any(s in f["name"] for s in args.folds)]
    if args.quick:
        folds = [quick_fold(f) for f in folds[:1]]
    settings = QUICK if args.quick else {} if args.full else FAST
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, fold in enumerate(tqdm(folds, desc=f"{args.suite} folds")):
        cfg = TrainConfig(train=tuple(fold["train"]), val=fold["val"], test=fold["test"], out=str(out / f"fold{i}"),
                          **settings, **fold.get("config", {}),
                          **({} if args.views is None else {"views": args.views}))
        (_, rep), seconds = harness.timed(train, cfg, progress=False)
        r = row(fold["name"], rep, seconds)
        rows.append(r)
        tqdm.write(f"{fold['name']}: tracker {r['tracker']:.2f} deg ({r['tracker_mode']}), best peer "
                   f"{r['best_peer']} {r['peers'][r['best_peer']]:.2f}, obs-only {r['observation_only']:.2f}, "
                   f"{r['seconds']} s")
        best = f"best peer ({r['best_peer']})"
        report.add(best, r["peers"][r["best_peer"]], "° (eq. 5)", group=fold["name"])
        report.add(f"tracker ({r['tracker_mode']}, auto start)", r["tracker"], "° (eq. 5)", group=fold["name"],
                   baseline=best, heading_rms=r["tracker_heading_rms"], beats_all=r["beats_all"])
        report.add("joint, single hypothesis", r["joint_single"], "° (eq. 5)", group=fold["name"], baseline=best)
        report.add("observation only", r["observation_only"], "° (eq. 5)", group=fold["name"], baseline=best)
        (out / "results.json").write_text(json.dumps({"suite": args.suite, "full": args.full, "rows": rows}, indent=1))
        (out / "results.md").write_text(markdown(rows) + "\n")
    print(markdown(rows))
    report.data["rows"] = rows
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
