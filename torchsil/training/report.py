"""The last stage of training: the report (report.json), model.pt and the plots; the stage timer; the summary.

``StageTimer``    times named stages (``with timer.stage("fit dynamics"): ...``) and announces each
``build_report``  the report dict from every stage's result (the content of report.json, less ``timings_s``)
``save_outputs``  model.pt (with the config inside) and the plots
``write_json``    report.json, written atomically
``summary_table`` a short human-readable summary of a report
"""
from __future__ import annotations

import json
import math
import platform
import time
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Iterator

import torch
from torch import Tensor
from tqdm.auto import tqdm

from torchsil import __version__
from torchsil.mocap.pose import angle_error
from torchsil.tracking.model_io import save_model
from torchsil.tracking.tracker import Tracker
from torchsil.training.config import TrainConfig
from torchsil.training.data import Features, MotionData, Renders
from torchsil.training.evaluation import AutoInit, Evaluation
from torchsil.training.selection import DynamicsFit, JointSearch, ObservationFit, Refits

__all__ = ["StageTimer", "build_report", "save_outputs", "write_json", "summary_table", "jsonable"]


class StageTimer:
    """Wall-clock seconds of named stages, and of everything since the timer was made.

    Example:
        >>> timer = StageTimer(announce=False)
        >>> with timer.stage("nothing"):
        ...     pass
        >>> list(timer.times)
        ['nothing']
    """

    def __init__(self, announce: bool = True):
        self.times: dict[str, float] = {}
        self.announce = announce
        self._t0 = time.perf_counter()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t = time.perf_counter()
        if self.announce:
            tqdm.write(f"[torchsil] {name} ...")
        try:
            yield
        finally:
            self.times[name] = round(time.perf_counter() - t, 3)

    def total(self) -> float:
        return round(time.perf_counter() - self._t0, 3)


def jsonable(obj):
    """``obj`` with tensors as lists, tuples as lists, non-finite floats as strings, anything else as str."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, Tensor):
        return obj.tolist()
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as indented JSON, atomically (a temporary file, then a rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)


def build_report(config: TrainConfig, *, data: MotionData, renders: Renders, features: Features,
                 dynamics: DynamicsFit, widths: tuple[float, float], observation: ObservationFit, search: JointSearch, refits: Refits,
                 tracker: Tracker, evaluation: Evaluation, autoinit: AutoInit, damping_sweep: list[dict]) -> dict:
    """The report: config, data sizes, test errors against the baselines, hyperparameters, cross-validation and
    closed-loop rows, auto-initialisation, machine. ``timings_s`` is added by the caller after saving."""
    codec, ev = data.codec, evaluation
    beta_x0, beta_z0 = widths
    regressor = refits.regressor
    return {
        "torchsil_version": __version__,
        "config": jsonable(asdict(config)),
        "data": {
            "train": [m.name for m in data.train], "val": data.val.name, "test": data.test.name,
            "views": renders.views, "fps": config.fps,
            "sizes": {"train_frames": len(renders.train), "train_sequences": renders.train.num_sequences,
                      "val_frames": len(renders.val), "test_frames": len(renders.test),
                      "regressor_pairs": refits.info.get("n_pairs")},
            "pose_dim": codec.dim, "angle_names": list(codec.angle_names),
            "varying_angles": [n for n, v in zip(codec.angle_names, ev.varying.tolist()) if v],
        },
        "test": {
            "error_deg": ev.error_deg,
            "error_deg_varying_angles": ev.error_deg_varying_angles,
            "per_angle_rms_deg": ev.per_angle_rms_deg,
            "reinitialised_frames": int(ev.joint.reinitialised.sum()),
        },
        "val": {"error_deg_joint": round(angle_error(ev.val_joint.x, features.x_val), 3)},
        "n_relevance": regressor.num_relevance,
        "n_candidates": int(refits.info["n_candidates"]),
        "observation_only": observation.info,
        "autoinit": {"success_rate": round(autoinit.success_rate, 3), "rule": autoinit.rule,
                     "starts": autoinit.starts,
                     "auto_full_error_deg": round(angle_error(autoinit.full.x, features.x_test), 3),
                     "auto_full_start_frame": autoinit.full.start_frame},
        "hyperparameters": {"beta_x": regressor.beta_x.tolist(), "beta_z": float(regressor.beta_z),
                            "beta_x0": float(beta_x0), "beta_z0": float(beta_z0),
                            **{k: (str(v) if k == "C" else v) for k, v in search.params.items()},
                            "dynamics_lam": dynamics.info["lam"], "activity_floor": tracker.config.activity_floor},
        "dynamics": {"spectral_radius": round(float(dynamics.info["spectral_radius"]), 5),
                     "table": dynamics.info.get("table")},
        "cross_validation": observation.cv_rows + search.cv_rows,
        "closed_loop_rounds": refits.rows,
        "descriptor": jsonable(features.info),
        "damping_sweep": damping_sweep,
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "device": str(torch.device(config.device)),
                    "threads": torch.get_num_threads()},
    }


def save_outputs(config: TrainConfig, tracker: Tracker, *, renders: Renders, features: Features,
                 evaluation: Evaluation, damping_sweep: list[dict]) -> None:
    """Write ``model.pt`` (the config inside) and the report's plots to ``config.out``."""
    out = Path(config.out)
    save_model(tracker, out / "model.pt", train_config=jsonable(asdict(config)))
    from torchsil.training.plots import plot_report  # matplotlib only here
    plot_report(out, codec=tracker.codec, x_test=features.x_test, estimates=evaluation.estimates,
                joint=evaluation.joint, test_set=renders.test, camera=renders.camera, sweep=damping_sweep)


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
