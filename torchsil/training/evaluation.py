"""The evaluation stages of training (METHOD.md §6-7): test errors against the baselines, automatic
initialisation, and the optional damping sweep (paper fig. 3).

``evaluate``          the joint tracker on the test sequence (from its true first two poses) against
                      dynamics-only, observation-only and mean-pose estimates and the peers (per frame); the
                      shipped tracker too when it is not the joint one → :class:`Evaluation`
``measure_autoinit``  tracks started with ``init="auto"`` from every ``autoinit_stride``-th frame, in the shipped
                      tracker's default mode, judged absolutely (within 1 degree of the track from the true
                      poses) → :class:`AutoInit`
``sweep_damping``     test error against the damping s of C = s·I, other hyperparameters as chosen
"""
from __future__ import annotations

from dataclasses import dataclass, field

from torch import Tensor
from tqdm.auto import tqdm

from torchsil.learning.dynamics import Dynamics
from torchsil.mocap.pose import angle_error, per_angle_error
from torchsil.tracking.tracker import Tracker, TrackResult
from torchsil.training.data import Features
from torchsil.training.joint_problem import JointProblem

__all__ = ["Evaluation", "AutoInit", "evaluate", "measure_autoinit", "sweep_damping", "dynamics_rollout",
           "heading_rms", "DAMPING_SWEEP", "AUTOINIT_TOLERANCE_DEG"]

#: the damping values s of the fig. 3 sweep
DAMPING_SWEEP = (0.0, 0.5, 0.8, 0.9, 0.95, 0.98, 1.0)


@dataclass(frozen=True)
class Evaluation:
    """Test-sequence estimates and their errors (degrees), and the joint tracker's validation track.

    ``estimates``: ``joint``, ``dynamics_only``, ``observation_only``, ``mean_pose`` → Tensor[T, m];
    ``peer_estimates``: {peer name: Tensor[T, m]}; ``error_deg`` / ``error_deg_varying_angles``: mean RMS error of
    each estimate over all angles / the angles that vary by more than 1 degree in training (``varying``,
    Tensor[n_angles] bool), the peers' under ``"peers"``; ``heading_rms_deg``: the heading's RMS error of each
    (the peers' under ``"peers"``); ``per_angle_rms_deg``: by angle name; ``shipped``: the shipped tracker's test
    track when it is not the joint one (else None).
    """

    joint: TrackResult
    estimates: dict[str, Tensor]
    varying: Tensor
    error_deg: dict
    error_deg_varying_angles: dict
    per_angle_rms_deg: dict[str, dict[str, float]]
    val_joint: TrackResult
    peer_estimates: dict[str, Tensor] = field(default_factory=dict)
    heading_rms_deg: dict = field(default_factory=dict)
    shipped: TrackResult | None = None


@dataclass(frozen=True)
class AutoInit:
    """Automatic initialisation: the success rule, one row per start frame, the success rate (within 1 degree of
    the track from the true poses) and the 2-degree rate, the full-length auto-initialised track, its error and
    heading RMS, and the tracking mode measured."""

    rule: str
    starts: list[dict]
    success_rate: float
    full: TrackResult
    success_rate_2deg: float = 0.0
    full_error_deg: float = 0.0
    full_heading_rms_deg: float = 0.0
    mode: str = "single"


def dynamics_rollout(dynamics: Dynamics, x: Tensor) -> Tensor:
    """Dynamics only from the first two true poses (paper fig. 5a)."""
    out = x.clone()
    if x.shape[0] > 2:
        out[2:] = dynamics.rollout(x[0], x[1], x.shape[0] - 2)
    return out


def heading_rms(x_est: Tensor, x_true: Tensor) -> float:
    """The heading's RMS error (degrees; from the (cos θ, sin θ) pair through atan2, eq. 5's first angle)."""
    return float(per_angle_error(x_est, x_true)[0])


def evaluate(tracker: Tracker, features: Features, peers: dict | None = None, shipped: Tracker | None = None
             ) -> Evaluation:
    """Track the test sequence (re-initialising when lost) and score it, the baselines and the peers
    ({name: Peer}, per frame); the ``shipped`` tracker too when it is another one; track validation too."""
    if not isinstance(tracker, Tracker):
        raise TypeError(f"'tracker' must be a Tracker, got {type(tracker).__name__} instead")
    if tracker.codec is None:
        raise ValueError("'tracker' has no PoseCodec: the per-angle errors need its angle names")
    codec = tracker.codec
    f = features
    x_train, x_test = f.x_train, f.x_test
    joint = tracker.track_observations(f.z_test, init=x_test[:2], reinit=True, mode="single")
    dyn_only = dynamics_rollout(tracker.dynamics, x_test)
    obs_only = tracker.observation_regressor(x_test.new_zeros(x_test.shape), f.z_test)[0]
    mean_pose = x_train.mean(0, keepdim=True).expand_as(x_test)
    varying = per_angle_error(x_train, x_train.mean(0, keepdim=True).expand_as(x_train)) > 1.0
    estimates = {"joint": joint.x, "dynamics_only": dyn_only, "observation_only": obs_only, "mean_pose": mean_pose}
    peer_estimates = {k: p.predict(f.z_test).to(x_test) for k, p in (peers or {}).items()}
    everything = {**estimates, **peer_estimates}

    def table(score) -> dict:
        out = {k: score(v) for k, v in estimates.items()}
        if peer_estimates:
            out["peers"] = {k: score(v) for k, v in peer_estimates.items()}
        return out
    error_deg = table(lambda v: round(angle_error(v, x_test), 3))
    error_varying = table(lambda v: round(angle_error(v, x_test, mask=varying), 3))
    heading = table(lambda v: round(heading_rms(v, x_test), 3))
    per_angle = {k: dict(zip(codec.angle_names, [round(float(e), 3) for e in per_angle_error(v, x_test)]))
                 for k, v in everything.items()}
    val_joint = tracker.track_observations(f.z_val, init=f.x_val[:2], reinit=True, mode="single")
    shipped_track = None
    if shipped is not None and shipped is not tracker:
        shipped_track = shipped.track_observations(f.z_test, init=x_test[:2], reinit=True, mode="single")
    return Evaluation(joint=joint, estimates=estimates, varying=varying, error_deg=error_deg,
                      error_deg_varying_angles=error_varying, per_angle_rms_deg=per_angle, val_joint=val_joint,
                      peer_estimates=peer_estimates, heading_rms_deg=heading, shipped=shipped_track)


#: a start frame succeeds when its track's mean error is within this many degrees of the track from the true poses
AUTOINIT_TOLERANCE_DEG = 1.0


#: at most this many start frames in the automatic-initialisation study: each start tracks the whole test sequence,
#: so the study is quadratic in its length (a long test, or a high --fps, would otherwise run for hours)
MAX_AUTOINIT_STARTS = 40


def autoinit_starts(n_frames: int, stride: int, max_starts: int = MAX_AUTOINIT_STARTS) -> list[int]:
    """Start frames 0, stride, 2·stride, ... < n_frames − 1; where that gives more than ``max_starts``, that many
    evenly spaced frames instead.

    Example:
        >>> autoinit_starts(260, 10)[:3], len(autoinit_starts(260, 10)), len(autoinit_starts(9000, 10))
        ([0, 10, 20], 26, 40)
    """
    starts = list(range(0, max(n_frames - 1, 1), stride))
    if len(starts) > max_starts:
        step = (n_frames - 2) / (max_starts - 1)
        starts = sorted({int(round(i * step)) for i in range(max_starts)})
    return starts


def measure_autoinit(tracker: Tracker, features: Features, reference_error_deg: float, *, stride: int = 10,
                     progress: bool = True, mode: str = "single", hypotheses: int = 20) -> AutoInit:
    """Automatic initialisation of the test sequence, started at frames 0, stride, 2·stride, ... (at most
    :data:`MAX_AUTOINIT_STARTS`, evenly spread: :func:`autoinit_starts`), judged absolutely: a start succeeds
    when its track's mean error is within 1 degree (:data:`AUTOINIT_TOLERANCE_DEG`; the issue's target: >= 95 %
    of start frames) of the track from the true poses; the 2-degree count is kept beside it. Then the full-length
    auto-initialised track, its error and heading RMS.

    ``mode="single"``: the single-hypothesis tracker with ``init="auto", start_frame=s`` (it tracks the whole
    sequence forwards and backwards from s) against ``reference_error_deg`` (its whole track from the true first
    two poses). A multiple-hypothesis ``mode`` has no start frame: a start at s tracks the frames s.. with no
    initial poses, and the reference is the same mode on the same frames with the true poses of frames s and s + 1
    pinned (``reference_error_deg`` is then unused).
    """
    x_test, z_test = features.x_test, features.z_test
    tol = AUTOINIT_TOLERANCE_DEG
    single = mode == "single"
    if single:
        rule = (f"success: mean error of the auto-initialised track <= {reference_error_deg:.2f} + {tol:g} deg "
                f"(the track from the true poses + {tol:g} deg)")
    else:
        rule = (f"success ({mode} mode): mean error over frames s.. of the track of frames s.. with no initial poses "
                f"<= that of the {mode} track of the same frames with the true poses of s, s+1 pinned + {tol:g} deg")
    rows = []
    for s in tqdm(autoinit_starts(len(x_test), stride), desc=f"auto-init ({mode})", disable=not progress):
        if single:
            res = tracker.track_observations(z_test, init="auto", start_frame=s, mode="single")
            e, ref = angle_error(res.x, x_test), reference_error_deg
        else:
            z, x = z_test[s:], x_test[s:]
            e = angle_error(tracker.track_observations(z, init="auto", mode=mode, hypotheses=hypotheses).x, x)
            ref = angle_error(tracker.track_observations(z, init=x[:2], mode=mode, hypotheses=hypotheses).x, x)
        rows.append({"start_frame": s, "error_deg": round(e, 3), "reference_error_deg": round(ref, 3),
                     "success": e <= ref + tol, "success_2deg": e <= ref + 2.0})
    full = tracker.track_observations(z_test, init="auto", mode="single") if single else \
        tracker.track_observations(z_test, init="auto", mode=mode, hypotheses=hypotheses)
    n = len(rows)
    return AutoInit(rule=rule, starts=rows, success_rate=sum(r["success"] for r in rows) / n, full=full,
                    success_rate_2deg=sum(r["success_2deg"] for r in rows) / n,
                    full_error_deg=angle_error(full.x, x_test), full_heading_rms_deg=heading_rms(full.x, x_test),
                    mode=mode)


def sweep_damping(problem: JointProblem, params: dict, *, values=DAMPING_SWEEP, progress: bool = True
                  ) -> list[dict]:
    """Paper fig. 3: refit the joint regressor with C = s·I for each s (other hyperparameters ``params``) and
    track the test sequence; one row (s, test error, relevance vectors) per s."""
    f = problem.features
    rows = []
    for s in tqdm(list(values), desc="sweep s", disable=not progress):
        reg, _ = problem.fit(dict(params, C=s), None)
        res = problem.make_tracker(reg).track_observations(f.z_test, init=f.x_test[:2], reinit=True)
        rows.append({"s": s, "test_error_deg": round(angle_error(res.x, f.x_test), 3),
                     "n_relevance": reg.num_relevance})
    return rows


TRACKING_MODES = ("offline", "online")


def evaluate_modes(tracker: Tracker, features: Features, *, hypotheses: int = 20, progress: bool = True) -> dict:
    """The multiple-hypothesis modes on the test sequence, started automatically (no initial poses).

    ``offline``: second-order Viterbi over the ``hypotheses`` training examples nearest in z and their mirrors;
    ``online``: the fixed-lag beam over the same candidates and the tracker's own step
    (:func:`torchsil.runtime.sequence.track_modes`). The tracker must carry a hypothesis model.

    Returns:
        {mode: {"error_deg", "heading_rms_deg", "seconds"}} (JSON-ready).
    """
    import time

    out = {}
    for mode in tqdm(TRACKING_MODES, desc="tracking modes", disable=not progress):
        t0 = time.perf_counter()
        res = tracker.track_observations(features.z_test, init="auto", mode=mode, hypotheses=hypotheses)
        out[mode] = {"error_deg": round(angle_error(res.x, features.x_test), 3),
                     "heading_rms_deg": round(heading_rms(res.x, features.x_test), 3),
                     "seconds": round(time.perf_counter() - t0, 2)}
    return out
