"""Neurodynamic PnP (31)-(37) against cv2.solvePnP and ground truth; covariance; ambiguity; bad input."""

import cv2
import numpy as np
import pytest

from nestedtag.geometry.camera import Camera
from nestedtag.geometry.pnp import PnPConfig, camera_position_in_pad, refine_pose, reprojection_rms, solve_pnp
from nestedtag.geometry.so3 import angle_between, rotvec_from_rotation
from nestedtag.scene.views import look_at

K = Camera.default().K


def _view(rng, spec, h, layers=(0,), noise=0.0, tilt=25.0):
    az = rng.uniform(0, 2 * np.pi)
    off = h * np.tan(np.radians(rng.uniform(0, tilt)))
    R, t = look_at((off * np.cos(az), off * np.sin(az), h), (rng.uniform(-.05, .05) * h, 0, 0),
                   up_p=(np.cos(az), np.sin(az), 0))
    obj = np.concatenate([spec.layers[k].corners_m for k in layers])
    img = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, K, None)[0].reshape(-1, 2)
    return obj, img + rng.normal(0, noise, img.shape), R, t


def test_exact_corners_give_exact_pose(rng, spec):
    for h, layers in [(8.0, (0,)), (2.0, (0, 1)), (0.6, (1, 2))]:
        obj, img, R, t = _view(rng, spec, h, layers)
        res = solve_pnp(obj, img, K)
        assert res.converged and res.reproj_px < 1e-6
        np.testing.assert_allclose(res.t_cp, t, atol=1e-6 * h)
        assert angle_between(res.R_cp, R) < 1e-7


@pytest.mark.parametrize("layers", [(0,), (0, 1), (0, 1, 2)])
def test_reaches_cv2_iterative_minimum(rng, spec, layers):
    for _ in range(20):
        obj, img, _, _ = _view(rng, spec, rng.uniform(0.8, 10), layers, noise=0.5)
        res = solve_pnp(obj, img, K)
        _, rv, tv = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        ref = reprojection_rms(obj, img, K, cv2.Rodrigues(rv)[0], tv)
        # measured over seeds 0-59 (1200 views per layer set): at most 1.15e-3 px above ITERATIVE's
        # minimum (single layer, a flat valley where the scale-free final step stops early)
        assert reprojection_rms(obj, img, K, res.R_cp, res.t_cp) <= ref + 2e-3
        # the last Gauss-Newton step is taken on the quadratic model (PnPConfig.final_step): the
        # reported RMS is that model's, documented exact to 1e-3 px (measured over 40 seeds x 60
        # views: within 4.3e-4 px of the RMS re-evaluated at the returned pose)
        assert abs(reprojection_rms(obj, img, K, res.R_cp, res.t_cp) - res.reproj_px) < 1e-3


def test_reaches_cv2_iterative_minimum_on_noisy_small_tags(rng, spec):
    """Far, tiny, noisy tags: both IPPE seeds are poor and either may converge lower.

    The second seed is only partly integrated (skipped or predicted); this pins that
    shortcut to the minimum, measuring both poses with the same function.
    """
    edge_on = np.array([[777.071, 369.077], [800.577, 339.297], [845.842, 293.366], [818.216, 321.638]])
    cases = [(spec.layers[0].corners_m, edge_on)]  # nearly collinear: seed errors 1e5 and 5e5 px^2
    for _ in range(300):
        obj, img, _, _ = _view(rng, spec, rng.uniform(4, 32), (0,), noise=rng.choice([1.0, 2.0, 3.0]), tilt=30)
        cases.append((obj, img))
    for obj, img in cases:
        res = solve_pnp(obj, img, K)
        _, rv, tv = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        ref = reprojection_rms(obj, img, K, cv2.Rodrigues(rv)[0], tv)
        assert reprojection_rms(obj, img, K, res.R_cp, res.t_cp) <= ref + 1e-3


def test_plain_gradient_flow_reaches_the_same_minimum(rng, spec):
    """(34) with M = I, small steps: the paper's flow converges where Gauss-Newton does."""
    obj, img, _, _ = _view(rng, spec, 1.5, (0, 1), noise=0.5)
    gn = solve_pnp(obj, img, K)
    for integrator in ("euler", "rk4"):
        cfg = PnPConfig(flow="gradient", eps=0.01, integrator=integrator, max_steps=100000, tol_step=1e-11)
        flow = solve_pnp(obj, img, K, cfg)
        assert flow.converged
        assert abs(flow.reproj_px - gn.reproj_px) < 1e-4  # GN stops at tol_step 1e-5
        np.testing.assert_allclose(flow.t_cp, gn.t_cp, atol=1e-5)


def test_eps_scales_the_step_not_the_result(rng, spec):
    """The flow (34) from a start away from the minimum: a larger eps takes more steps of dt to
    the same minimum (from an IPPE seed both may need a single step)."""
    obj, img, R, t = _view(rng, spec, 3.0, (0,), noise=0.3)
    r0 = cv2.Rodrigues(R)[0].ravel() + rng.normal(0, 0.05, 3)
    t0 = t * (1 + rng.uniform(-0.05, 0.05))
    xa, Va, _, steps_a, ok_a = refine_pose(obj, img, K, r0, t0, PnPConfig(eps=1.0))
    xb, Vb, _, steps_b, ok_b = refine_pose(obj, img, K, r0, t0, PnPConfig(eps=4.0, dt=1.0, max_steps=200))
    assert ok_a and ok_b and steps_b > steps_a
    np.testing.assert_allclose(xa[3:], xb[3:], atol=1e-4)


# (lower, upper) bound of predicted / empirical variance, from seeds 0-29 (300 solves each): single
# layer 0.48-1.29, three layers 0.76-1.25, two layers 0.76-1.28
@pytest.mark.parametrize("layers, sigma, h, lo, hi", [((0,), 0.5, 4.0, 0.4, 2.0), ((0, 1, 2), 0.5, 1.0, 0.6, 1.6),
                                                      ((0, 1), 1.0, 2.0, 0.6, 1.6)])
def test_covariance_matches_scatter(rng, spec, layers, sigma, h, lo, hi):
    obj, img0, R, t = _view(rng, spec, h, layers, noise=0.0)
    cfg = PnPConfig(pixel_sigma=sigma)
    x, covs = [], []
    for _ in range(300):
        res = solve_pnp(obj, img0 + rng.normal(0, sigma, img0.shape), K, cfg, prior_R=R)
        d = rotvec_from_rotation(res.R_cp @ R.T)  # rotation error in the camera frame
        x.append(np.concatenate([d, res.t_cp]))
        covs.append(res.cov)
    emp = np.mean((np.array(x) - np.concatenate([np.zeros(3), t])) ** 2, axis=0)
    pred = np.diag(np.mean(covs, axis=0))
    ratio = pred / emp
    assert np.all((ratio > lo) & (ratio < hi)), ratio


def test_planar_ambiguity_resolved_by_prior(rng, spec):
    """Almost head-on at range: both IPPE twins fit; the previous pose picks the right one."""
    # a 48 cm tag about 25 px wide, seen 8 deg off vertical. Over seeds 0-29 the median ratio
    # was at most 1.99, at least 17 % of free solves took the wrong twin, and the prior cut the
    # mean rotation error to at most 0.74 of the free one
    h, tilt = 20.0, np.radians(8)
    R, t = look_at((h * np.tan(tilt), 0, h), (0, 0, 0))
    obj = spec.layers[0].corners_m
    clean = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, K, None)[0].reshape(-1, 2)
    free_err, tracked_err, ratios = [], [], []
    for _ in range(60):
        img = clean + rng.normal(0, 0.2, clean.shape)
        free = solve_pnp(obj, img, K)
        tracked = solve_pnp(obj, img, K, prior_R=R)
        free_err.append(angle_between(free.R_cp, R))
        tracked_err.append(angle_between(tracked.R_cp, R))
        ratios.append(free.ambiguity)
    assert np.median(ratios) < 3.0  # reported as ambiguous
    assert np.all(np.array(tracked_err) <= np.array(free_err) + 1e-9)
    flipped = np.array(free_err) > 2 * np.array(tracked_err) + 0.05
    assert flipped.mean() > 0.1  # without a prior the wrong twin often wins: the test can fail
    assert np.mean(tracked_err) < 0.85 * np.mean(free_err)


def test_relative_position_36_37(rng):
    cam_pos = np.array([0.4, -0.3, 5.0])
    R, t = look_at(cam_pos, (0.1, 0, 0))
    np.testing.assert_allclose(camera_position_in_pad(R, t), cam_pos, atol=1e-12)
    np.testing.assert_allclose(camera_position_in_pad(R, t), -R.T @ t, atol=1e-12)


@pytest.mark.parametrize("obj, img, match", [
    (np.zeros((3, 3)), np.zeros((3, 2)), "need N >= 4"),
    (np.zeros((4, 3)), np.zeros((5, 2)), "need N >= 4 matching points"),
    (np.array([[0, 0, 1.0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]), np.ones((4, 2)), "planar with z = 0"),
])
def test_bad_input(obj, img, match):
    with pytest.raises(ValueError, match=match):
        solve_pnp(obj, img, K)


@pytest.mark.parametrize("kw, match", [({"flow": "newton"}, "flow must be"), ({"eps": 0}, "eps must be > 0"),
                                       ({"integrator": "rk2"}, "integrator must be")])
def test_config_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        PnPConfig(**kw)
