"""Quadrilaterals and plane homographies: the one place a homography is built or applied.

Pure functions on numpy arrays. A quad is (4, 2) float pixels (or plane coordinates);
a homography H maps homogeneous points as x' ~ H x.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["homography_from_quads", "apply_homography", "mean_side", "squared_on_side"]


def homography_from_quads(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(3, 3) H with dst ~ H src from four point pairs, src and dst (4, 2) (OpenCV's solve)."""
    import cv2

    return cv2.getPerspectiveTransform(np.asarray(src, np.float32).reshape(4, 2),
                                       np.asarray(dst, np.float32).reshape(4, 2))


def apply_homography(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2) points mapped by H: (N, 2) -> (N, 2)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    H = np.asarray(H, float)
    p = pts @ H[:, :2].T + H[:, 2]  # [x, y, 1] @ H.T without building the ones column
    return p[:, :2] / p[:, 2:3]


def mean_side(quad: np.ndarray) -> float:
    """Mean side length of a closed polygon (4, 2): the size of a layer in pixels."""
    q = np.asarray(quad, float)
    if q.shape == (4, 2):  # a quad, as nearly every call: plain floats are 8x cheaper than numpy here
        (x0, y0), (x1, y1), (x2, y2), (x3, y3) = q.tolist()
        return (math.hypot(x1 - x0, y1 - y0) + math.hypot(x2 - x1, y2 - y1) + math.hypot(x3 - x2, y3 - y2)
                + math.hypot(x0 - x3, y0 - y3)) / 4
    d = q - np.concatenate([q[-1:], q[:-1]])  # each vertex minus the one before (np.roll, 4x cheaper)
    return float(np.sqrt(np.einsum("ij,ij->i", d, d)).mean())


def squared_on_side(quad: np.ndarray, k: int) -> np.ndarray:
    """``quad`` (4, 2) with its side k (corner k to corner k + 1) moved to make a square: its two
    corners slide along the adjacent sides, away from the opposite side (corners k + 2, k + 3),
    to that side's length. For a square target seen about head-on whose side k an occluder's
    edge took (a bar over the border: the quad found ends at the bar); under perspective the
    result is an approximation for a refinement to correct."""
    q = np.asarray(quad, float)
    a, b, c, d = (q[(k + j) % 4] for j in range(4))  # side k is a-b; its opposite c-d
    side = float(np.hypot(*(d - c)))
    out = q.copy()
    out[k % 4] = d + (a - d) / max(float(np.hypot(*(a - d))), 1e-9) * side
    out[(k + 1) % 4] = c + (b - c) / max(float(np.hypot(*(b - c))), 1e-9) * side
    return out
