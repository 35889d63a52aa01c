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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import torch
from torch import Tensor
from tqdm.auto import tqdm

from torchsil import __version__
from torchsil._checks import check_param
from torchsil.render.camera import Camera
from torchsil.mocap.sources import align_to_skeleton, load_motion
from torchsil.render.dataset import SequenceSpec, SilhouetteSet, build_silhouette_set
from torchsil.descriptors.descriptor import fit_descriptor
from torchsil.learning.dynamics import DEFAULT_LAMBDAS, Dynamics, fit_dynamics
from torchsil.tracking.model_io import save_model
from torchsil.mocap.pose import PoseCodec, angle_error, per_angle_error
from torchsil.learning.regressor import SparseKernelRegressor
from torchsil.learning.regressor_fit import fit_regressor, make_training_pairs
from torchsil.tracking.tracker import Tracker, TrackerConfig, on_heading_circle

__all__ = ["TrainConfig", "train", "DEFAULT_TRAIN", "DEFAULT_VAL", "DEFAULT_TEST"]

#: training clips (pybullet's DeepMimic data): straight walks, a run and turning walks both ways
DEFAULT_TRAIN = ("humanoid3d_walk:x4", "humanoid3d_run:x6", "walker/0walk_forward:x4",
                 "walker/turn_left0:x12", "walker/turn_right0:x12")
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
    dynamics_lams: Sequence[float] | None = None  # λ grid for the dynamics (eq. 2; relative units, None: fit_dynamics' own)
    normalised_kernels: bool = True        # regress on φ/Σφ (never all silent) instead of φ (paper eq. 3)
    beta_x_scales: Sequence[float] = (0.1, 0.3, 1.0)     # multipliers of β_x0 = 1 / mean ||x̂ - x||² of the dynamics
    heading_weights: Sequence[float] = (1.0, 10.0, 30.0)  # extra β_x weight on the heading pair (front/back key)
    beta_z_scales: Sequence[float] = (30.0, 100.0, 300.0)  # multipliers of β_z0 = 1 / median pairwise ||z - z'||²
    obs_beta_z_scales: Sequence[float] = (3.0, 10.0, 30.0)  # the same, for the observation-only RVM
    nus: Sequence[float] = (3e4, 6e4, 1e5)               # bridge sparsity weights ν of the joint regressor (squared degrees)
    obs_nus: Sequence[float] = (3e2, 3e3, 3e4)           # the same, for the observation-only RVM
    dampings: Sequence[str | float] = (0.0, "learned", 0.5)  # C: s·I with these s, or learned
    sparsity_tolerance: float = 0.05       # take the largest ν whose validation error is within this of the best
    n_jitter: int = 2                      # artificial x̂ samples per training state (METHOD.md §4)
    jitter_scale: float = 2.0              # their spread, × local scatter
    tangent_scale: float = 4.0             # extra spread along the trajectory tangent
    closed_loop_rounds: int = 2            # refits on the tracker's own states on the training sequences
    val_starts: int = 4                    # validation windows, each tracked from its own true first two poses
    val_window: int = 130                  # frames per validation window
    max_centres: int = 1000                # candidate basis functions offered to the bridge (subsampled)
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
        check_param("val_starts", self.val_starts, kind=int, low=1)
        check_param("val_window", self.val_window, kind=int, low=3)
        check_param("sparsity_tolerance", self.sparsity_tolerance, low=0.0)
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
    x_hat[2:] = on_heading_circle(tracker.dynamics(xs[1:-1], xs[:-2]), tracker.config.heading_radius)
    return x_hat


def reference_widths(x_seqs: Sequence[Tensor], z: Tensor, dynamics: Dynamics, *, seed: int = 0,
                     max_rows: int = 2000) -> tuple[float, float]:
    """Kernel width scales: β_x0 = 1 / mean ||x̂ - x||² of the dynamics' one-step predictions on the training
    sequences, β_z0 = 1 / median pairwise ||z - z'||² (on at most ``max_rows`` descriptors).

    METHOD.md §8: the nearest-neighbour rule is dominated by the next frame of a densely sampled sequence and
    gives kernels far too narrow for closed-loop errors; these scales are what the CV grids multiply.
    """
    err = torch.cat([(dynamics(x[1:-1], x[:-2]) - x[2:]).pow(2).sum(1) for x in x_seqs if x.shape[0] >= 3])
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(z.shape[0], generator=g)[:max_rows].to(z.device)
    d2 = torch.cdist(z[idx].double(), z[idx].double()).pow(2)
    return 1.0 / float(err.double().mean()), 1.0 / float(d2[d2 > 0].median())


def _sparsest_within(trials: list, tolerance: float):
    """Of (error, sparsity key, ...) tuples: the one with the largest key among those whose error is within
    ``tolerance`` (relative) of the best (a one-standard-error-like rule that prefers fewer relevance vectors)."""
    finite = [t for t in trials if math.isfinite(t[0])]
    if not finite:
        raise FloatingPointError("every setting tried failed (non-finite validation error)")
    best = min(t[0] for t in finite)
    return max((t for t in finite if t[0] <= best * (1 + tolerance)), key=lambda t: t[1])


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
        first = train_motions[0].skeleton  # files may list one hierarchy in different joint orders
        train_motions = [align_to_skeleton(m, first) for m in train_motions]
        val_motion, test_motion = align_to_skeleton(val_motion, first), align_to_skeleton(test_motion, first)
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
        lam = list(cfg.dynamics_lams) if cfg.dynamics_lams is not None else DEFAULT_LAMBDAS
        dynamics, dyn_info = fit_dynamics(xs_train, lam=lam, validation=[x_val])
        dynamics = dynamics.to(dev)

    # kernel width scales: β_x0 from the dynamics' one-step errors (the x-kernel must tolerate them),
    # β_z0 from the median pairwise descriptor distance; the CV grids multiply these
    beta_x0, beta_z0 = reference_widths(xs_train, z_train, dynamics, seed=cfg.seed)
    heading_radius = codec.heading_scale
    cv_rows: list[dict] = []

    def val_error(x_est: Tensor) -> float:
        return angle_error(x_est, x_val)

    # 6. observation-only regressor -------------------------------------------------------------
    with timer.stage("fit observation-only RVM"):
        obs_trials = []
        for bz in tqdm(cfg.obs_beta_z_scales, desc="cv obs-only", disable=not progress):
            for nu in cfg.obs_nus:
                try:
                    reg, info = fit_regressor(x_train.new_zeros(x_train.shape), z_train, x_train, beta_x=0.0,
                                              beta_z=beta_z0 * bz, nu=nu, C=0.0, observation_only=True,
                                              centres=cfg.max_centres, seed=cfg.seed, normalise=cfg.normalised_kernels)
                    reg = reg.to(dev)
                    err = val_error(reg(x_val.new_zeros(x_val.shape), z_val)[0])
                except FloatingPointError:
                    reg, info, err = None, {"n_candidates": cfg.max_centres}, math.inf
                row = {"model": "observation_only", "beta_z_scale": bz, "nu": nu,
                       "n_relevance": reg.num_relevance if reg is not None else 0, "val_error_deg": round(err, 4)}
                cv_rows.append(row)
                obs_trials.append((err, nu, reg, dict(row, n_candidates=info["n_candidates"])))
        _, _, obs_regressor, obs_info = _sparsest_within(obs_trials, cfg.sparsity_tolerance)

    # 7. joint regressor -----------------------------------------------------------------------
    tracker_cfg = TrackerConfig(n_points=cfg.n_points, heading_radius=heading_radius)

    def make_tracker(reg: SparseKernelRegressor) -> Tracker:
        return Tracker(descriptor, dynamics, reg, obs_regressor, codec=codec, config=tracker_cfg)

    def beta_x_of(params: dict) -> Tensor:
        bx = torch.full((codec.dim,), beta_x0 * params["beta_x_scale"], device=dev, dtype=f32)
        bx[:2] *= params["heading_weight"]
        return bx

    def training_pairs(extra: list[Tensor] | None) -> tuple[Tensor, Tensor, Tensor]:
        xh, zz, xx = make_training_pairs(xs_train, zs_train, dynamics, n_jitter=cfg.n_jitter,
                                         jitter_scale=cfg.jitter_scale, tangent_scale=cfg.tangent_scale,
                                         seed=cfg.seed, extra_x_hat=extra)
        return on_heading_circle(xh, heading_radius), zz, xx  # training inputs on the states' manifold

    base_pairs = training_pairs(None)  # the same for every CV trial; only closed-loop refits add states

    def fit_joint(params: dict, extra: list[Tensor] | None):
        xh, zz, xx = base_pairs if extra is None else training_pairs(extra)
        reg, info = fit_regressor(xh, zz, xx, beta_x=beta_x_of(params), beta_z=beta_z0 * params["beta_z_scale"],
                                  nu=params["nu"], C=params["C"], centres=cfg.max_centres, seed=cfg.seed,
                                  normalise=cfg.normalised_kernels)
        info["n_pairs"] = int(xh.shape[0])
        return reg.to(dev), info

    val_starts = [int(s) for s in torch.linspace(0, len(x_val) - cfg.val_window, cfg.val_starts).round().tolist()] \
        if len(x_val) > cfg.val_window else [0]

    def closed_loop_val(reg: SparseKernelRegressor) -> float:
        """Closed-loop tracking error on the validation sequence, averaged over several windows each started
        from its true first two poses: one long track is decided by its worst moment, several are an estimate."""
        tracker = make_tracker(reg)
        errs = []
        for s in val_starts:
            e = min(s + cfg.val_window, len(x_val))
            res = tracker.track_observations(z_val[s:e], init=x_val[s:s + 2], reinit=False)
            errs.append(angle_error(res.x, x_val[s:e]))
        return float(sum(errs) / len(errs))

    def trial_row(trial: dict, reg, err: float) -> dict:
        return {"model": "joint", **{k: str(x) if k == "C" else x for k, x in trial.items()},
                "n_relevance": reg.num_relevance if reg is not None else 0, "val_error_deg": round(err, 4)}

    with timer.stage("fit joint regressor (cross-validation)"):
        params = {"beta_x_scale": 1.0, "heading_weight": cfg.heading_weights[0],
                  "beta_z_scale": cfg.beta_z_scales[len(cfg.beta_z_scales) // 2], "nu": cfg.nus[len(cfg.nus) // 2],
                  "C": cfg.dampings[0]}
        # the kernel widths jointly (they trade off, paper §4.2), then each other axis around the best so far
        sweeps = [(("beta_x_scale", "beta_z_scale"), [(a, b) for a in cfg.beta_x_scales for b in cfg.beta_z_scales]),
                  (("heading_weight",), [(v,) for v in cfg.heading_weights]), (("C",), [(v,) for v in cfg.dampings]),
                  (("nu",), [(v,) for v in cfg.nus])]
        seen: dict = {}
        bar = tqdm(total=sum(len(v) for _, v in sweeps), desc="cv joint", disable=not progress)
        for keys, values in sweeps:
            trials = []
            for v in values:
                trial = dict(params, **dict(zip(keys, v)))
                sig = json.dumps(trial, sort_keys=True, default=str)
                if sig not in seen:
                    try:
                        reg, info = fit_joint(trial, None)
                        err = closed_loop_val(reg)
                    except FloatingPointError:
                        reg, info, err = None, {}, math.inf
                    seen[sig] = (err, reg, info)
                    cv_rows.append(trial_row(trial, reg, err))
                trials.append((seen[sig][0], trial["nu"], trial, None))
                bar.update(1)
            if keys == ("nu",):  # sparsity: the largest ν within tolerance of the best validation error
                params = dict(_sparsest_within(trials, cfg.sparsity_tolerance)[2])
            else:
                params = dict(min(trials, key=lambda t: t[0])[2])
        bar.close()
        chosen = dict(params)
        best_err, regressor, reg_info = seen[json.dumps(chosen, sort_keys=True, default=str)]
        if regressor is None:
            raise FloatingPointError("every joint-regressor setting failed; widen the kernel grids")

    with timer.stage("closed-loop refits"):
        loop_rows = [{"round": 0, "val_error_deg": round(best_err, 4), "n_relevance": regressor.num_relevance}]
        current = regressor
        for r in range(cfg.closed_loop_rounds):  # each round trains on the states the previous round's tracker visits
            extra = [_closed_loop_x_hat(make_tracker(current), z, x) for z, x in zip(zs_train, xs_train)]
            cand, cand_info = fit_joint(chosen, extra)
            current = cand
            err = closed_loop_val(cand)
            loop_rows.append({"round": r + 1, "val_error_deg": round(err, 4), "n_relevance": cand.num_relevance})
            if err < best_err:  # keep a refit only when it tracks the validation sequence better
                regressor, reg_info, best_err = cand, cand_info, err
        # track-loss floor: far below the activity the tracker sees on its own validation track
        act = make_tracker(regressor).track_observations(z_val, init=x_val[:2], reinit=False).total_activity
        tracker_cfg.activity_floor = float(torch.quantile(act.double(), 0.01)) * 1e-3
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
                reg, _ = fit_joint(dict(chosen, C=s), None)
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
        "observation_only": obs_info,
        "autoinit": {"success_rate": round(success_rate, 3), "rule": rule, "starts": auto_rows,
                     "auto_full_error_deg": round(angle_error(auto_full.x, x_test), 3),
                     "auto_full_start_frame": auto_full.start_frame},
        "hyperparameters": {"beta_x": regressor.beta_x.tolist(), "beta_z": float(regressor.beta_z),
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
        from torchsil.training.plots import plot_report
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
