"""The paper's figures from a simulated landing: Fig. 5 (3-D trajectories) and Fig. 7 (errors)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nestedtag.io import pyplot, save_figure

from .world import SimResult

__all__ = ["plot_trajectories", "plot_errors", "plot_campaign"]


def _phase_masks(res: SimResult):
    mode = np.array(res.log["mode"])
    return mode == "TRACK", mode != "TRACK"


def plot_trajectories(res: SimResult, path: str | Path) -> Path:
    """Fig. 5: UAV (black: step 1 GPS tracking, red: step 2 visual landing) and ASV (dashed)."""
    plt = pyplot()
    q, qd = res.log["q"], res.log["qd"]
    track, land = _phase_masks(res)
    fig = plt.figure(figsize=(7, 5.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*q[track].T, color="black", lw=1.6, label="UAV, step 1: GPS tracking")
    ax.plot(*q[land].T, color="tab:red", lw=1.6, label="UAV, step 2: visual landing")
    ax.plot(*qd.T, color="tab:red", ls="--", lw=1.0, label="ASV landing pad")
    ax.scatter(*q[0], color="black", s=20)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    s = res.summary
    ax.set_title(f"{s['scenario']} / {s['controller']}: touchdown {s['touchdown_time_s']} s, "
                 f"error {s['touchdown_error_m']} m", fontsize=9)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def plot_errors(res: SimResult, path: str | Path, sigma_m: float = 1.5) -> Path:
    """Fig. 7: e_x, e_y, e_z = q - q_d against time, the switch to step 2 marked."""
    plt = pyplot()
    t, e = res.log["t"], res.log["q"] - res.log["qd"]
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    track, _ = _phase_masks(res)
    t_switch = t[np.argmin(track)] if (~track).any() else None
    for ax, k, name in zip(axes, range(3), ("e_x (m)", "e_y (m)", "e_z (m)")):
        ax.plot(t, e[:, k], color="tab:blue", lw=1.4)
        ax.axhline(0, color="0.6", lw=0.8)
        if t_switch is not None:
            ax.axvline(t_switch, color="tab:red", ls="--", lw=0.9)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    if t_switch is not None:
        axes[0].text(t_switch, axes[0].get_ylim()[1], f" step 2 at {t_switch:.1f} s", color="tab:red",
                     va="top", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    horiz = np.linalg.norm(e[:, :2], axis=1)
    inside = np.nonzero(horiz <= sigma_m)[0]
    fig.suptitle(f"relative position errors; ||e_xy|| <= {sigma_m} m from "
                 f"{t[inside[0]]:.1f} s" if inside.size else "relative position errors", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def plot_campaign(summaries: list[dict], path: str | Path) -> Path:
    plt = pyplot()
    err = [s["touchdown_error_m"] for s in summaries if s["touchdown_error_m"] is not None]
    tt = [s["touchdown_time_s"] for s in summaries if s["touchdown_time_s"] is not None]
    sp = [s["touchdown_speed_mps"] for s in summaries if s["touchdown_speed_mps"] is not None]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    for ax, v, name, limit in ((axes[0], np.array(err) * 100, "touchdown error (cm)", 10),
                               (axes[1], tt, "touchdown time (s)", None),
                               (axes[2], sp, "touchdown speed (m/s)", 0.7)):
        ax.hist(v, bins=25, color="tab:blue", alpha=0.8)
        if limit is not None:
            ax.axvline(limit, color="tab:red", ls="--", lw=1)
        ax.set_xlabel(name)
    axes[0].set_ylabel("runs")
    fig.suptitle(f"{len(summaries)} runs, {sum(s['landed'] for s in summaries)} landed", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)
