"""The one place frames are converted (pinned by tests/test_frames.py).

- World W: local ENU, x east, y north, z up (the paper's q_z is height).
- MAVLink local NED: x north, y east, z down. Body B: FRD.
- Camera C: OpenCV. Pad P: x right, y up, z out of the printed face.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ENU_FROM_NED", "enu_from_ned", "ned_from_enu", "rotation_x", "rotation_y", "rotation_z",
           "rotation_ned_from_frd", "rotation_enu_from_frd", "euler_from_rotation_ned_frd", "pad_position_in_world",
           "pad_in_camera"]

ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # its own inverse


def enu_from_ned(v) -> np.ndarray:
    return ENU_FROM_NED @ np.asarray(v, float)


def ned_from_enu(v) -> np.ndarray:
    return ENU_FROM_NED @ np.asarray(v, float)


def rotation_x(angle: float) -> np.ndarray:
    """Rotation by ``angle`` rad about x (right-handed): (3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotation_ned_from_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R (body FRD -> NED) from MAVLink ATTITUDE angles (rad): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def rotation_enu_from_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R_wb (body FRD -> world ENU)."""
    return ENU_FROM_NED @ rotation_ned_from_frd(roll, pitch, yaw)


def euler_from_rotation_ned_frd(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad of R (body FRD -> NED)."""
    pitch = float(-np.arcsin(np.clip(R[2, 0], -1, 1)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def pad_position_in_world(q_w: np.ndarray, R_wb: np.ndarray, R_bc: np.ndarray, t_bc: np.ndarray,
                          t_cp: np.ndarray) -> np.ndarray:
    """Algorithm 1 step 4, q_d = tau_c + q: the pad centre in the world.

    tau_c = R_wb (t_bc + R_bc t_cp) is the pad's offset from the UAV, rotated by the UAV's
    attitude; it needs no knowledge of the boat's heading (the paper's (36) gives the
    camera's position in the pad frame, which does).
    """
    return np.asarray(q_w, float) + R_wb @ (np.asarray(t_bc, float) + R_bc @ np.asarray(t_cp, float))


def pad_in_camera(q_w: np.ndarray, R_wb: np.ndarray, R_bc: np.ndarray, t_bc: np.ndarray, pad_w: np.ndarray,
                  R_wp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_cp, t_cp): the pad (centre ``pad_w``, axes ``R_wp`` in the world) seen from the camera of
    a UAV at q_w with attitude R_wb; the inverse of :func:`pad_position_in_world`. The simulator
    and the SITL camera render with it."""
    R_wc = R_wb @ R_bc
    camera_w = np.asarray(q_w, float) + R_wb @ np.asarray(t_bc, float)
    return R_wc.T @ R_wp, R_wc.T @ (np.asarray(pad_w, float) - camera_w)
