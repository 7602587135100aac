"""Rotations: the map psi (32), its exponential (35), logarithm and left Jacobian.

Pure functions on numpy arrays. chi is a rotation vector (axis x angle, rad).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["hat", "rotation_from_rotvec", "rotvec_from_rotation", "left_jacobian", "angle_between"]

_SMALL = 1e-8


def hat(chi: np.ndarray) -> np.ndarray:
    """psi(chi), eq. (32): (3,) -> (3, 3) skew-symmetric, hat(a) @ b == cross(a, b)."""
    x, y, z = chi
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_from_rotvec(chi: np.ndarray) -> np.ndarray:
    """R = exp(psi(chi)), eqs. (33), (35), by Rodrigues' formula. (3,) -> (3, 3)."""
    chi = np.asarray(chi, float)
    theta = float(np.sqrt(chi @ chi))
    K = hat(chi)
    if theta < _SMALL:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (np.sin(theta) / theta) * K + ((1 - np.cos(theta)) / theta**2) * (K @ K)


def rotvec_from_rotation(R: np.ndarray) -> np.ndarray:
    """log map: (3, 3) rotation -> (3,) rotation vector with angle in [0, pi].

    The angle from atan2(|w| / 2, (tr R - 1) / 2), w the skew part's vector (2 sin(th) a):
    well conditioned at every angle, where arccos loses half the digits near 0 and pi.
    Near pi, where w vanishes, the axis comes from the symmetric part,
    (R + R^T) / 2 = cos(th) I + (1 - cos(th)) a a^T, and w only gives its sign.
    """
    R = np.asarray(R, float)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = 0.5 * float(np.sqrt(w @ w))  # sin(theta)
    c = 0.5 * (float(np.trace(R)) - 1.0)  # cos(theta)
    theta = math.atan2(s, c)
    if theta < 1e-6:
        return 0.5 * w  # first order: w = 2 theta a
    if np.pi - theta > 1e-3:
        return theta / (2 * s) * w
    aa = (0.5 * (R + R.T) - c * np.eye(3)) / (1.0 - c)  # a a^T
    k = int(np.argmax(np.diag(aa)))
    axis = aa[:, k] / np.sqrt(aa[k, k])
    if w @ axis < 0:
        axis = -axis
    return theta * axis


def left_jacobian(chi: np.ndarray) -> np.ndarray:
    """J_l(chi): exp(psi(chi + d)) = exp(psi(J_l d)) exp(psi(chi)) to first order in d.

    J_l = I + a K + b K^2 with K = psi(chi), a = (1 - cos th) / th^2, b = (th - sin th) / th^3;
    written out with K^2 = chi chi^T - th^2 I (scalar arithmetic: it runs in every PnP solve).
    """
    x, y, z = np.ravel(chi).tolist()
    t2 = x * x + y * y + z * z
    if t2 < 1e-10:
        a, b = 0.5, 1.0 / 6.0
    else:
        theta = math.sqrt(t2)
        a, b = (1 - math.cos(theta)) / t2, (theta - math.sin(theta)) / (t2 * theta)
    d = 1.0 - b * t2
    return np.array([[d + b * x * x, b * x * y - a * z, b * x * z + a * y],
                     [b * x * y + a * z, d + b * y * y, b * y * z - a * x],
                     [b * x * z - a * y, b * y * z + a * x, d + b * z * z]])


def angle_between(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (rad) of the rotation Ra^T Rb."""
    c = (np.trace(Ra.T @ Rb) - 1) / 2
    return float(np.arccos(np.clip(c, -1.0, 1.0)))
