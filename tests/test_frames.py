"""The frames of docs/ARCHITECTURE.md, pinned: world ENU, MAVLink NED, body FRD, camera, pad."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from nestedtag.geometry.camera import R_BC_DOWNWARD
from nestedtag.geometry.frames import (
    ENU_FROM_NED,
    enu_from_ned,
    euler_from_rotation_ned_frd,
    ned_from_enu,
    pad_position_in_world,
    rotation_enu_from_frd,
    rotation_ned_from_frd,
    rotation_x,
    rotation_y,
    rotation_z,
)
from nestedtag.geometry.so3 import rotation_from_rotvec
from nestedtag.sim.vehicles import attitude_from_accel

angle = st.floats(-np.pi, np.pi)
vec = st.tuples(*[st.floats(-50, 50)] * 3).map(np.array)


def test_ned_enu_pinned():
    np.testing.assert_allclose(enu_from_ned([1, 2, 3]), [2, 1, -3])
    np.testing.assert_allclose(ned_from_enu([2, 1, -3]), [1, 2, 3])
    np.testing.assert_allclose(ENU_FROM_NED @ ENU_FROM_NED, np.eye(3))


def test_body_frd_pinned():
    # yaw 90 deg (nose east): body x is world east, body z (down) is world -z
    R = rotation_enu_from_frd(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    # positive pitch raises the nose: body x gains world up
    assert (rotation_enu_from_frd(0.0, 0.2, 0.0) @ [1, 0, 0])[2] > 0
    # positive roll lowers the right side: body y (right) points down in NED
    assert (rotation_ned_from_frd(0.2, 0.0, 0.0) @ [0, 1, 0])[2] > 0


def test_downward_camera_pinned():
    # image right = body right, image down = body backward, optical axis = body down
    np.testing.assert_allclose(R_BC_DOWNWARD @ [1, 0, 0], [0, 1, 0])
    np.testing.assert_allclose(R_BC_DOWNWARD @ [0, 1, 0], [-1, 0, 0])
    np.testing.assert_allclose(R_BC_DOWNWARD @ [0, 0, 1], [0, 0, 1])


def test_thrust_attitude_pinned():
    np.testing.assert_allclose(attitude_from_accel(np.zeros(3), 0.0) @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    assert (attitude_from_accel(np.array([2.0, 0, 0]), 0.0) @ [0, 0, -1])[0] > 0  # thrust leans east


@given(angle, st.floats(-1.5, 1.5), angle)
def test_euler_is_z_y_x_and_round_trips(roll, pitch, yaw):
    R = rotation_ned_from_frd(roll, pitch, yaw)
    np.testing.assert_allclose(R, rotation_z(yaw) @ rotation_y(pitch) @ rotation_x(roll), atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1) < 1e-12
    back = rotation_ned_from_frd(*euler_from_rotation_ned_frd(R))
    np.testing.assert_allclose(back, R, atol=1e-9)


@given(vec)
def test_ned_enu_round_trip(v):
    np.testing.assert_allclose(ned_from_enu(enu_from_ned(v)), v)
    np.testing.assert_allclose(np.linalg.norm(enu_from_ned(v)), np.linalg.norm(v))


@given(uav=vec, pad=vec, att=st.tuples(*[st.floats(-0.6, 0.6)] * 3), mount=st.tuples(*[st.floats(-0.3, 0.3)] * 3),
       lever=st.tuples(*[st.floats(-0.3, 0.3)] * 3))
def test_pad_position_in_world_is_algorithm1_step4(uav, pad, att, mount, lever):
    """q_d = q + R_wb (t_bc + R_bc t_cp) recovers the pad wherever the UAV, its attitude and
    the camera mount are: t_cp built from the world geometry, then mapped back."""
    R_wb = rotation_enu_from_frd(*att)
    R_bc = rotation_from_rotvec(np.asarray(mount)) @ R_BC_DOWNWARD
    t_bc = np.asarray(lever)
    cam_w = uav + R_wb @ t_bc
    t_cp = (R_wb @ R_bc).T @ (pad - cam_w)
    np.testing.assert_allclose(pad_position_in_world(uav, R_wb, R_bc, t_bc, t_cp), pad, atol=1e-9)
