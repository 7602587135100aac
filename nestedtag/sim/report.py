"""A simulated landing for people: its summary as text (``nestedtag land``, ``make demo``) and the
whole flight as a Foxglove-ready MCAP (``nestedtag land --sim --mcap``)."""

from __future__ import annotations

import numpy as np

__all__ = ["format_landing", "write_flight_mcap"]


def format_landing(s: dict) -> str:
    lines = [f"scenario {s['scenario']}, controller {s['controller']}, seed {s['seed']}: "
             + ("LANDED" if s["landed"] else f"NOT LANDED ({s['failure']})")]
    for k in ("time_to_sigma_s", "touchdown_time_s", "touchdown_error_m", "touchdown_speed_mps",
              "max_descent_mps", "vision_frames"):
        lines.append(f"  {k:22s} {s[k]}")
    lines.append("  transitions:")
    for tr in s["transitions"]:
        lines.append(f"    {tr['t']:7.2f} s  {tr['frm']} -> {tr['to']}: {tr['reason']}")
    return "\n".join(lines)


def write_flight_mcap(res, path) -> dict:
    """The flight of a :class:`~nestedtag.sim.world.SimResult` per control tick: ``/tf`` world -> uav
    and world -> pad (``foxglove.FrameTransform``), the estimated pad (``/pad/estimate``,
    ``foxglove.PoseInFrame``), the set-point and the state machine (``/guidance``, JSON), each
    transition as a ``foxglove.Log`` on ``/transitions``, and the summary. Returns message counts."""
    from nestedtag.foxglove import FoxgloveWriter

    log = res.log
    with FoxgloveWriter(path) as fw:
        for k, t in enumerate(log["t"]):
            t = float(t)
            fw.frame_transform("/tf", t, "world", "uav", log["q"][k], log["R_wb"][k])
            fw.frame_transform("/tf", t, "world", "pad", log["qd"][k], log["R_wp"][k])
            est = log["qd_est"][k]
            if np.all(np.isfinite(est)):
                fw.pose("/pad/estimate", t, "world", est, np.eye(3))
            q, qd = log["q"][k], log["qd"][k]
            fw.json("/guidance", t, {"mode": log["mode"][k], "u_enu": np.round(log["u"][k], 5).tolist(),
                                     "horizontal_error_m": round(float(np.linalg.norm((q - qd)[:2])), 4),
                                     "relative_height_m": round(float(q[2] - qd[2]), 4),
                                     "vision": bool(log["vision"][k])}, "nestedtag.GuidanceTick")
        for tr in res.summary["transitions"]:
            fw.log("/transitions", float(tr["t"]), f"{tr['frm']} -> {tr['to']}: {tr['reason']}")
        t_end = float(log["t"][-1]) if len(log["t"]) else 0.0
        fw.json("/summary", t_end, res.summary, "nestedtag.LandingSummary")
        fw.metadata("nestedtag.summary", res.summary)
        return dict(fw.counts)
