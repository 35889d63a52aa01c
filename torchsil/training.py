"""The whole training and evaluation pipeline behind ``train.py`` (METHOD.md §1-7).

Stages, each timed and each with a progress bar:

1. load the train / validation / test motions (resampled to one fps; looping clips repeated);
2. choose the pose channels (:class:`PoseCodec`) on the training motions;
3. render silhouettes: every training frame from ``views`` camera azimuths, validation and test from one camera;
4. fit the descriptor's codebook on training shape contexts; describe every silhouette (z);
5. fit the dynamics (λ by validation);
6. fit the observation-only RVM (β_z, ν by validation);
7. fit the joint regressor: training pairs from the dynamics and tangent-weighted jitter, hyperparameters by
   closed-loop tracking error on the validation sequence, then rounds on the states the tracker itself visits
   (METHOD.md §8, closed-loop drift);
8. evaluate on the test sequence against the dynamics-only, observation-only and mean-pose baselines, and
   measure automatic initialisation over start frames;
9. save ``model.pt``, ``report.json`` and the plots.
"""
from __future__ import annotations

import json
import math
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import torch
from torch import Tensor
from tqdm.auto import tqdm

from . import __version__
from ._checks import check_param
from .camera import Camera
from .data_sources import load_motion
from .dataset import SequenceSpec, SilhouetteSet, build_silhouette_set
from .descriptor import fit_descriptor
from .dynamics import Dynamics, fit_dynamics
from .model_io import save_model
from .pose import PoseCodec, angle_error, per_angle_error
from .regressor import SparseKernelRegressor
from .regressor_fit import fit_regressor, kernel_widths_from_data, make_training_pairs
from .tracker import Tracker, TrackerConfig

__all__ = ["TrainConfig", "train", "DEFAULT_TRAIN", "DEFAULT_VAL", "DEFAULT_TEST"]

#: training clips (pybullet's DeepMimic data): straight walks, a run and turning walks both ways
DEFAULT_TRAIN = ("humanoid3d_walk:x4", "humanoid3d_run:x6", "walker/0walk_forward:x4",
                 "walker/turn_left0:x12", "walker/turn_right0:x4")
#: validation: a turning walk from the training distribution (a different clip), ~1 full turn
DEFAULT_VAL = "walker/turn_right1:x7"
#: test: a different turning walk, ~1.1 turns relative to the camera (the paper's spiral walk)
DEFAULT_TEST = "walker/turn_left1:x7"


@dataclass
class TrainConfig:
    """Everything that determines a trained model (saved inside model.pt)."""

    train: Sequence[str] = DEFAULT_TRAIN   # motion specs (BVH / DeepMimic paths or clip names, ':xN' repeats)
    val: str = DEFAULT_VAL                 # validation sequence (hyperparameters are chosen on it)
    test: str = DEFAULT_TEST               # test sequence (reported only)
    fps: float = 30.0                      # every motion is resampled to this rate
    views: int = 8                         # camera azimuths rendered per training frame, evenly spaced
    val_azimuth_deg: float = 0.0           # camera azimuth of the validation and test renders
    image_size: int = 128                  # rendered silhouettes are image_size x image_size
    n_points: int = 400                    # outline points per silhouette (paper: 400-500)
    codebook_k: int = 100                  # shape-context centres (paper: 100)
    dynamics_lams: Sequence[float] = (1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)  # λ grid for the dynamics (eq. 2)
    beta_x_scales: Sequence[float] = (0.25, 1.0, 4.0)   # multipliers of the nearest-neighbour β_x
    beta_z_scales: Sequence[float] = (0.25, 1.0, 4.0)   # multipliers of the nearest-neighbour β_z
    nus: Sequence[float] = (0.1, 1.0, 10.0)             # bridge sparsity weights ν
    dampings: Sequence[str | float] = ("learned", 1.0, 0.98, 0.9)  # C: learned, or s·I
    n_jitter: int = 2                      # artificial x̂ samples per training state (METHOD.md §4)
    jitter_scale: float = 1.0              # their spread, × local scatter
    tangent_scale: float = 2.0             # extra spread along the trajectory tangent
    closed_loop_rounds: int = 1            # refits on the tracker's own states on the training sequences
    max_centres: int = 2000                # candidate basis functions offered to the bridge (subsampled)
    autoinit_stride: int = 10              # start frames tried when measuring automatic initialisation
    sweep_damping: bool = False            # also sweep s in [0, 1] on the test set (paper fig. 3)
    seed: int = 0
    device: str = "cpu"
    out: str = "runs/default"

    def validate(self) -> None:
        if not self.train:
            raise ValueError("'train' must name at least one motion, got none")
        check_param("fps", self.fps, low=1.0)
        check_param("views", self.views, kind=int, low=1)
        check_param("image_size", self.image_size, kind=int, low=32)
        check_param("n_points", self.n_points, kind=int, low=16)
        check_param("codebook_k", self.codebook_k, kind=int, low=2)
        check_param("n_jitter", self.n_jitter, kind=int, low=0)
        check_param("closed_loop_rounds", self.closed_loop_rounds, kind=int, low=0)
        check_param("max_centres", self.max_centres, kind=int, low=10)
        check_param("autoinit_stride", self.autoinit_stride, kind=int, low=1)
        for s in self.dampings:
            if s != "learned":
                check_param("dampings", s, kind=(int, float), low=0.0, high=1.0)


class _Timer:
    def __init__(self):
        self.times: dict[str, float] = {}
        self._t0 = time.perf_counter()

    def stage(self, name: str):
        timer = self

        class _Stage:
            def __enter__(self):
                self.t = time.perf_counter()
                tqdm.write(f"[torchsil] {name} ...")

            def __exit__(self, *exc):
                timer.times[name] = round(time.perf_counter() - self.t, 3)

        return _Stage()

    def total(self) -> float:
        return round(time.perf_counter() - self._t0, 3)


def _dynamics_rollout(dyn: Dynamics, x: Tensor) -> Tensor:
    """Dynamics only from the first two true poses (paper fig. 5a)."""
    out = x.clone()
    if x.shape[0] > 2:
        out[2:] = dyn.rollout(x[0], x[1], x.shape[0] - 2)
    return out


def _closed_loop_x_hat(tracker: Tracker, z: Tensor, x_true: Tensor) -> Tensor:
    """Track a training sequence from its true first two poses; return the dynamics predictions it made."""
    res = tracker.track_observations(z, init=x_true[:2], reinit=False)
    xs = res.x
    x_hat = x_true.clone()
    x_hat[2:] = tracker.dynamics(xs[1:-1], xs[:-2])
    return x_hat


def train(config: TrainConfig | None = None, *, progress: bool = True) -> tuple[Tracker, dict]:
    """Train and evaluate a tracker; write model.pt, report.json and plots to ``config.out``.

    Returns:
        the tracker and the report (the content of report.json).
    """
    cfg = config or TrainConfig()
    cfg.validate()
    torch.manual_seed(cfg.seed)
    dev = torch.device(cfg.device)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    timer = _Timer()
    f32 = torch.float32

    # 1-2. motions and pose channels ------------------------------------------------------------
    with timer.stage("load motions"):
        train_motions = [load_motion(s, fps=cfg.fps) for s in tqdm(cfg.train, desc="load", disable=not progress)]
        val_motion = load_motion(cfg.val, fps=cfg.fps)
        test_motion = load_motion(cfg.test, fps=cfg.fps)
        codec = PoseCodec.from_motions(train_motions)
        for name, m in (("val", val_motion), ("test", test_motion)):
            if m.skeleton.joint_names != codec.skeleton.joint_names:
                raise ValueError(f"the {name} motion '{m.name}' is on another skeleton than the training motions")

    # 3. silhouettes ---------------------------------------------------------------------------
    camera = Camera(image_size=(cfg.image_size, cfg.image_size))
    views = [cfg.val_azimuth_deg + 360.0 * i / cfg.views for i in range(cfg.views)]
    with timer.stage("render silhouettes"):
        train_set = build_silhouette_set([SequenceSpec(m, az) for m in train_motions for az in views], codec,
                                         camera=camera, n_points=cfg.n_points, progress=progress, desc="render train")
        val_set = build_silhouette_set([SequenceSpec(val_motion, cfg.val_azimuth_deg)], codec, camera=camera,
                                       n_points=cfg.n_points, progress=progress, desc="render val")
        test_set = build_silhouette_set([SequenceSpec(test_motion, cfg.val_azimuth_deg)], codec, camera=camera,
                                        n_points=cfg.n_points, progress=progress, desc="render test")

    # 4. descriptor ----------------------------------------------------------------------------
    with timer.stage("fit descriptor"):
        keep = ~train_set.empty
        descriptor, desc_info = fit_descriptor(train_set.points[keep].to(dev), train_set.valid[keep].to(dev),
                                               k=cfg.codebook_k, seed=cfg.seed, progress=progress)
        descriptor = descriptor.to(dev)

    def describe(s: SilhouetteSet) -> Tensor:
        zs = [descriptor(s.points[i: i + 512].to(dev), s.valid[i: i + 512].to(dev)) for i in range(0, len(s), 512)]
        return torch.cat(zs).to(f32)

    with timer.stage("describe silhouettes"):
        z_train, z_val, z_test = describe(train_set), describe(val_set), describe(test_set)
    x_train = train_set.x.to(dev, f32)
    x_val, x_test = val_set.x.to(dev, f32), test_set.x.to(dev, f32)
    xs_train, zs_train = train_set.split(x_train), train_set.split(z_train)

    # 5. dynamics ------------------------------------------------------------------------------
    with timer.stage("fit dynamics"):
        dynamics, dyn_info = fit_dynamics(xs_train, lam=list(cfg.dynamics_lams), validation=[x_val])
        dynamics = dynamics.to(dev)

    # 6. observation-only regressor -------------------------------------------------------------
    beta_x0, beta_z0 = kernel_widths_from_data(x_train, z_train)
    cv_rows: list[dict] = []

    def val_error(x_est: Tensor) -> float:
        return angle_error(x_est, x_val)

    with timer.stage("fit observation-only RVM"):
        best_obs = None
        for bz in tqdm(cfg.beta_z_scales, desc="cv obs-only", disable=not progress):
            for nu in cfg.nus:
                reg, info = fit_regressor(x_train.new_zeros(x_train.shape), z_train, x_train, beta_x=0.0,
                                          beta_z=beta_z0 * bz, nu=nu, C=0.0, observation_only=True,
                                          centres=cfg.max_centres, seed=cfg.seed)
                reg = reg.to(dev)
                err = val_error(reg(x_val.new_zeros(x_val.shape), z_val)[0])
                cv_rows.append({"model": "observation_only", "beta_z_scale": bz, "nu": nu,
                                "n_relevance": reg.num_relevance, "val_error_deg": round(err, 4)})
                if best_obs is None or err < best_obs[0]:
                    best_obs = (err, reg, {"beta_z_scale": bz, "nu": nu, "n_relevance": reg.num_relevance,
                                           "n_candidates": info["n_candidates"]})
        obs_regressor = best_obs[1]

    # 7. joint regressor -----------------------------------------------------------------------
    tracker_cfg = TrackerConfig(n_points=cfg.n_points)

    def make_tracker(reg: SparseKernelRegressor) -> Tracker:
        return Tracker(descriptor, dynamics, reg, obs_regressor, codec=codec, config=tracker_cfg)

    def fit_joint(params: dict, extra: list[Tensor] | None, centres: int):
        xh, zz, xx = make_training_pairs(xs_train, zs_train, dynamics, n_jitter=cfg.n_jitter,
                                         jitter_scale=cfg.jitter_scale, tangent_scale=cfg.tangent_scale,
                                         seed=cfg.seed, extra_x_hat=extra)
        reg, info = fit_regressor(xh, zz, xx, beta_x=beta_x0 * params["beta_x_scale"],
                                  beta_z=beta_z0 * params["beta_z_scale"], nu=params["nu"], C=params["C"],
                                  centres=centres, seed=cfg.seed)
        return reg.to(dev), info

    def closed_loop_val(reg: SparseKernelRegressor) -> float:
        res = make_tracker(reg).track_observations(z_val, init=x_val[:2], reinit=False)
        return val_error(res.x)

    with timer.stage("fit joint regressor (cross-validation)"):
        params = {"beta_x_scale": 1.0, "beta_z_scale": best_obs[2]["beta_z_scale"], "nu": best_obs[2]["nu"],
                  "C": cfg.dampings[0]}
        best = None
        sweeps = [("beta_z_scale", cfg.beta_z_scales), ("beta_x_scale", cfg.beta_x_scales), ("nu", cfg.nus),
                  ("C", cfg.dampings)]
        seen: dict = {}
        bar = tqdm(total=sum(len(v) for _, v in sweeps), desc="cv joint", disable=not progress)
        for key, values in sweeps:  # coordinate-wise search, each axis around the best so far
            for v in values:
                trial = dict(params, **{key: v})
                sig = json.dumps(trial, sort_keys=True, default=str)
                if sig not in seen:
                    reg, info = fit_joint(trial, None, cfg.max_centres)
                    err = closed_loop_val(reg)
                    seen[sig] = (err, reg, info)
                    cv_rows.append({"model": "joint", **{k: str(x) if k == "C" else x for k, x in trial.items()},
                                    "n_relevance": reg.num_relevance, "val_error_deg": round(err, 4)})
                err = seen[sig][0]
                if best is None or err < best[0]:
                    best = (err, dict(trial))
                bar.update(1)
            params = dict(best[1])
        bar.close()
        chosen = dict(best[1])
        regressor, reg_info = seen[json.dumps(chosen, sort_keys=True, default=str)][1:]

    with timer.stage("closed-loop refits"):
        loop_rows = [{"round": 0, "val_error_deg": round(best[0], 4), "n_relevance": regressor.num_relevance}]
        for r in range(cfg.closed_loop_rounds):
            tracker = make_tracker(regressor)
            extra = [_closed_loop_x_hat(tracker, z, x) for z, x in zip(zs_train, xs_train)]
            cand, cand_info = fit_joint(chosen, extra, cfg.max_centres)
            err = closed_loop_val(cand)
            loop_rows.append({"round": r + 1, "val_error_deg": round(err, 4), "n_relevance": cand.num_relevance})
            if err < loop_rows[0]["val_error_deg"] and err <= min(row["val_error_deg"] for row in loop_rows):
                regressor, reg_info = cand, cand_info
        # track-loss floor: well below the activity the tracker sees on its own validation track
        act = make_tracker(regressor).track_observations(z_val, init=x_val[:2], reinit=False).total_activity
        tracker_cfg.activity_floor = float(torch.quantile(act, 0.01)) * 1e-3
    tracker = make_tracker(regressor)

    # 8. evaluation ----------------------------------------------------------------------------
    with timer.stage("evaluate"):
        joint = tracker.track_observations(z_test, init=x_test[:2], reinit=True)
        dyn_only = _dynamics_rollout(dynamics, x_test)
        obs_only = obs_regressor(x_test.new_zeros(x_test.shape), z_test)[0]
        mean_pose = x_train.mean(0, keepdim=True).expand_as(x_test)
        varying = per_angle_error(x_train, x_train.mean(0, keepdim=True).expand_as(x_train)) > 1.0
        errors = {"joint": joint.x, "dynamics_only": dyn_only, "observation_only": obs_only, "mean_pose": mean_pose}
        error_deg = {k: round(angle_error(v, x_test), 3) for k, v in errors.items()}
        error_varying = {k: round(angle_error(v, x_test, mask=varying), 3) for k, v in errors.items()}
        per_angle = {k: dict(zip(codec.angle_names, [round(float(e), 3) for e in per_angle_error(v, x_test)]))
                     for k, v in errors.items()}
        val_joint = tracker.track_observations(z_val, init=x_val[:2], reinit=True)

    with timer.stage("automatic initialisation"):
        e_gt = error_deg["joint"]
        rule = f"success: mean error of the auto-initialised track <= {e_gt:.2f} + 2 deg (the track from the true poses + 2 deg)"
        starts = list(range(0, len(x_test) - 1, cfg.autoinit_stride))
        auto_rows = []
        for s in tqdm(starts, desc="auto-init", disable=not progress):
            res = tracker.track_observations(z_test, init="auto", start_frame=s)
            e = angle_error(res.x, x_test)
            auto_rows.append({"start_frame": s, "error_deg": round(e, 3), "success": e <= e_gt + 2.0})
        auto_full = tracker.track_observations(z_test, init="auto")
        success_rate = sum(r["success"] for r in auto_rows) / len(auto_rows)

    sweep_rows = []
    if cfg.sweep_damping:
        with timer.stage("damping sweep (fig. 3)"):
            for s in tqdm([0.0, 0.5, 0.8, 0.9, 0.95, 0.98, 1.0], desc="sweep s", disable=not progress):
                reg, _ = fit_joint(dict(chosen, C=s), None, cfg.max_centres)
                res = make_tracker(reg).track_observations(z_test, init=x_test[:2], reinit=True)
                sweep_rows.append({"s": s, "test_error_deg": round(angle_error(res.x, x_test), 3),
                                   "n_relevance": reg.num_relevance})

    # 9. save ----------------------------------------------------------------------------------
    report = {
        "torchsil_version": __version__,
        "config": _jsonable(asdict(cfg)),
        "data": {
            "train": [m.name for m in train_motions], "val": val_motion.name, "test": test_motion.name,
            "views": views, "fps": cfg.fps,
            "sizes": {"train_frames": len(train_set), "train_sequences": train_set.num_sequences,
                      "val_frames": len(val_set), "test_frames": len(test_set),
                      "regressor_pairs": reg_info.get("n_pairs")},
            "pose_dim": codec.dim, "angle_names": list(codec.angle_names),
            "varying_angles": [n for n, v in zip(codec.angle_names, varying.tolist()) if v],
        },
        "test": {
            "error_deg": error_deg,
            "error_deg_varying_angles": error_varying,
            "per_angle_rms_deg": per_angle,
            "reinitialised_frames": int(joint.reinitialised.sum()),
        },
        "val": {"error_deg_joint": round(angle_error(val_joint.x, x_val), 3)},
        "n_relevance": regressor.num_relevance,
        "n_candidates": int(reg_info["n_candidates"]),
        "observation_only": {"n_relevance": obs_regressor.num_relevance, **best_obs[2]},
        "autoinit": {"success_rate": round(success_rate, 3), "rule": rule, "starts": auto_rows,
                     "auto_full_error_deg": round(angle_error(auto_full.x, x_test), 3),
                     "auto_full_start_frame": auto_full.start_frame},
        "hyperparameters": {"beta_x": float(regressor.beta_x.mean()), "beta_z": float(regressor.beta_z),
                            "beta_x0": float(beta_x0), "beta_z0": float(beta_z0),
                            **{k: (str(v) if k == "C" else v) for k, v in chosen.items()},
                            "dynamics_lam": dyn_info["lam"], "activity_floor": tracker_cfg.activity_floor},
        "dynamics": {"spectral_radius": round(float(dyn_info["spectral_radius"]), 5), "table": dyn_info.get("table")},
        "cross_validation": cv_rows,
        "closed_loop_rounds": loop_rows,
        "descriptor": _jsonable(desc_info),
        "damping_sweep": sweep_rows,
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "device": str(dev),
                    "threads": torch.get_num_threads()},
    }
    with timer.stage("save"):
        save_model(tracker, out / "model.pt", train_config=_jsonable(asdict(cfg)))
        from .plots import plot_report
        plot_report(out, codec=codec, x_test=x_test, estimates=errors, joint=joint, test_set=test_set,
                    camera=camera, sweep=sweep_rows)
    report["timings_s"] = {**timer.times, "total": timer.total()}
    _write_json(out / "report.json", report)
    return tracker, report


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Tensor):
        return obj.tolist()
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)


def summary_table(report: dict) -> str:
    """A short human-readable summary of a report."""
    e = report["test"]["error_deg"]
    ev = report["test"]["error_deg_varying_angles"]
    lines = [
        f"test sequence: {report['data']['test']} ({report['data']['sizes']['test_frames']} frames); "
        f"train: {report['data']['sizes']['train_frames']} frames in {report['data']['sizes']['train_sequences']} sequences",
        "",
        f"| {'model':<18} | mean RMS error (deg), all {len(report['data']['angle_names'])} angles | varying angles |",
        "|---|---|---|",
    ]
    for k in ("joint", "dynamics_only", "observation_only", "mean_pose"):
        lines.append(f"| {k:<18} | {e[k]:.2f} | {ev[k]:.2f} |")
    better = min(e["dynamics_only"], e["observation_only"])
    lines += [
        "",
        f"joint / better baseline: {e['joint'] / better:.2f}x   relevance vectors: {report['n_relevance']} of "
        f"{report['n_candidates']} offered ({report['n_relevance'] / max(1, report['n_candidates']):.1%})",
        f"automatic initialisation: {report['autoinit']['success_rate']:.0%} of start frames "
        f"({report['autoinit']['rule']})",
        f"total time: {report['timings_s']['total']:.0f} s  ("
        + ", ".join(f"{k} {v:.0f}s" for k, v in report["timings_s"].items() if k != "total") + ")",
    ]
    return "\n".join(lines)
