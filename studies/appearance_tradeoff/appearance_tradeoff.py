"""Synthetic test error against the real/synthetic descriptor gap, for a few training-set appearance mixes.

Each mix is one reduced ``torchsil train`` run (4 views, 400 candidate centres, one value per grid: the defaults'
chosen beta_x_scale 0.1, heading_weight 10, beta_z_scale 30, nu 6e4, C = 0, no closed-loop rounds; the
observation-only RVM at beta_z_scale 10, nu 3e3) with ``--real-masks``; from each report.json it takes the joint
tracker's test error (eq. 5, degrees) and ``domain_gap``: the real set's median nearest-training-z distance
over the synthetic test's (the gap), and the kernel activity on real masks. Mixes:

* ``plain``: capsule bodies only (``--appearance-copies 0``, the default before issue 15);
* ``plain+clothed``: plus 1 copy of the body in everyday clothes (``--appearance-copies 1 --appearance-kind
  clothed``, today's default); ``plain+2clothed``: 2 such copies (clothing ease 0.010 and 0.020);
* ``plain+varied``: plus 1 copy with sampled body shapes and outfits (``--appearance-kind sampled``);
* ``plain+varied+augment``: the same, the copy augmented with ``REAL_MASKS`` (``--augment real_masks``);
* ``plain+2varied+augment``: 2 such copies (optional: slow).

Besides the joint tracker's error it reads the shipped default's (offline multiple hypotheses, automatic
start: ``test.tracking_modes.offline``).

Real masks: the green-screen clip chroma-keyed as domain_gap.py does it, written once to an .npz
(``--masks``; full-frame, the pipeline frames them). Run from the repository root (each run is bounded by
``--timeout``; about 10-25 min per mix on the shared 2-core machine, the mixes with copies twice the plain one):

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python studies/appearance_tradeoff/appearance_tradeoff.py \
        --runs /tmp/gap_tradeoff
    # plot runs that already exist (e.g. started by hand with the same flags, one folder per mix):
    python studies/appearance_tradeoff/appearance_tradeoff.py --runs /tmp/gap_tradeoff --plot-only
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REDUCED = ["--views", "4", "--max-centres", "400", "--beta-x-scales", "0.1", "--heading-weights", "10",
           "--beta-z-scales", "30", "--nus", "6e4", "--dampings", "0", "--closed-loop-rounds", "0",
           "--obs-beta-z-scales", "10", "--obs-nus", "3e3"]
#: mix name -> (run folder, extra ``torchsil train`` flags)
MIXES = {
    "plain": ("plain", ["--appearance-copies", "0"]),
    "plain+clothed": ("clothed1", ["--appearance-copies", "1", "--appearance-kind", "clothed"]),
    "plain+2clothed": ("clothed2", ["--appearance-copies", "2", "--appearance-kind", "clothed"]),
    "plain+varied": ("varied1", ["--appearance-copies", "1", "--appearance-kind", "sampled"]),
    "plain+varied+augment": ("varied1aug", ["--appearance-copies", "1", "--appearance-kind", "sampled",
                                            "--augment", "real_masks"]),
    "plain+2varied+augment": ("varied2aug", ["--appearance-copies", "2", "--appearance-kind", "sampled",
                                             "--augment", "real_masks"]),
}


def write_masks(path: Path) -> None:
    """The chroma-keyed green-screen clip (full frame, found frames only) as an .npz with 'masks'."""
    from domain_gap import chroma_key, find_video  # the study's own module (this folder is first on sys.path)

    from torchsil.runtime.video import read_video

    frames, _ = read_video(find_video(), max_height=360)
    raw, found = chroma_key(frames)
    np.savez_compressed(path, masks=raw[found])
    print(f"wrote {path}: {int(found.sum())}/{len(found)} frames keyed")


def run_mix(name: str, runs: Path, masks: Path, timeout: float) -> None:
    folder, extra = MIXES[name]
    out = runs / folder
    cmd = [sys.executable, "-m", "torchsil", "train", *REDUCED, "--real-masks", str(masks), "--out", str(out), *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    print(f"[{name}] {' '.join(cmd)}", flush=True)
    with open(runs / f"{folder}.log", "w") as log:
        try:
            subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, timeout=timeout, check=True)
        except subprocess.TimeoutExpired:
            print(f"[{name}] timed out after {timeout:.0f} s (see {runs / (folder + '.log')})")
        except subprocess.CalledProcessError as err:
            print(f"[{name}] failed with exit status {err.returncode} (see {runs / (folder + '.log')})")


def read_rows(runs: Path) -> list[dict]:
    rows = []
    for name, (folder, _) in MIXES.items():
        p = runs / folder / "report.json"
        if not p.is_file():
            continue
        r = json.loads(p.read_text())
        gap = r["domain_gap"]
        real_name, real = next(iter(gap["real"].items()))
        syn = gap["synthetic_test"]
        rows.append(dict(mix=name, real=real_name, test_error=r["test"]["error_deg"]["joint"],
                         offline_error=r["test"]["tracking_modes"]["offline"]["error_deg"],
                         obs_error=r["test"]["error_deg"]["observation_only"], syn_nn=syn["nn_distance"],
                         real_nn=real["nn_distance"], ratio=real["ratio"], train_frames=gap["training_frames"],
                         n_relevance=r["n_relevance"], syn_act=syn["joint_activity"], real_act=real["joint_activity"],
                         syn_obs_act=syn["observation_activity"], real_obs_act=real["observation_activity"]))
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    ratio = [r["ratio"] for r in rows]
    a.plot(ratio, [r["test_error"] for r in rows], "o", label="single-hypothesis joint tracker")
    a.plot(ratio, [r["offline_error"] for r in rows], "s", label="offline multiple hypotheses (the default)")
    a.legend(fontsize=8)
    for r in rows:
        a.annotate(r["mix"], (r["ratio"], r["test_error"]), textcoords="offset points", xytext=(4, 6), fontsize=8)
    a.set_xlabel("real / synthetic median nearest-training-z distance (the gap)")
    a.set_ylabel("synthetic test error (eq. 5, degrees)")
    a.set_title("accuracy against the domain gap")
    a.grid(alpha=0.3)
    x = np.arange(len(rows))
    w = 0.2
    b.bar(x - 1.5 * w, [r["syn_nn"] for r in rows], w, label="nn distance, synthetic test")
    b.bar(x - 0.5 * w, [r["real_nn"] for r in rows], w, label="nn distance, real")
    b2 = b.twinx()
    b2.bar(x + 0.5 * w, [r["real_act"] / r["syn_act"] for r in rows], w, color="C2",
           label="joint activity real/synthetic")
    b2.bar(x + 1.5 * w, [r["real_obs_act"] / r["syn_obs_act"] for r in rows], w, color="C3",
           label="obs-only activity real/synthetic")
    b.set_ylim(0, 1.7 * max(max(r["syn_nn"], r["real_nn"]) for r in rows))
    b2.set_ylim(0, 1.7 * max(max(r["real_act"] / r["syn_act"], r["real_obs_act"] / r["syn_obs_act"]) for r in rows))
    b.set_xticks(x, [r["mix"] for r in rows], fontsize=8, rotation=10)
    b.set_ylabel("median nearest-training-z distance")
    b2.set_ylabel("median total kernel activity, real / synthetic")
    h1, l1 = b.get_legend_handles_labels()
    h2, l2 = b2.get_legend_handles_labels()
    b.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper center", ncol=2)
    b.set_title(f"distances and activity (real: {rows[0]['real']})")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("/tmp/gap_tradeoff"), help="one folder per mix inside")
    ap.add_argument("--masks", type=Path, default=Path("/tmp/gap_greenscreen_raw.npz"),
                    help="real masks .npz (written from the green-screen clip if missing)")
    ap.add_argument("--mixes", nargs="+", default=["plain", "plain+clothed", "plain+varied"],
                    choices=list(MIXES))
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per run")
    ap.add_argument("--plot-only", action="store_true", help="only read the runs' report.json files and plot")
    ap.add_argument("--out", type=Path, default=Path("docs/appearance_tradeoff.png"))
    args = ap.parse_args()
    args.runs.mkdir(parents=True, exist_ok=True)
    if not args.plot_only:
        if not args.masks.is_file():
            write_masks(args.masks)
        for name in args.mixes:
            run_mix(name, args.runs, args.masks, args.timeout)
    rows = read_rows(args.runs)
    if not rows:
        raise SystemExit(f"no report.json under {args.runs}/<mix folder>; run without --plot-only first")
    print(f"{'mix':24s} {'frames':>6s} {'offline':>7s} {'test err':>8s} {'obs err':>8s} {'syn nn':>7s} "
          f"{'real nn':>7s} {'gap':>5s} {'act r/s':>7s} {'obs act r/s':>11s} {'RVs':>4s}")
    for r in rows:
        print(f"{r['mix']:24s} {r['train_frames']:6d} {r['offline_error']:7.2f} {r['test_error']:8.2f} "
              f"{r['obs_error']:8.2f} {r['syn_nn']:7.4f} {r['real_nn']:7.4f} {r['ratio']:5.2f} "
              f"{r['real_act'] / r['syn_act']:7.3f} {r['real_obs_act'] / r['syn_obs_act']:11.3f} "
              f"{r['n_relevance']!s:>4s}")
    plot(rows, args.out)


if __name__ == "__main__":
    main()
