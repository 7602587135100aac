import cv2
import numpy as np

from nestedtag.geometry.so3 import angle_between, hat, left_jacobian, rotation_from_rotvec, rotvec_from_rotation


def test_hat_is_cross(rng):
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(hat(a) @ b, np.cross(a, b))


def test_exp_matches_rodrigues_and_log_inverts(rng):
    for chi in [*rng.normal(size=(20, 3)), np.zeros(3), np.array([1e-10, 0, 0]), np.array([0, np.pi - 1e-6, 0])]:
        R = rotation_from_rotvec(chi)
        np.testing.assert_allclose(R, cv2.Rodrigues(chi)[0], atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        back = rotation_from_rotvec(rotvec_from_rotation(R))
        np.testing.assert_allclose(back, R, atol=1e-9)


def test_left_jacobian_numerically(rng):
    chi = rng.normal(size=3)
    J = left_jacobian(chi)
    R = rotation_from_rotvec(chi)
    for k in range(3):
        d = np.zeros(3)
        d[k] = 1e-7
        dR = rotation_from_rotvec(chi + d) @ R.T  # = exp(J d)
        np.testing.assert_allclose(rotvec_from_rotation(dR) / 1e-7, J[:, k], atol=1e-5)


def test_angle_between():
    assert abs(angle_between(np.eye(3), rotation_from_rotvec([0, 0, 0.3])) - 0.3) < 1e-12
