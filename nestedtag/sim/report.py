"""A simulated landing's summary as text for people (``nestedtag land``, ``make demo``)."""

from __future__ import annotations

__all__ = ["format_landing"]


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
