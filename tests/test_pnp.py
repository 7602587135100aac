"""Neurodynamic PnP (31)-(37) against cv2.solvePnP and ground truth; covariance; ambiguity; bad input."""

import cv2
import numpy as np
import pytest

from nestedtag.bench.detector import _tilted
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


def test_far_single_layer_twins_are_reported_and_covered(rng, spec):
    """One small far layer (18-32 m, ~25 px) is a coin flip between the planar twins: the pose
    must say so (twin_prob) and its covariance must cover the wrong twin's 20-58 deg error.
    The error ratio alone said "not ambiguous" (>= 3) for 35 % of the wrong-twin views: at the
    noise floor the ratio of two tiny errors means nothing."""
    from nestedtag.geometry.pnp import ippe_square_inputs

    ours, ippe, wrong = [], [], 0
    for _ in range(100):
        obj, img, R, t = _view(rng, spec, rng.uniform(18, 32), (0,), noise=0.3, tilt=30)
        res = solve_pnp(obj, img, K)
        _, rv, _ = cv2.solvePnP(*ippe_square_inputs(img, spec.layers[0].tag_size_m), K, None,
                                flags=cv2.SOLVEPNP_IPPE_SQUARE)
        ours.append(np.degrees(angle_between(res.R_cp, R)))
        ippe.append(np.degrees(angle_between(cv2.Rodrigues(rv)[0], R)))
        if ours[-1] > 15:  # the other twin
            wrong += 1
            d = rotvec_from_rotation(R @ res.R_cp.T)
            # seeds 0-29 (100 views each): twin_prob >= 0.30 on every wrong twin, squared
            # Mahalanobis distance <= 9.2 (the 99 % ellipsoid of 3 dof is 11.34)
            assert res.twin_prob > 0.1, (res.twin_prob, res.ambiguity)
            assert d @ np.linalg.solve(res.cov[:3, :3], d) < 11.34
    assert wrong > 20  # the case is exercised: about half the views take the wrong twin
    # the same corners through IPPE_SQUARE: p95 rotation error at most 1.17 deg apart (seeds 0-29)
    assert np.percentile(ours, 95) <= np.percentile(ippe, 95) + 2.0


def test_the_vehicle_attitude_breaks_the_far_single_layer_tie(rng, spec):
    """The same coin flip with the world's up from the vehicle's attitude (prior_up, off the
    pad's normal by up to 5 deg of deck roll and attitude error): the twin whose normal points
    up wins, and the wrong-twin views (a third without it) all but go."""
    free_wrong, up_wrong, errs = 0, 0, []
    for _ in range(100):
        obj, img, R, t = _view(rng, spec, rng.uniform(18, 32), (0,), noise=0.3, tilt=30)
        free = solve_pnp(obj, img, K)
        res = solve_pnp(obj, img, K, prior_up=_tilted(R[:, 2], 5.0, rng))
        free_wrong += np.degrees(angle_between(free.R_cp, R)) > 20
        errs.append(np.degrees(angle_between(res.R_cp, R)))
        up_wrong += errs[-1] > 20  # the wrong twin is 20-58 deg off; noise alone reaches 17 deg here
    assert free_wrong > 15  # the tie is there to break (seeds 0-6 and 12345: 25-41 of 100)
    assert up_wrong <= 4, up_wrong  # the same seeds: 0-2
    # the prior decides only twins more than 2 up_tol_deg (20 deg) apart: there, one that points
    # at the other twin's normal takes the other twin; closer twins stay with the corners' choice
    decided = kept = 0
    for _ in range(200):
        obj, img, R, t = _view(rng, spec, rng.uniform(18, 32), (0,), noise=0.3, tilt=30)
        free = solve_pnp(obj, img, K)
        if free.R_twin is None:
            continue
        other = solve_pnp(obj, img, K, prior_up=free.R_twin[:, 2])
        # the normals' angle; R_twin may be the unintegrated seed, so margins either side of 20 deg
        apart = np.degrees(np.arccos(np.clip(free.R_twin[:, 2] @ free.R_cp[:, 2], -1, 1)))
        if apart > 24.0:
            assert angle_between(other.R_cp, free.R_twin) < np.radians(3.0), apart
            decided += 1
        elif apart < 16.0:
            assert angle_between(other.R_cp, free.R_cp) < np.radians(3.0), apart
            kept += 1
    assert decided > 20 and kept >= 2, (decided, kept)  # seeds 0-6 and 12345: 150-170 and 4-9


@pytest.mark.parametrize("up", [[0, 0], [0, 0, 0], [np.nan, 0, 1]])
def test_bad_prior_up(spec, up):
    obj, img, _, _ = _view(np.random.default_rng(0), spec, 5.0)
    with pytest.raises(ValueError, match="prior_up must be 3 finite values"):
        solve_pnp(obj, img, K, prior_up=up)


def test_integer_weights_are_repeated_corners(rng, spec):
    """Weight 3 on a corner is that corner three times: the weighted minimum is cv2 ITERATIVE's on
    the repeated points (a reference we did not write)."""
    for _ in range(20):
        obj, img, _, _ = _view(rng, spec, rng.uniform(0.8, 6), (0, 1), noise=0.7)
        w = np.repeat(rng.permutation([1, 2, 3, 4])[:2], 4)  # unequal: equal weights are the plain V
        res = solve_pnp(obj, img, K, weights=w)
        rep = np.repeat(np.arange(len(w)), w)
        _, rv, tv = cv2.solvePnP(obj[rep], img[rep], K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        ref = reprojection_rms(obj[rep], img[rep], K, cv2.Rodrigues(rv)[0], tv)
        assert reprojection_rms(obj[rep], img[rep], K, res.R_cp, res.t_cp) <= ref + 2e-3
        np.testing.assert_allclose(res.t_cp, tv.ravel(), atol=2e-4 * np.linalg.norm(tv))
        # reproj_px is the plain RMS over the corners given, whatever the weights
        assert abs(res.reproj_px - reprojection_rms(obj, img, K, res.R_cp, res.t_cp)) < 1e-6
        same = solve_pnp(obj, img, K, weights=np.full(len(w), 2.5))
        np.testing.assert_allclose(same.t_cp, solve_pnp(obj, img, K).t_cp, atol=1e-12)


def test_weighted_covariance_matches_scatter(rng, spec):
    """Corner noise sigma / sqrt(w / max w), as the weights say: the covariance is that scatter's
    (seeds 0-9 gave predicted / empirical variance 0.85-1.25)."""
    obj, img0, R, t = _view(rng, spec, 1.5, (0, 1), noise=0.0)
    w = np.repeat([1.0, 0.2], 4)
    sig = 0.4 / np.sqrt(w)
    x, covs = [], []
    for _ in range(300):
        res = solve_pnp(obj, img0 + rng.normal(0, 1, img0.shape) * sig[:, None], K, PnPConfig(pixel_sigma=0.4),
                        prior_R=R, weights=w)
        x.append(np.concatenate([rotvec_from_rotation(res.R_cp @ R.T), res.t_cp]))
        covs.append(res.cov)
    ratio = np.diag(np.mean(covs, axis=0)) / np.mean((np.array(x) - np.concatenate([np.zeros(3), t])) ** 2, axis=0)
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio


@pytest.mark.parametrize("w", [np.ones(3), np.array([1, 1, 0, 1.0]), np.array([1, 1, np.nan, 1])])
def test_bad_weights(spec, w):
    with pytest.raises(ValueError, match="weights must be 4 finite values > 0"):
        solve_pnp(spec.layers[0].corners_m, np.array([[0, 0], [10, 0], [10, 10], [0, 10.0]]), K, weights=w)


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


def test_reprojection_rms_matches_cv2_project_points(rng, spec):
    """The RMS is over the corners of the solver's own projection (cv2.projectPoints), with a skew
    term in K as well (projectPoints does not apply it, nor does the RMS)."""
    obj, img, R, t = _view(rng, spec, rng.uniform(1, 20), layers=(0, 1), noise=0.7)
    skewed = K.copy()
    skewed[0, 1] = 3.0
    for k in (K, skewed):
        proj = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, k, None)[0].reshape(-1, 2)
        ref = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))
        assert reprojection_rms(obj, img, k, R, t) == pytest.approx(ref, rel=1e-9)
