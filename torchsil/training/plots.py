"""The pictures of a training report: the paper's figs. 2, 3 and 5, and silhouettes with the recovered skeleton."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from torch import Tensor

from torchsil.runtime.atomic import atomic_path

__all__ = ["plot_report", "plot_tracks", "plot_activity", "plot_damping_sweep", "draw_skeleton_strip"]

_STYLE = {"truth": dict(color="k", lw=2.0), "joint": dict(color="tab:red", lw=1.3),
          "dynamics_only": dict(color="tab:blue", lw=1.0, ls="--"),
          "observation_only": dict(color="tab:green", lw=0.8, alpha=0.8),
          "mean_pose": dict(color="0.6", lw=0.8, ls=":")}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _leg_angle(codec, angles: np.ndarray) -> int:
    """The most varying hip (thigh) angle, in codec.angles space: the paper plots a hip angle."""
    names = codec.angle_names
    for pattern in ("hip", "upleg", "thigh", "knee"):
        hits = [i for i, n in enumerate(names) if pattern in n.lower() and "joint" not in n.lower()]
        if hits:
            return max(hits, key=lambda i: float(angles[:, i].std()))
    return int(np.argmax(angles[:, 1:].std(0))) + 1


def plot_tracks(path: Path, codec, x_true: Tensor, estimates: Mapping[str, Tensor], fps: float = 30.0) -> None:
    """Paper fig. 5: a leg angle and the heading over time, truth against each estimate."""
    plt = _plt()
    truth = codec.angles(x_true.double()).cpu().numpy()
    leg = _leg_angle(codec, truth)
    t = np.arange(truth.shape[0]) / fps
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for ax, idx, label in ((axes[0], leg, codec.angle_names[leg]), (axes[1], 0, "heading (camera-relative)")):
        ref = truth[:, idx]
        ax.plot(t, ref, label="truth", **_STYLE["truth"])
        for name, x in estimates.items():
            a = codec.angles(x.double()).cpu().numpy()[:, idx]
            if idx == 0:  # heading: show on the truth's unwrapped branch
                a = ref + (a - ref + 180.0) % 360.0 - 180.0
            ax.plot(t, a, label=name.replace("_", " "), **_STYLE.get(name, {}))
        ax.set_ylabel(f"{label} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=5, fontsize=8, loc="upper right")
    axes[1].set_xlabel("time (s)")
    fig.suptitle("Test sequence: truth vs dynamics only, observation only and the joint tracker (cf. paper fig. 5)")
    fig.tight_layout()
    with atomic_path(path) as tmp:  # the suffix is kept: matplotlib picks the format by it
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def plot_activity(path: Path, activity: Tensor, fps: float = 30.0) -> None:
    """Paper fig. 2: the temporal activity of the kernels (relevance vectors) during a track."""
    plt = _plt()
    a = activity.detach().double().cpu().numpy()  # [T, p]
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    t_end = a.shape[0] / fps
    if a.shape[1] == 0:  # the bridge pruned every basis function: a valid, kernel-free model
        axes[0].text(0.5, 0.5, "no relevance vectors kept", ha="center", va="center", transform=axes[0].transAxes)
    else:
        axes[0].imshow(a.T, aspect="auto", cmap="gray_r", interpolation="nearest", extent=(0, t_end, a.shape[1], 0),
                       vmax=max(float(np.quantile(a, 0.995)), 1e-12))
    axes[0].set_ylabel("relevance vector")
    axes[1].semilogy(np.arange(a.shape[0]) / fps, a.sum(1) + 1e-30, color="k", lw=1)
    axes[1].set_ylabel("total activity")
    axes[1].set_xlabel("time (s)")
    fig.suptitle("Kernel activity during tracking of the test sequence (cf. paper fig. 2)")
    fig.tight_layout()
    with atomic_path(path) as tmp:  # the suffix is kept: matplotlib picks the format by it
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def plot_damping_sweep(path: Path, rows: Sequence[dict]) -> None:
    """Paper fig. 3: test error against the damping s of C = s·I."""
    plt = _plt()
    s = [r["s"] for r in rows]
    e = [r["test_error_deg"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(s, e, "o-", color="k")
    ax.set_xlabel("damping s (C = s I)")
    ax.set_ylabel("test RMS error (deg)")
    ax.grid(alpha=0.3)
    ax.set_title("Error against damping (cf. paper fig. 3)")
    fig.tight_layout()
    with atomic_path(path) as tmp:  # the suffix is kept: matplotlib picks the format by it
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def draw_skeleton_strip(path: Path, codec, x: Tensor, masks: Tensor, azimuth_deg: Tensor, camera,
                        frames: Sequence[int]) -> None:
    """Silhouettes with the recovered skeleton projected over them, side by side, as one PNG."""
    import cv2

    from torchsil.render.body import body_model, body_points
    from torchsil.render.camera import project
    from torchsil.render.silhouettes import standing_centre

    frames = [int(f) for f in frames]
    motion = codec.decode(x[frames].double().cpu(), camera_azimuth_deg=azimuth_deg[frames].double().cpu())
    pos = motion.joint_positions()  # [F, J, 3]
    body = body_model(codec.skeleton)  # the renders' framing (torchsil.render.dataset): standing centre, stature
    target = standing_centre(body_points(motion), body, codec.skeleton.up)
    uv, _ = project(pos, target, azimuth_deg[frames].double().cpu(), camera, codec.skeleton.up, body.stature)
    tiles = []
    scale = 2
    for i, f in enumerate(frames):
        m = masks[f].cpu().numpy().astype(np.uint8) * 200
        img = cv2.cvtColor(m, cv2.COLOR_GRAY2BGR)
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        p = (uv[i].numpy() * scale).round().astype(int)
        for j, par in enumerate(codec.skeleton.parents):
            if par >= 0:
                cv2.line(img, tuple(p[par]), tuple(p[j]), (40, 40, 230), 2, cv2.LINE_AA)
        for q in p:
            cv2.circle(img, tuple(q), 2, (0, 160, 255), -1, cv2.LINE_AA)
        cv2.putText(img, f"t={f}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(img)
    with atomic_path(path) as tmp:
        cv2.imwrite(str(tmp), np.concatenate(tiles, axis=1))


def plot_report(out: Path, *, codec, x_test: Tensor, estimates: Mapping[str, Tensor], joint, test_set, camera,
                sweep: Sequence[dict] = ()) -> list[Path]:
    """Write every plot of a training run into ``out``; return their paths."""
    out = Path(out)
    paths = [out / "fig5_tracks.png", out / "fig2_activity.png", out / "strip.png"]
    plot_tracks(paths[0], codec, x_test, {k: v for k, v in estimates.items() if k != "mean_pose"})
    plot_activity(paths[1], joint.activity)
    T = x_test.shape[0]
    frames = np.linspace(0, T - 1, 8).round().astype(int).tolist()
    draw_skeleton_strip(paths[2], codec, joint.x, test_set.masks, test_set.azimuth_deg, camera, frames)
    if sweep:
        paths.append(out / "fig3_damping.png")
        plot_damping_sweep(paths[-1], sweep)
    return paths
