"""Candidate patches for the verifier CNN: one canonical crop per quad (flight side and training).

A quad's border square is warped to [LO, HI] of a PATCH x PATCH gray patch, so
the whole tag (1/0.6 of the border square) and some context fit. Corner
offsets are predicted in units of OFFSET_SCALE patch pixels.
"""

from __future__ import annotations

import numpy as np

from nestedtag.geometry.quad import apply_homography, homography_from_quads

__all__ = ["PATCH", "CANONICAL", "OFFSET_SCALE", "cut_patch", "corners_from_patch", "normalise", "model_input"]

PATCH = 48
LO, HI = 12.0, 36.0  # the border square inside the patch
OFFSET_SCALE = 4.0
# canonical corner i of the patch, in the quad's own order (counter-clockwise on screen from BL)
CANONICAL = np.array([[LO, HI], [HI, HI], [HI, LO], [LO, LO]], np.float64)


def normalise(x01: np.ndarray) -> np.ndarray:
    """Gray levels in [0, 1] -> the model's input scale. The one definition: training, evaluation
    and flight must agree on it to the last bit."""
    return (x01 - 0.5) / 0.25


def model_input(patches: np.ndarray | list) -> np.ndarray:
    """(N, PATCH, PATCH) uint8 patches -> (N, 1, PATCH, PATCH) float32, what the verifier takes."""
    return normalise(np.asarray(patches).astype(np.float32) / 255.0)[:, None]


def cut_patch(gray: np.ndarray, quad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(PATCH, PATCH) uint8 patch of ``quad`` (4, 2) px, and the homography image -> patch."""
    import cv2

    H = homography_from_quads(quad, CANONICAL)
    patch = cv2.warpPerspective(gray, H, (PATCH, PATCH), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return patch, H


def corners_from_patch(H: np.ndarray, rotation: int, offsets: np.ndarray) -> np.ndarray:
    """Image corners (4, 2) in the tag's own order from the model's rotation and offsets (4, 2).

    rotation r: the tag's corner i is the quad's corner (i + r) % 4.
    """
    order = (np.arange(4) + rotation) % 4
    pts = CANONICAL[order] + np.asarray(offsets, float).reshape(4, 2) * OFFSET_SCALE
    return apply_homography(np.linalg.inv(H), pts)
