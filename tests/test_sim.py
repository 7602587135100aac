"""The simulator: deterministic by seed, lands in the paper's scenario, camera in the loop (slow)."""

from dataclasses import replace

import numpy as np
import pytest

from nestedtag.cli import main
from nestedtag.geometry.frames import (
    enu_from_ned,
    euler_from_rotation_ned_frd,
    ned_from_enu,
    pad_position_in_world,
    rotation_enu_from_frd,
)
from nestedtag.guidance.presets import get_controller
from nestedtag.sim import get_scenario, simulate
from nestedtag.sim.campaign import campaign_summary, run_campaign
from nestedtag.sim.vehicles import attitude_from_accel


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
    s = campaign_summary(runs)
    assert s["runs"] == 4 and 0 <= s["success_rate"] <= 1 and s["touchdown_time_s"]["p50"] > 0


def test_frames_pinned():
    # NED <-> ENU
    np.testing.assert_allclose(enu_from_ned([1, 2, 3]), [2, 1, -3])
    np.testing.assert_allclose(ned_from_enu(enu_from_ned([1, 2, 3])), [1, 2, 3])
    # yaw 90 deg (nose east): body x is world east, body z down is world -z
    R = rotation_enu_from_frd(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    angles = (0.1, -0.2, 0.3)
    from nestedtag.geometry.frames import rotation_ned_from_frd

    np.testing.assert_allclose(euler_from_rotation_ned_frd(rotation_ned_from_frd(*angles)), angles)
    # hover attitude from zero acceleration is level; accelerating east tilts the nose... down-east
    Rh = attitude_from_accel(np.zeros(3), 0.0)
    np.testing.assert_allclose(Rh @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    Ra = attitude_from_accel(np.array([2.0, 0, 0]), 0.0)
    assert (Ra @ [0, 0, -1])[0] > 0  # thrust leans east
    # q_d = tau_c + q: a pad 5 m straight below a level downward camera
    from nestedtag.geometry.camera import R_BC_DOWNWARD

    qd = pad_position_in_world(np.array([10.0, 20, 5]), Rh, R_BC_DOWNWARD, np.zeros(3), np.array([0, 0, 5.0]))
    np.testing.assert_allclose(qd, [10, 20, 0], atol=1e-12)


def test_land_cli_json(capsys, tmp_path):
    rc = main(["land", "--sim", "--scenario", "calm", "--controller", "paper", "--json"])
    assert rc in (0, 1)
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
