"""Controllers against the paper's closed-form results; estimator; procedure."""

import numpy as np
import pytest

from nestedtag.guidance import (
    PAPER_HORIZONTAL,
    GainError,
    HorizontalController,
    HorizontalGains,
    Measurement,
    Mode,
    Procedure,
    ProcedureConfig,
    TargetEstimator,
    VerticalController,
    VerticalGains,
    closed_loop_matrix,
    design_horizontal,
)


def _routh_ok(k1, k2, k3, k4):
    return k2 * k1 - k4 > 0 and (k2 * k1 - k4) * k4 - k2**2 * k3 > 0


def test_routh_11_agrees_with_eigenvalues_of_Ac_18(rng):
    n_stable = 0
    for _ in range(2000):
        k = rng.uniform(0.05, 5, 4)
        stable = bool(np.all(np.linalg.eigvals(_Ac(*k)).real < 0))
        assert stable == _routh_ok(*k)
        n_stable += stable
        if _routh_ok(*k):
            g = HorizontalGains(*k)
            np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(closed_loop_matrix(g))),
                                       np.sort_complex(g.poles), atol=1e-6)
        else:
            with pytest.raises(GainError, match=r"gains violate \(11\)"):
                HorizontalGains(*k)
    assert 200 < n_stable < 1800  # both sides of (11) were exercised


def _Ac(k1, k2, k3, k4):
    return np.array([[0, 1, 0, 0], [-k1, -k2, -k3, -k4], [0, 0, 0, 1], [1, 0, 0, 0]], float)


def test_paper_gains_satisfy_11_and_have_its_poles():
    g = PAPER_HORIZONTAL
    np.testing.assert_allclose(np.sort_complex(g.poles), np.sort_complex(np.roots([1, 2, 2, 1, 0.5])))


@pytest.mark.parametrize("k, match", [
    ((2, 2, 0.5, 5), r"k2\*k1 - k4 = 2\*2 - 5 = -1 must be > 0"),
    ((2, 2, 2, 1), r"\(k2\*k1 - k4\)\*k4 - k2\^2\*k3"),
    ((0, 2, 0.5, 1), "k1 must be > 0"),
])
def test_bad_gains_name_the_inequality(k, match):
    with pytest.raises(GainError, match=match):
        HorizontalGains(*k)


def test_designer_places_poles():
    poles = [-1.0 + 0.5j, -1.0 - 0.5j, -2.0, -3.0]
    g = design_horizontal(poles)
    np.testing.assert_allclose(np.sort_complex(g.poles), np.sort_complex(poles), atol=1e-9)
    with pytest.raises(GainError, match="negative real parts"):
        design_horizontal([1, -1, -1, -1])


def _track(ctrl, v_boat, steps=6000, dt=0.01, q0=(5.0, -3.0), wind_acc=(0.0, 0.0)):
    q, p = np.array(q0), np.zeros(2)
    qd = np.zeros(2)
    for _ in range(steps):
        u = ctrl.step(q - qd, p, dt)
        p = p + (u + np.asarray(wind_acc)) * dt
        q = q + p * dt
        qd = qd + np.asarray(v_boat) * dt
    return q - qd


@pytest.mark.parametrize("form", ["internal-model", "pi"])
def test_tracks_a_moving_boat_to_zero_error_despite_a_constant_disturbance(form):
    """Theorem 1: e -> 0 for a constant-velocity boat; the internal model also absorbs wind."""
    ctrl = HorizontalController(design_horizontal(bandwidth_rad_s=1.0), form, max_accel_mps2=50)
    e = _track(ctrl, (1.2, 0.4), wind_acc=(0.3, -0.2))
    assert np.linalg.norm(e) < 1e-3


@pytest.mark.parametrize("form, slowest", [("internal-model", -0.107), ("pi", -0.5)])
def test_paper_gains_decay_at_the_slowest_pole_of_each_form(form, slowest):
    """(9) with the published gains decays as its pair at -0.107 +/- 0.636j; the PI form (24) as
    s^3 + k2 s^2 + k1 s + k4 = (s + 1)(s^2 + s + 1). The error envelope over one period, measured
    10 s and 30 s into a chase of a 1.2 m/s boat, falls at the slowest pole's real part."""
    pi_poles = np.roots([1, PAPER_HORIZONTAL.k2, PAPER_HORIZONTAL.k1, PAPER_HORIZONTAL.k4])
    expected = max(PAPER_HORIZONTAL.poles.real) if form == "internal-model" else max(pi_poles.real)
    assert expected == pytest.approx(slowest, abs=1e-3)
    ctrl = HorizontalController(PAPER_HORIZONTAL, form, max_accel_mps2=1e9)
    q, p, qd, dt, err = np.array([-9.0, -6.0]), np.zeros(2), np.zeros(2), 0.01, []
    for _ in range(4000):
        u = ctrl.step(q - qd, p, dt)
        p = p + u * dt
        q = q + p * dt
        qd = qd + np.array([1.2, 0.0]) * dt
        err.append(np.linalg.norm(q - qd))
    err = np.array(err)
    rate = np.log(err[3000:4000].max() / err[1000:2000].max()) / 20.0
    assert rate == pytest.approx(expected, rel=0.15)


def test_translation_invariant_unlike_9_as_printed():
    """Our form sees only e = q - q_d: the same flight wherever the world origin is. (9) as printed
    feeds the absolute q, so a boat 1 km from the origin gives a far worse transient."""
    g = design_horizontal(bandwidth_rad_s=1.0)

    def worst_error(offset, printed):
        ctrl = HorizontalController(g, max_accel_mps2=1e9)
        q, p, qd, dt, worst = np.array([offset + 5.0, 0.0]), np.zeros(2), np.array([offset, 0.0]), 0.01, 0.0
        for _ in range(3000):
            e = q - qd
            if printed:  # u = -[k1 k2] [q, p] - [k3 k4] xi_hat, with xi_hat driven by e (9)-(10)
                u = -g.k1 * q - g.k2 * p - g.k3 * ctrl.q_hat - g.k4 * ctrl.p_hat
                ctrl.q_hat, ctrl.p_hat = ctrl.q_hat + dt * ctrl.p_hat, ctrl.p_hat + dt * e
            else:
                u = ctrl.step(e, p, dt)
            p = p + u * dt
            q = q + p * dt
            qd = qd + np.array([1.2, 0.0]) * dt
            worst = max(worst, float(np.linalg.norm(q - qd)))
        return worst

    assert worst_error(0.0, False) == pytest.approx(worst_error(1000.0, False), rel=1e-9)
    assert worst_error(1000.0, True) > 50 * worst_error(0.0, False)


def test_anti_windup_keeps_saturated_recovery_short():
    def settle(limit_windup):
        ctrl = HorizontalController(design_horizontal(bandwidth_rad_s=1.0), max_accel_mps2=2.0)
        if not limit_windup:
            ctrl.max_accel_mps2 = 1e9  # no saturation in the controller, but the vehicle saturates
        q, p, dt = np.array([40.0, 0.0]), np.zeros(2), 0.01
        for k in range(8000):
            u = ctrl.step(q, p, dt)
            n = np.linalg.norm(u)
            u = u * min(1.0, 2.0 / n) if n > 0 else u
            p = p + u * dt
            q = q + p * dt
        return np.linalg.norm(q)
    assert settle(True) < 0.05
    assert settle(True) < settle(False)


def test_vertical_poles_and_limits():
    v = VerticalController(VerticalGains(1.0, 10.0), max_descent_mps=1.0, touchdown_speed_mps=0.3,
                           max_accel_mps2=100)
    # unsaturated it is (42): u = -k5 e' - k6 (k5 e + e') with poles -k5, -k6
    e, ed = 0.05, -0.02
    assert v.step(e, ed) == pytest.approx(-1.0 * ed - 10.0 * (1.0 * e + ed))
    # a high start is limited to the descent rate: the reference never asks for more
    u = v.step(10.0, -1.0)
    assert u == pytest.approx(0.0)
    # near the deck the braking profile sqrt(v_td^2 + 2 a e) limits the rate: 0.5 m/s at 0.1 m
    assert v.step(0.1, -1.0, target_e_z=-1.0) == pytest.approx(-10.0 * (-1.0 + 0.5))


def test_vertical_regulation_converges_to_the_heaving_deck():
    v = VerticalController(VerticalGains(1.0, 10.0), max_descent_mps=5, max_accel_mps2=100)
    qz, pz, dt = 3.0, 0.0, 0.005
    for k in range(8000):
        t = k * dt
        dz, vz, az = 0.2 * np.sin(t), 0.2 * np.cos(t), -0.2 * np.sin(t)
        u = v.step(qz - dz, pz - vz, 0.0, deck_acc=az)
        pz += u * dt
        qz += pz * dt
    assert abs(qz - 0.2 * np.sin(8000 * dt)) < 1e-3  # Theorem 2 with the deck's motion known


def test_estimator_fuses_late_measurements_where_they_belong(rng):
    """Delivered late and out of order, measurements give the very estimate in-order ones give."""
    truth = lambda t: np.array([1.2 * t, 0.5, 0.3])  # noqa: E731
    R = np.eye(3) * 0.01**2
    ms = [Measurement(t, truth(t) + rng.normal(0, 0.01, 3), R, "vision") for t in np.arange(0, 5, 0.05)]
    ms += [Measurement(t, truth(t)[:3] + rng.normal(0, 0.4, 3), np.eye(3) * 0.4**2, "gps")
           for t in np.arange(0.5, 5, 1.0)]
    in_order = TargetEstimator()
    for m in sorted(ms, key=lambda m: m.t):
        in_order.add(m)
    late = TargetEstimator()
    arrival = sorted(ms, key=lambda m: m.t + (0.3 if m.source == "gps" else rng.choice([0.0, 0.1, 0.2])))
    for m in arrival:
        late.add(m)
    np.testing.assert_allclose(late.state_at(5.0)[0], in_order.state_at(5.0)[0], atol=1e-9)
    np.testing.assert_allclose(late.state_at(5.0)[1], in_order.state_at(5.0)[1], atol=1e-9)
    np.testing.assert_allclose(in_order.state_at(5.0)[0], truth(5.0), atol=0.05)


def test_estimator_gates_outliers():
    est = TargetEstimator()
    R = np.eye(3) * 0.02**2
    for k in range(40):
        est.add(Measurement(k * 0.05, np.zeros(3), R, "vision"))
    assert not est.add(Measurement(2.0, np.array([3.0, 0, 0]), R, "vision"))
    assert est.rejected["vision"] == 1
    np.testing.assert_allclose(est.state_at(2.0)[0], 0, atol=0.01)


def test_procedure_two_steps_and_failsafes():
    p = Procedure()
    t = 0.0
    for _ in range(10):  # far away: track
        p.update(t, 5.0, 8.0, True, t, False)
        t += 0.05
    assert p.mode == Mode.TRACK
    for _ in range(30):  # inside sigma for more than the dwell time, pad locked
        sp = p.update(t, 1.0, 8.0, True, t, False)
        t += 0.05
    assert p.mode == Mode.DESCEND and sp.target_e_z < 0
    last = t
    for _ in range(15):  # lost for 0.75 s: hold
        sp = p.update(t, 0.2, 4.0, False, last, False)
        t += 0.05
    assert sp.max_descent == 0.0
    for _ in range(40):  # lost for 2.75 s: climb back toward the track height
        sp = p.update(t, 0.2, 4.0, False, last, False)
        t += 0.05
    assert sp.target_e_z == 8.0
    reasons = [tr.reason for tr in p.transitions]
    assert any("pad lost at 4.00 m" in r for r in reasons)
    # repeated losses abort to the safe height
    for _ in range(2):
        p.update(t, 0.2, 4.0, True, t, False)
        t += 0.05
        for _ in range(10):
            p.update(t, 0.2, 4.0, False, t - 1.0, False)
            t += 0.05
    assert p.mode == Mode.ABORT
    # below the commit height a short loss does not stop the landing
    q = Procedure()
    q.mode = Mode.DESCEND
    sp = q.update(0.0, 0.02, 0.2, False, -1.0, False)
    assert sp.max_descent is None and q.losses == 0
    sp = q.update(0.1, 0.02, -0.01, False, -1.0, True)
    assert q.mode == Mode.TOUCHDOWN


@pytest.mark.parametrize("every", [1, 2, 4])
def test_a_camera_slower_than_the_control_rate_still_locks_the_pad(every):
    """A fix on every 2nd or 4th tick (a 10 or 5 frames/s camera at 20 Hz, or a detector on its
    own thread): the lock counts fixes with no gap over lost_after_s, so the descent starts. It
    counted fixes on consecutive ticks, and such a camera never locked the pad. A gap longer than
    lost_after_s still starts the count again."""
    p = Procedure()
    t, last = 0.0, None
    for k in range(200):
        fix = k % every == 0
        last = t if fix else last
        p.update(t, 1.0, 8.0, fix, last, False)
        t += 0.05
        if p.mode == Mode.DESCEND:
            break
    assert p.mode == Mode.DESCEND, every
    assert t <= p.config.dwell_s + every * p.config.lock_frames * 0.05 + 0.1
    q = Procedure(ProcedureConfig(lock_frames=3))
    t = 0.0
    for k in range(60):  # a fix every 8th tick: 0.4 s apart, each gap a loss
        fix = k % 8 == 0
        last = t if fix else last
        q.update(t, 1.0, 8.0, fix, last, False)
        t += 0.05
    assert q.mode == Mode.TRACK


def test_nav_filter_averages_noise_and_follows_bias(rng):
    """White position noise is cut by the filter; a slow bias is followed; capture-time correction."""
    from nestedtag.guidance.navfilter import NavFilter

    nf = NavFilter(tau_s=1.0)
    dt, v = 0.05, np.array([1.2, 0.0, -0.3])
    errs, corr = [], {}
    for k in range(2000):
        t = k * dt
        q = v * t
        bias = np.array([0.5, 0.0, 0.0]) * min(t / 60.0, 1.0)  # 0.5 m over a minute
        q_nav = q + bias + 0.03 * rng.normal(size=3)
        qs = nf.update(t, q_nav, v + 0.03 * rng.normal(size=3), dt)
        corr[k] = qs - q_nav
        if k > 100:
            errs.append(qs - q - bias)
    errs = np.array(errs)
    assert np.std(errs[:, 1]) < 0.3 * 0.03  # white noise: cut by more than 3x
    assert abs(np.mean(errs[:, 0])) < 0.02  # the bias (8 mm/s) is followed, lag about tau * rate
    # the correction at a past tick is what that tick's filtered - raw was
    np.testing.assert_array_equal(nf.correction_at((2000 - 5) * dt + 0.01), corr[1995])  # nearest tick
    assert len(nf._hist) <= 41  # only history_s (2 s) of ticks is kept
    assert np.all(NavFilter().correction_at(0.0) == 0)
    # tau 0 passes the position through
    nf0 = NavFilter(tau_s=0.0)
    np.testing.assert_array_equal(nf0.update(0.0, np.ones(3), np.zeros(3), dt), np.ones(3))
    np.testing.assert_array_equal(nf0.update(0.05, 2 * np.ones(3), np.zeros(3), dt), 2 * np.ones(3))


def test_deck_motion_selects_42_or_the_pd_form_50():
    """With the deck rising, (42) regulates the relative velocity p_z - qd_z'; the PD form (50)
    ignores the deck's velocity. The two commands differ by k6 qd_z' (unsaturated)."""
    from dataclasses import replace

    from nestedtag.geometry.camera import R_BC_DOWNWARD
    from nestedtag.geometry.frames import rotation_enu_from_frd
    from nestedtag.guidance.loop import GuidanceLoop
    from nestedtag.guidance.presets import get_controller

    base = get_controller("tuned").guidance_config()
    base = replace(base, procedure=replace(base.procedure, sigma_m=10.0, retrack_m=20.0, dwell_s=0.0,
                                                       lock_frames=1))
    R_wb = rotation_enu_from_frd(0.0, 0.0, 0.0)
    u = {}
    for deck_motion in (True, False):
        loop = GuidanceLoop(replace(base, deck_motion=deck_motion, nav_filter_s=0.0), track_height_m=3.0,
                            deck_altitude_m=0.0)
        for k in range(60):  # 3 s of fixes of a deck rising at 0.4 m/s, the UAV 3 m above it
            t = 0.05 * k
            deck_z = 0.4 * t
            uav = np.array([0.0, 0.0, deck_z + 3.0])
            loop.add_vision(t, (R_wb @ R_BC_DOWNWARD).T @ np.array([0, 0, -3.0]), np.eye(3) * 1e-6, uav, R_wb,
                            R_BC_DOWNWARD, np.zeros(3))
            # descending relative to the deck at the rate limit: the law is then unsaturated
            out = loop.tick(t, uav, np.array([0.0, 0.0, 0.4 - base.max_descent_mps]), 0.05)
        assert out.mode == Mode.DESCEND
        u[deck_motion] = out.u[2]
        vd = loop.estimator.state_at(t)[1][2]
    assert vd == pytest.approx(0.4, abs=0.05)
    assert u[True] - u[False] == pytest.approx(base.vertical.k6 * vd, rel=0.05)
