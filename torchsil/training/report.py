"""The last stage of training: the report (report.json), model.pt and the plots; the summary. (Stages are timed by
:class:`torchsil.runtime.stages.StageTimer`, the timer ``torchsil track`` uses too.)

``build_report``  the report dict from every stage's result (the content of report.json, less ``timings_s``)
``save_outputs``  model.pt (with the config inside) and the plots
``write_json``    report.json
``summary_table`` a short human-readable summary of a report

The three are one output set (:func:`torchsil.runtime.atomic.output_set`, opened by
:func:`torchsil.training.pipeline.train`): each file goes to a temporary name and is read back (model.pt loaded
with ``torch.load(weights_only=True)``, the plots whole PNGs, report.json parsed), and all are renamed in together,
so a new model.pt never sits beside an old report.json. Called without a set, ``save_outputs`` and ``write_json``
open one of their own.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import platform
from dataclasses import asdict
from pathlib import Path

import torch
from torch import Tensor

from torchsil import __version__
from torchsil.runtime.atomic import OutputError, OutputSet, check_json, check_png, output_set, scratch_dir
from torchsil.mocap.pose import angle_error, per_angle_error
from torchsil.tracking.model_io import save_model
from torchsil.tracking.tracker import Tracker
from torchsil.training.config import TrainConfig
from torchsil.training.data import Features, MotionData, Renders
from torchsil.training.evaluation import AutoInit, Evaluation
from torchsil.training.baselines import PeerFit
from torchsil.training.closed_loop_refits import Refits
from torchsil.training.dynamics_fit import DynamicsFit
from torchsil.training.joint_search import JointSearch
from torchsil.training.observation_fit import ObservationFit
from torchsil.training.shipping import Selection

__all__ = ["build_report", "save_outputs", "write_json", "summary_table", "jsonable", "stale_plots"]

OPTIONAL_PLOTS = ("fig3_damping.png",)  # written by plot_report only with a damping sweep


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


def write_json(path: Path, data: dict, *, outs: OutputSet | None = None) -> None:
    """Write ``data`` as indented JSON to ``path``'s temporary in ``outs`` (or an output set of its own), and read
    it back; a write error is an :class:`~torchsil.runtime.atomic.OutputError` naming ``path``."""
    with contextlib.ExitStack() as own:
        if outs is None:
            outs = own.enter_context(output_set([path]))
        with outs.writing(path) as tmp:
            with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(json.dumps(data, indent=2))
            check_json(tmp)


def stale_plots(out: Path, *, sweep: bool) -> list[Path]:
    """The plots of an earlier run in ``out`` that this run does not write (removed with its commit)."""
    return [] if sweep else [Path(out) / name for name in OPTIONAL_PLOTS]


def _check_model(path: Path) -> None:
    """model.pt loads back with ``torch.load(weights_only=True)`` (raised as OSError so that the set names it)."""
    try:
        torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any failure to load means the file is not whole
        raise OSError(f"model.pt does not load back ({type(err).__name__}: {str(err).splitlines()[0][:200]}; "
                      f"is the disk full?)") from None


def build_report(config: TrainConfig, *, data: MotionData, renders: Renders, features: Features,
                 dynamics: DynamicsFit, widths: tuple[float, float], observation: ObservationFit, search: JointSearch, refits: Refits,
                 tracker: Tracker, evaluation: Evaluation, autoinit: AutoInit, damping_sweep: list[dict],
                 peers: PeerFit | None = None, selection: Selection | None = None) -> dict:
    """The report: config, data sizes, test errors against the baselines and the peers (and heading RMS), the
    model selection (method, windows, per-trial errors, every competitor's selection error, the shipped model
    and the verdict), hyperparameters, cross-validation and closed-loop rows, auto-initialisation of the shipped
    tracker, machine. ``timings_s`` is added by the caller after saving."""
    codec, ev = data.codec, evaluation
    shipped = selection.shipped if selection is not None else "joint"
    shipped_x = ev.joint.x if ev.shipped is None else ev.shipped.x
    shipped_err = round(angle_error(shipped_x, features.x_test), 3)
    peer_errors = ev.error_deg.get("peers", {})
    best_peer = min(peer_errors, key=peer_errors.get) if peer_errors else None
    auto_full = round(autoinit.full_error_deg, 3)
    autoinit_report = {
        "tracker": shipped, "mode": autoinit.mode, "success_rate": round(autoinit.success_rate, 3),
        "success_rate_2deg": round(autoinit.success_rate_2deg, 3), "rule": autoinit.rule,
        "starts": autoinit.starts, "auto_full_error_deg": auto_full,
        "auto_full_heading_rms_deg": round(autoinit.full_heading_rms_deg, 3),
        "auto_full_start_frame": autoinit.full.start_frame}
    if best_peer is not None:
        autoinit_report.update(best_peer=best_peer, best_peer_error_deg=peer_errors[best_peer],
                               auto_full_over_best_peer=round(auto_full / max(peer_errors[best_peer], 1e-9), 3))
    selection_report = None
    if selection is not None:
        selection_report = {"method": selection.method, "windows": selection.windows,
                            "per_trial": search.cv_rows, "chosen": {k: (str(v) if k == "C" else v)
                                                                    for k, v in search.params.items()},
                            "errors_deg": selection.errors, "window_errors_deg": selection.window_errors,
                            "shipped": selection.shipped, "verdict": selection.verdict,
                            "default_mode": selection.default_mode, "mode_verdict": selection.mode_verdict,
                            "copy_penalty": selection.copy_penalty}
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
            "heading_rms_deg": ev.heading_rms_deg,
            "reinitialised_frames": int(ev.joint.reinitialised.sum()),
            "shipped": {"model": shipped, "error_deg": shipped_err, "n_relevance": tracker.regressor.num_relevance,
                        "heading_rms_deg": round(float(per_angle_error(shipped_x, features.x_test)[0]), 3)},
            # the shipped tracker as a user runs it: its default mode (what mode="auto" runs), automatic start
            "tracker": {"mode": autoinit.mode, "regressor": shipped, "error_deg": auto_full,
                        "heading_rms_deg": round(autoinit.full_heading_rms_deg, 3),
                        **({"best_peer": best_peer, "best_peer_error_deg": peer_errors[best_peer],
                            "over_best_peer": round(auto_full / max(peer_errors[best_peer], 1e-9), 3)}
                           if best_peer is not None else {})},
        },
        "val": {"error_deg_joint": round(angle_error(ev.val_joint.x, features.x_val), 3)},
        "selection": selection_report,
        "n_relevance": regressor.num_relevance,
        "n_candidates": int(refits.info["n_candidates"]),
        "observation_only": observation.info,
        "peers": jsonable(peers.info) if peers is not None else {},
        "autoinit": autoinit_report,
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
                 evaluation: Evaluation, damping_sweep: list[dict], outs: OutputSet | None = None) -> None:
    """Write ``model.pt`` (the config inside) and the report's plots to ``config.out``: into the temporaries of
    ``outs`` (which must hold ``model.pt``; the plots are added to it), or an output set of their own; each read
    back. A write error (a full disk included: torch.save's RuntimeError) is an
    :class:`~torchsil.runtime.atomic.OutputError` naming the file."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    model = out / "model.pt"
    with contextlib.ExitStack() as own:
        if outs is None:
            outs = own.enter_context(output_set([model], remove=stale_plots(out, sweep=bool(damping_sweep))))
        with outs.writing(model) as tmp:
            try:
                save_model(tracker, tmp, train_config=jsonable(asdict(config)))
            except RuntimeError as err:  # torch.save's writer on a full disk: "PytorchStreamWriter failed ..."
                raise OSError(f"torch.save failed ({str(err).splitlines()[0][:200]}; is the disk full?)") from None
            _check_model(tmp)
        from torchsil.training.plots import plot_report  # matplotlib only here

        with scratch_dir(out) as stage:  # plot_report writes fixed names into a folder: move them into the set
            try:
                plots = plot_report(stage, codec=tracker.codec, x_test=features.x_test, estimates=evaluation.estimates,
                                    joint=evaluation.joint, test_set=renders.test, camera=renders.camera,
                                    sweep=damping_sweep)
            except OSError as err:
                raise OutputError(out / "plots", err.strerror or str(err), err.errno) from err
            for p in plots:
                final = out / p.name
                if final not in outs:
                    outs.add(final)
                with outs.writing(final) as tmp:
                    os.replace(p, tmp)
                    check_png(tmp)


def summary_table(report: dict) -> str:
    """A short human-readable summary of a report: test errors and heading RMS of every model (the peers
    included), joint against the better baseline and the best peer, the model selection's verdict, automatic
    initialisation and the times."""
    e = report["test"]["error_deg"]
    ev = report["test"]["error_deg_varying_angles"]
    hd = report["test"].get("heading_rms_deg", {})
    peers = e.get("peers", {})
    lines = [
        f"test sequence: {report['data']['test']} ({report['data']['sizes']['test_frames']} frames); "
        f"train: {report['data']['sizes']['train_frames']} frames in {report['data']['sizes']['train_sequences']} sequences",
        "",
        f"| {'model':<18} | mean RMS error (deg), all {len(report['data']['angle_names'])} angles | varying angles "
        "| heading RMS (deg) |",
        "|---|---|---|---|",
    ]
    trk = report["test"].get("tracker")
    if trk:
        lines.insert(-2, f"THE TRACKER (default mode {trk['mode']}, automatic start): {trk['error_deg']:.2f} deg, "
                         f"heading RMS {trk['heading_rms_deg']:.2f}" + (
                             f"; best peer {trk['best_peer']} {trk['best_peer_error_deg']:.2f} deg: "
                             f"{trk['over_best_peer']:.2f}x" if "best_peer" in trk else ""))
        lines.insert(-2, "")

    def cell(table: dict, k: str, peer: bool) -> str:
        v = (table.get("peers", {}) if peer else table).get(k)
        return "-" if v is None else f"{v:.2f}"
    for k in ("joint", "dynamics_only", "observation_only", "mean_pose"):
        lines.append(f"| {k:<18} | {e[k]:.2f} | {ev[k]:.2f} | {cell(hd, k, False)} |")
    for k in peers:
        lines.append(f"| {'peer ' + k:<18} | {peers[k]:.2f} | {cell(ev, k, True)} | {cell(hd, k, True)} |")
    better = min(e["dynamics_only"], e["observation_only"])
    lines += ["", f"joint / better baseline: {e['joint'] / better:.2f}x   relevance vectors (joint): "
              f"{report['n_relevance']} of {report['n_candidates']} offered "
              f"({report['n_relevance'] / max(1, report['n_candidates']):.1%})"]
    obs = report.get("observation_only")
    if obs and obs.get("n_candidates"):
        lines[-1] += (f"; observation-only: {obs['n_relevance']} of {obs['n_candidates']} "
                      f"({obs['n_relevance'] / obs['n_candidates']:.1%}, nu {obs['nu']:g}"
                      f"{', with the linear term L z' if obs.get('linear_z') else ''})")
    if peers:
        best = min(peers, key=peers.get)
        lines.append(f"joint / best peer ({best}): {e['joint'] / max(peers[best], 1e-9):.2f}x")
    modes = report["test"].get("tracking_modes", {})
    if modes:
        lines.append("multiple hypotheses from an automatic start (K = "
                     f"{report.get('hypotheses', {}).get('candidates', '?')}): " + ", ".join(
                         f"{k} {v['error_deg']:.2f} deg (heading RMS {v['heading_rms_deg']:.2f})"
                         for k, v in modes.items()))
        hyp = report.get("hypotheses", {})
        if "copy_penalty" in hyp:
            choice = (report.get("selection") or {}).get("copy_penalty") or {}
            why = "validation likelihood" if not choice.get("scores") else (
                f"validation likelihood {choice['validation_likelihood']:g}, selection scores "
                + ", ".join(f"{k}: {v:.2f} deg" for k, v in choice["scores"].items()))
            lines.append(f"hypothesis model: {hyp.get('examples', '?')} examples, copied mirrors weighed "
                         f"exp(-{hyp['copy_penalty']:g}) ({why}), "
                         f"{hyp.get('prec_d_floored_by_training', 0)} dynamics precisions lowered to the training "
                         "motion's residual")
        if peers:
            best = min(peers, key=peers.get)
            lines.append(f"offline / best peer ({best}): {modes['offline']['error_deg'] / max(peers[best], 1e-9):.2f}x")
    sel = report.get("selection")
    if sel:
        shipped = report["test"].get("shipped", {})
        lines.append(f"model selection: {sel['verdict']}")
        if sel.get("mode_verdict"):
            lines.append(f"model selection: {sel['mode_verdict']}")
        if shipped:
            lines.append(f"shipped regressor on test (single hypothesis, true initial poses): {shipped['model']} "
                         f"{shipped['error_deg']:.2f} deg (heading RMS {shipped['heading_rms_deg']:.2f})")
    a = report["autoinit"]
    rates = (f"{a['success_rate']:.0%} of start frames within 1 deg, {a['success_rate_2deg']:.0%} within 2 deg"
             if "success_rate_2deg" in a else f"{a['success_rate']:.0%} of start frames")  # older reports: one rule
    auto = (f"automatic initialisation ({a.get('tracker', 'joint')}, {a.get('mode', 'single')} mode): {rates} "
            f"({a['rule']}); full sequence "
            f"{a['auto_full_error_deg']:.2f} deg")
    if "auto_full_heading_rms_deg" in a:
        auto += f", heading RMS {a['auto_full_heading_rms_deg']:.2f}"
    if "best_peer" in a:
        auto += (f" (best peer {a['best_peer']} {a['best_peer_error_deg']:.2f} deg: "
                 f"{a['auto_full_over_best_peer']:.2f}x)")
    lines += [auto,
              f"total time: {report['timings_s']['total']:.0f} s  ("
              + ", ".join(f"{k} {v:.0f}s" for k, v in report["timings_s"].items() if k != "total") + ")"]
    return "\n".join(lines)
