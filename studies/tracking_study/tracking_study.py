"""Tracking study (issue 10): the joint tracker against simple peers and multiple-hypothesis trackers.

Run (bounded, one thread; the machine is shared):

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 timeout 3000 python studies/tracking_study/tracking_study.py \
        --model /work/runs/baseline/model.pt

Data: the training pipeline's default train / validation / test sets (torchsil.training.pipeline stages 1-4:
the same clips, fps, 8 training views, camera, 400 outline points; the renders come from the dataset cache).
The descriptors z come from ``--model``'s descriptor; without a model the descriptor is fitted here with the
pipeline's recipe (fit_descriptor, k = 100, seed 0) and the dynamics with fit_dynamics (λ by validation), and
the rows that need the trained joint regressor are left out. z is cached under ``--cache``.

Methods, each scored on the test sequence with the eq.-5 error and the heading RMS:

* ``joint tracker``: the model's Tracker from the true first two poses (re-initialisation on, as the pipeline's
  evaluation); ``observation-only``: its observation-only RVM;
* the peers of :mod:`torchsil.learning.peers` (fitted here on the same training pairs, validation = the val set);
* ``kNN-Viterbi``: :func:`torchsil.runtime.hypotheses.viterbi_second_order` over the P = 20 training examples
  nearest in z and their mirrors (:mod:`torchsil.mocap.mirror`), unary = KDE on those pairs, transition =
  Gaussian on the dynamics residual; σ_z², π_x and π_d are measured on the validation sequence along its oracle
  candidates, and one weight w on the transition term is picked on validation from ``W_GRID``;
* ``beam``: :func:`torchsil.runtime.hypotheses.beam_search` with the same scores, K = 10, lag 10, expanding each
  hypothesis by the candidates and (with a model) by the joint tracker's step;
* ``oracle``: per frame the candidate nearest the truth (a bound on any selection among the candidates).

``--loco`` adds a leave-one-clip-out over the default training set's walker clips (no new renders: the held clip's
8 views leave the training set and its 0° view is the test sequence; validation stays the default one; the
dynamics is refitted per fold; no joint-tracker rows, since the regressor would need the training pipeline).
"""
from __future__ import annotations

import argparse
import hashlib
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchsil.descriptors.descriptor import fit_descriptor
from torchsil.learning.dynamics import DEFAULT_LAMBDAS, fit_dynamics
from torchsil.learning.peers import fit_peers, temporal_median
from torchsil.mocap.mirror import mirror_map
from torchsil.mocap.pose import PoseCodec, angle_error, per_angle_error
from torchsil.mocap.sources import align_to_skeleton, load_motion
from torchsil.render.camera import Camera
from torchsil.render.dataset import SequenceSpec, build_silhouette_set
from torchsil.runtime.hypotheses import (beam_search, frame_candidates, kde_unary, nearest_examples,
                                         transition_costs, viterbi_second_order)
from torchsil.training.pipeline import DEFAULT_TEST, DEFAULT_TRAIN, DEFAULT_VAL

P_NEAREST = 20                       # training examples per frame offered as candidates
W_GRID = (0.03, 0.1, 0.3, 1.0, 3.0)  # weights of the transition term tried on validation
F32 = torch.float32


# ---------------------------------------------------------------------- data (pipeline stages 1-4)
def load_sets(train_specs, val_spec, test_spec, *, views=8, fps=30.0, image_size=128, n_points=400, progress=False):
    train_motions = [load_motion(s, fps=fps) for s in train_specs]
    first = train_motions[0].skeleton
    train_motions = [align_to_skeleton(m, first) for m in train_motions]
    val_motion = align_to_skeleton(load_motion(val_spec, fps=fps), first)
    test_motion = align_to_skeleton(load_motion(test_spec, fps=fps), first)
    codec = PoseCodec.from_motions(train_motions)
    camera = Camera(image_size=(image_size, image_size))
    az = [360.0 * i / views for i in range(views)]
    train = build_silhouette_set([SequenceSpec(m, a) for m in train_motions for a in az], codec, camera=camera,
                                 n_points=n_points, progress=progress, desc="render train")
    val = build_silhouette_set([SequenceSpec(val_motion, 0.0)], codec, camera=camera, n_points=n_points,
                               progress=progress, desc="render val")
    test = build_silhouette_set([SequenceSpec(test_motion, 0.0)], codec, camera=camera, n_points=n_points,
                                progress=progress, desc="render test")
    return codec, train, val, test


def describe(descriptor, s) -> Tensor:
    with torch.no_grad():
        return torch.cat([descriptor(s.points[i: i + 512], s.valid[i: i + 512])
                          for i in range(0, len(s), 512)]).to(F32)


def _key(*parts) -> str:
    return hashlib.sha1(repr(parts).encode()).hexdigest()[:16]


# ---------------------------------------------------------------------- scores calibrated on validation
def heading_rms(x_est: Tensor, x_true: Tensor) -> float:
    return float(per_angle_error(x_est, x_true)[0])


def frame_angle_errors(X: np.ndarray, x_true: np.ndarray) -> np.ndarray:
    """Mean over angles of the wrapped absolute difference, heading via atan2: [K, m] vs [m] → [K]."""
    def ang(x):
        return np.concatenate([np.degrees(np.arctan2(x[..., 1], x[..., 0]))[..., None], x[..., 2:]], -1)
    d = ang(X) - ang(x_true)[None]
    d = (d + 180.0) % 360.0 - 180.0
    return np.sqrt((d ** 2).mean(-1))


class Candidates:
    """Per-frame candidates (P nearest training examples in z + their mirrors) of one sequence."""

    def __init__(self, z: np.ndarray, z_train: np.ndarray, x_train: np.ndarray, mirror, p: int = P_NEAREST):
        d = torch.cdist(torch.from_numpy(z).double(), torch.from_numpy(z_train).double()).numpy()
        self.idx = nearest_examples(d, p)
        self.X, self.Z = [], []
        for t in range(len(z)):
            X, Z = frame_candidates(self.idx[t], x_train, z_train, mirror)
            self.X.append(X)
            self.Z.append(Z)
        self.z = z

    def oracle(self, x_true: np.ndarray) -> np.ndarray:
        return np.array([int(np.argmin(frame_angle_errors(X, x))) for X, x in zip(self.X, x_true)])


def calibrate(cands: Candidates, x_true: np.ndarray, predict) -> dict:
    """σ_z², π_x, π_d along the validation sequence's oracle candidates (module docstring)."""
    o = cands.oracle(x_true)
    xo = np.stack([X[k] for X, k in zip(cands.X, o)])
    zo = np.stack([Z[k] for Z, k in zip(cands.Z, o)])
    d = cands.z.shape[1]
    var_z = float(((cands.z - zo) ** 2).sum(1).mean() / d)
    prec_x = 1.0 / np.maximum(((x_true - xo) ** 2).mean(0), 1e-2)
    r = xo[2:] - predict(xo[1:-1], xo[:-2])
    prec_d = 1.0 / np.maximum((r ** 2).mean(0), 1e-2)
    return {"var_z": var_z, "prec_x": prec_x, "prec_d": prec_d}


def unary_table(cands: Candidates, cal: dict) -> list[np.ndarray]:
    return [kde_unary(cands.z[t], cands.X[t], cands.Z[t], cands.X[t], cal["var_z"], cal["prec_x"])
            for t in range(len(cands.X))]


def knn_viterbi(cands: Candidates, cal: dict, predict, w: float) -> np.ndarray:
    U = unary_table(cands, cal)
    prec = w * cal["prec_d"]
    path, _ = viterbi_second_order(U, lambda t: transition_costs(predict, cands.X[t - 2], cands.X[t - 1],
                                                                 cands.X[t], prec))
    return np.stack([X[k] for X, k in zip(cands.X, path)])


def beam_track(cands: Candidates, cal: dict, predict, w: float, step=None, init=None, beam=10, lag=10):
    prec = w * cal["prec_d"]
    res = beam_search(len(cands.X), lambda t: cands.X[t],
                      lambda t, x: kde_unary(cands.z[t], x, cands.Z[t], cands.X[t], cal["var_z"], cal["prec_x"]),
                      predict, prec, beam=beam, lag=lag, step=step, z=cands.z, init=init)
    return res


def numpy_dynamics(dyn):
    A = dyn.A.double().numpy()
    B = dyn.B.double().numpy()

    def predict(x1, x2):
        u = 2.0 * x1 - x2
        return u + u @ A.T + x1 @ B.T
    return predict


def numpy_step(tracker):
    """The torch tracker's batched step as a numpy function (the runtime's step contract)."""
    def step(x1, x2, z, empty):
        with torch.no_grad():
            x, a = tracker.step(torch.from_numpy(x1).to(F32), torch.from_numpy(x2).to(F32),
                                torch.from_numpy(z).to(F32), torch.from_numpy(empty))
        return x.double().numpy(), a.double().numpy()
    return step


# ---------------------------------------------------------------------- the study
def evaluate(rows, name, x_est, x_true, note=""):
    x_est = torch.as_tensor(np.asarray(x_est), dtype=torch.float64)
    x_true = torch.as_tensor(np.asarray(x_true), dtype=torch.float64)
    rows.append((name, angle_error(x_est, x_true), heading_rms(x_est, x_true), note))


def run_methods(z_train, x_train, z_val, x_val, z_test, x_test, codec, predict, *, tracker=None, seed=0,
                beam=True, log=print):
    """All rows for one (train, val, test) split. Arrays float32 torch in, rows out."""
    rows = []
    t0 = time.perf_counter()
    if tracker is not None:
        with torch.no_grad():
            joint = tracker.track_observations(z_test, init=x_test[:2], mode="single", reinit=True)
            obs = tracker.observe(z_test)[0]
        evaluate(rows, "joint tracker (current)", joint.x, x_test, f"{int(joint.reinitialised.sum())} re-inits")
        evaluate(rows, "observation-only RVM", obs, x_test)
    mean_pose = x_train.mean(0, keepdim=True).expand_as(x_test)
    evaluate(rows, "mean pose", mean_pose, x_test)
    peers, info = fit_peers(z_train, x_train, z_val, x_val, seed=seed)
    for n, p in peers.items():
        note = ""
        if n == "ridge":
            note = f"rho={info[n]['rho']:g}"
        if n == "mlp":
            note = f"best epoch {info[n]['best_epoch']}/{info[n]['epochs']}"
        evaluate(rows, f"peer: {n}", p.predict(z_test), x_test, note)
    log(f"  peers done ({time.perf_counter() - t0:.0f} s)")

    mirror = mirror_map(codec)
    zt, xt = z_train.double().numpy(), x_train.double().numpy()
    cv = Candidates(z_val.double().numpy(), zt, xt, mirror)
    cs = Candidates(z_test.double().numpy(), zt, xt, mirror)
    cal = calibrate(cv, x_val.double().numpy(), predict)
    xv = x_val.double()
    val_err = {}
    for w in W_GRID:
        val_err[w] = angle_error(torch.from_numpy(knn_viterbi(cv, cal, predict, w)), xv)
    w_best = min(val_err, key=val_err.get)
    log("  kNN-Viterbi validation error by w: " + ", ".join(f"{w:g}: {e:.2f}" for w, e in val_err.items()))
    evaluate(rows, "kNN-Viterbi (20 nearest + mirrors)", knn_viterbi(cs, cal, predict, w_best), x_test, f"w={w_best:g}")
    # the same without the mirrored branch (K = 20): what the mirror proposals add
    cs_nm = Candidates(z_test.double().numpy(), zt, xt, None)
    cv_nm = Candidates(z_val.double().numpy(), zt, xt, None)
    cal_nm = calibrate(cv_nm, x_val.double().numpy(), predict)
    evaluate(rows, "kNN-Viterbi (20 nearest, no mirrors)", knn_viterbi(cs_nm, cal_nm, predict, w_best), x_test,
             f"w={w_best:g}")
    log(f"  Viterbi done ({time.perf_counter() - t0:.0f} s)")
    v = knn_viterbi(cs, cal, predict, w_best)
    evaluate(rows, "kNN-Viterbi + 5-frame median", temporal_median(torch.from_numpy(v), 5), x_test)
    if beam:
        init = x_test[:2].double().numpy()
        for K, lag, given in ((10, 10, False), (100, 10, False), (10, 10, True), (100, 10, True), (100, 0, True)):
            res = beam_track(cs, cal, predict, w_best, beam=K, lag=lag, init=init if given else None)
            evaluate(rows, f"beam K={K} lag {lag}{', true init' if given else ''}", res.x, x_test, f"w={w_best:g}")
        if tracker is not None:
            for K in (10, 100):
                res = beam_track(cs, cal, predict, w_best, step=numpy_step(tracker), beam=K, init=init)
                n_step = int((res.source == -1).sum())
                evaluate(rows, f"beam K={K} lag 10 + tracker step, true init", res.x, x_test,
                         f"w={w_best:g}, {n_step} frames from the step")
        log(f"  beam done ({time.perf_counter() - t0:.0f} s)")
    xs = x_test.double().numpy()
    o = cs.oracle(xs)
    evaluate(rows, "oracle: best of 20 nearest + mirrors", np.stack([X[k] for X, k in zip(cs.X, o)]), x_test)
    o = cs_nm.oracle(xs)
    evaluate(rows, "oracle: best of 20 nearest", np.stack([X[k] for X, k in zip(cs_nm.X, o)]), x_test)
    return rows


def print_table(title, rows):
    print(f"\n{title}\n")
    print(f"| {'method':<40} | eq.-5 error (deg) | heading RMS (deg) | note |")
    print("|---|---|---|---|")
    for name, e, h, note in rows:
        print(f"| {name:<40} | {e:.2f} | {h:.1f} | {note} |")


def load_study_data(model, cache):
    """The default train / val / test sets, the model's Tracker (None without a model file) and z of every set
    (cached): ``(codec, train, val, test, tracker, zs)`` with zs = {"train", "val", "test", "centres", "config"}."""
    t0 = time.perf_counter()
    codec, train, val, test = load_sets(DEFAULT_TRAIN, DEFAULT_VAL, DEFAULT_TEST, progress=True)
    tracker = None
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    if model and Path(model).is_file():
        from torchsil.tracking.model_io import load_model
        tracker = load_model(model)
        descriptor = tracker.descriptor
        c = descriptor.soft_histogram.centres.detach().cpu().double().numpy()
        tag = _key("desc", hashlib.sha1(c.tobytes()).hexdigest(), sorted(descriptor.config.items()), len(train))
    else:
        print(f"no model at {model!r}: fitting the descriptor (pipeline recipe) and the dynamics here")
        tag = _key("own", len(train), DEFAULT_TRAIN)
        descriptor = None
    zfile = cache / f"study-z-{tag}.pt"
    own = cache / f"study-z-{_key('own', len(train), DEFAULT_TRAIN)}.pt"
    if descriptor is not None and not zfile.is_file() and own.is_file():  # the same recipe may give the same codebook
        o = torch.load(own)
        if o["centres"].shape == descriptor.soft_histogram.centres.shape and torch.equal(
                o["centres"].cpu(), descriptor.soft_histogram.centres.detach().cpu()) \
                and o["config"] == dict(descriptor.config):
            print("the model's descriptor equals the one fitted here: reusing its z")
            zfile = own
    if zfile.is_file():
        zs = torch.load(zfile)
        if descriptor is None:
            from torchsil.descriptors.descriptor import SilhouetteDescriptor
            descriptor = SilhouetteDescriptor(zs["centres"], **zs["config"])
    else:
        if descriptor is None:
            keep = ~train.empty
            descriptor, _ = fit_descriptor(train.points[keep], train.valid[keep], k=100, seed=0, progress=True)
        zs = {"train": describe(descriptor, train), "val": describe(descriptor, val),
              "test": describe(descriptor, test),
              "centres": descriptor.soft_histogram.centres, "config": dict(descriptor.config)}
        torch.save(zs, zfile)
    print(f"data + descriptors: {time.perf_counter() - t0:.0f} s (train {len(train)} frames, val {len(val)}, "
          f"test {len(test)})")
    return codec, train, val, test, tracker, zs


def default_study(args):
    t0 = time.perf_counter()
    codec, train, val, test, tracker, zs = load_study_data(args.model, args.cache)
    dynamics = tracker.dynamics if tracker is not None else None
    x_train, x_val, x_test = train.x.to(F32), val.x.to(F32), test.x.to(F32)
    if dynamics is None:
        dynamics, _ = fit_dynamics(train.split(x_train), lam=DEFAULT_LAMBDAS, validation=[x_val])
    predict = numpy_dynamics(dynamics)
    rows = run_methods(zs["train"], x_train, zs["val"], x_val, zs["test"], x_test, codec, predict, tracker=tracker,
                       seed=args.seed)
    print_table(f"default data: test {DEFAULT_TEST} ({len(test)} frames), val {DEFAULT_VAL}, "
                f"{'model ' + args.model if tracker is not None else 'no model (descriptor fitted here)'}", rows)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return codec, train, val, zs


HELD_OUT = ("walker/0walk_forward", "walker/turn_left0", "walker/turn_right0")


def loco_study(args, codec, train, val, zs):
    """Leave one training walker clip out: its 8 views leave the training set, its 0° view is the test sequence
    (validation stays the default one; the dynamics is refitted on the fold's training sequences; the descriptor
    codebook is the default one, fitted with the held clip among its data: unsupervised, a mild leak)."""
    names = [n.rsplit("@", 1)[0] for n in train.names]
    slices = train.sequence_slices()
    x_all, z_all = train.x.to(F32), zs["train"]
    x_val = val.x.to(F32)
    folds = {}
    for held in HELD_OUT:
        t0 = time.perf_counter()
        keep = torch.zeros(len(train), dtype=torch.bool)
        for n, sl in zip(names, slices):
            if n != held:
                keep[sl] = True
        test_sl = slices[train.names.index(f"{held}@0deg")]
        seqs = [x_all[sl] for n, sl in zip(names, slices) if n != held]
        dyn, _ = fit_dynamics(seqs, lam=DEFAULT_LAMBDAS, validation=[x_val])
        rows = run_methods(z_all[keep], x_all[keep], zs["val"], x_val, z_all[test_sl], x_all[test_sl], codec,
                           numpy_dynamics(dyn), beam=True, seed=args.seed, log=lambda s: None)
        folds[held] = rows
        print_table(f"leave out {held} (test: its 0° view, {test_sl.stop - test_sl.start} frames; train "
                    f"{int(keep.sum())} frames; {time.perf_counter() - t0:.0f} s)", rows)
    methods = [r[0] for r in next(iter(folds.values()))]
    mean = [(n, float(np.mean([dict((r[0], r[1]) for r in rs)[n] for rs in folds.values()])),
             float(np.mean([dict((r[0], r[2]) for r in rs)[n] for rs in folds.values()])), "mean over folds")
            for n in methods]
    print_table("leave-one-clip-out: mean over " + ", ".join(HELD_OUT), mean)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="/work/runs/baseline/model.pt", help="a trained model.pt (optional)")
    ap.add_argument("--cache", default=str(Path.home() / ".cache" / "torchsil"), help="where z is cached")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--loco", action="store_true", help="also run the leave-one-clip-out study")
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    codec, train, val, zs = default_study(args)
    if args.loco:
        loco_study(args, codec, train, val, zs)


if __name__ == "__main__":
    main()
