"""Monte Carlo campaigns over seeds, in parallel processes."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from nestedtag.guidance.presets import ControllerPreset

from .scenarios import Scenario
from .world import simulate

__all__ = ["run_campaign", "campaign_summary"]


def _one(args):
    scenario, controller, seed = args
    return simulate(scenario, controller, seed).summary


def run_campaign(scenario: Scenario, controller: ControllerPreset, runs: int, jobs: int = 1,
                 first_seed: int = 0, progress: bool = True) -> list[dict]:
    """``runs`` landings with seeds first_seed.., each drawing wind, waves, noise and the start."""
    scenario = replace(scenario, randomize=True)
    tasks = [(scenario, controller, first_seed + i) for i in range(runs)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=runs, desc=f"campaign {scenario.name}", unit="run")
    out = []
    if jobs <= 1:
        for t in tasks:
            out.append(_one(t))
            if bar:
                bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for s in ex.map(_one, tasks):
                out.append(s)
                if bar:
                    bar.update(1)
    if bar:
        bar.close()
    return out


def campaign_summary(summaries: list[dict], success_m: float = 0.10) -> dict:
    n = len(summaries)
    ok = [s for s in summaries if s["landed"] and s["touchdown_error_m"] <= success_m]
    td = [s for s in summaries if s["touchdown_time_s"] is not None]

    def pct(key):
        v = [s[key] for s in td]
        return {f"p{p}": float(np.percentile(v, p)) for p in (50, 90, 95, 99)} if v else None

    failures: dict[str, int] = {}
    for s in summaries:
        if not (s["landed"] and s["touchdown_error_m"] <= success_m):
            reason = s["failure"] or f"touchdown error over {success_m} m"
            failures[reason] = failures.get(reason, 0) + 1
    return {
        "runs": n,
        "success_rate": len(ok) / n if n else 0.0,
        "landed_rate": sum(s["landed"] for s in summaries) / n if n else 0.0,
        "touchdown_time_s": pct("touchdown_time_s"),
        "touchdown_error_m": pct("touchdown_error_m"),
        "max_touchdown_speed_mps": max((s["touchdown_speed_mps"] for s in td), default=None),
        "failures": failures,
        "seeds": [summaries[0]["seed"], summaries[-1]["seed"]] if n else [],
    }
