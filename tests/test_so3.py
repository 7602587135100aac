"""Rotations (32)-(35): exp against OpenCV's Rodrigues, log as its inverse at every angle, J_l."""

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nestedtag.geometry.so3 import angle_between, hat, left_jacobian, rotation_from_rotvec, rotvec_from_rotation

unit = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 1e-3).map(
    lambda v: np.asarray(v) / np.linalg.norm(v))


def test_hat_is_cross(rng):
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(hat(a) @ b, np.cross(a, b))


def test_exp_matches_rodrigues(rng):
    for chi in [*rng.normal(size=(20, 3)), np.zeros(3), np.array([1e-10, 0, 0])]:
        R = rotation_from_rotvec(chi)
        np.testing.assert_allclose(R, cv2.Rodrigues(chi)[0], atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def _same_rotvec_error(v, back):
    """Distance between rotation vectors, where at pi the axis and its opposite are one rotation."""
    err = np.linalg.norm(back - v)
    if np.linalg.norm(v) > np.pi - 1e-6:
        err = min(err, np.linalg.norm(back + v))
    return err


@settings(max_examples=400, deadline=None)
@given(axis=unit, angle=st.floats(0.0, np.pi))
def test_log_inverts_exp_at_every_angle(axis, angle):
    v = angle * axis
    assert _same_rotvec_error(v, rotvec_from_rotation(rotation_from_rotvec(v))) < 1e-9


@settings(max_examples=400, deadline=None)
@given(axis=unit, gap=st.floats(1e-12, 2e-3))
def test_log_near_pi_with_any_axis(axis, gap):
    """Near a half turn the skew part vanishes; a random axis (not one on a coordinate axis)
    must come back from the symmetric part."""
    v = (np.pi - gap) * axis
    assert _same_rotvec_error(v, rotvec_from_rotation(rotation_from_rotvec(v))) < 1e-9


def test_left_jacobian_numerically(rng):
    for chi in rng.normal(size=(5, 3)):
        J = left_jacobian(chi)
        R = rotation_from_rotvec(chi)
        for k in range(3):
            d = np.zeros(3)
            d[k] = 1e-7
            dR = rotation_from_rotvec(chi + d) @ R.T  # = exp(J d)
            np.testing.assert_allclose(rotvec_from_rotation(dR) / 1e-7, J[:, k], atol=1e-5)


def test_angle_between():
    assert abs(angle_between(np.eye(3), rotation_from_rotvec([0, 0, 0.3])) - 0.3) < 1e-12
