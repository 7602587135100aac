"""The simulator: deterministic by seed, lands in the paper's scenario, camera in the loop (slow)."""

from dataclasses import replace

import numpy as np
import pytest

from nestedtag.cli import main
from nestedtag.guidance.presets import get_controller
from nestedtag.sim import get_scenario, simulate
from nestedtag.sim.campaign import campaign_summary, run_campaign


def _fast(name):
    return replace(get_scenario(name), camera_in_loop=False)


def test_same_seed_same_flight():
    a = simulate(_fast("rough"), get_controller("tuned"), seed=4)
    b = simulate(_fast("rough"), get_controller("tuned"), seed=4)
    assert a.summary == b.summary
    assert np.array_equal(a.log["q"], b.log["q"])


def test_tuned_lands_in_the_paper_scenario():
    s = simulate(_fast("paper"), get_controller("tuned"), seed=0).summary
    assert s["landed"] and s["touchdown_error_m"] < 0.10 and s["touchdown_time_s"] < 30
    assert [t["to"] for t in s["transitions"]] == ["DESCEND", "TOUCHDOWN"]


def test_campaign_summary_counts():
    runs = run_campaign(_fast("calm"), get_controller("tuned"), runs=4, jobs=1, progress=False)
    assert [r["seed"] for r in runs] == [0, 1, 2, 3]
    # one run pushed off the pad and one that never landed: the summary must count both
    runs[1] = dict(runs[1], touchdown_error_m=0.25)
    runs[2] = dict(runs[2], landed=False, failure="timeout", touchdown_time_s=None, touchdown_error_m=None,
                   touchdown_speed_mps=None)
    s = campaign_summary(runs)
    assert s["runs"] == 4 and s["success_rate"] == 0.5 and s["landed_rate"] == 0.75
    assert s["failures"] == {"touchdown error over 0.1 m": 1, "timeout": 1}
    assert s["touchdown_time_s"]["p50"] == np.percentile([runs[k]["touchdown_time_s"] for k in (0, 1, 3)], 50)


@pytest.mark.slow
def test_land_cli_refuses_what_it_does_not_know(capsys):
    """A landing through the CLI, JSON and MCAP: test_flightdata.test_land_cli_json_and_mcap."""
    with pytest.raises(SystemExit):
        main(["land", "--bogus"])
    assert main(["land", "--sim", "--scenario", "stormy"]) == 2
    assert "unknown scenario 'stormy'" in capsys.readouterr().err


@pytest.mark.slow
def test_camera_in_the_loop_landing(tmp_path):
    """The whole chain: renderer -> detector -> estimator -> controllers -> vehicle."""
    res = simulate(get_scenario("paper"), get_controller("tuned"), seed=1)
    s = res.summary
    assert s["landed"] and s["touchdown_error_m"] < 0.10 and s["vision_frames"] > 50
    from nestedtag.sim.plots import plot_errors, plot_trajectories

    assert plot_trajectories(res, tmp_path / "f5.png").stat().st_size > 10000
    assert plot_errors(res, tmp_path / "f7.png").stat().st_size > 10000


def test_autopilot_gains_tolerate_the_inner_loop_lag_tuned_does_not():
    """A real autopilot achieves the commanded acceleration ~0.4 s late (ArduPilot SITL): the
    "tuned" gains oscillate about the boat; the "autopilot" preset's, designed for the lag, land."""
    sc = _fast("autopilot")
    tuned = [simulate(sc, get_controller("tuned"), seed=k).summary for k in range(3)]
    # measured: seed 1 never lands, seeds 0 and 2 touch down 10 and 24 cm off
    assert not all(s["landed"] and s["touchdown_error_m"] < 0.05 for s in tuned)
    for seed in range(3):
        s = simulate(sc, get_controller("autopilot"), seed=seed).summary
        assert s["landed"] and s["touchdown_error_m"] < 0.05 and s["touchdown_speed_mps"] < 0.5
