"""Stage 2 (Algorithm 1, step 1): candidate quads from edges, for tags the decoder missed.

ArUco-style: adaptive threshold on a half-resolution frame, contours, polygon
approximation, convex quadrilaterals of plausible size. Quads that coincide with
a decoded layer (its border rings) are dropped. Without a verifier these are
reported only; they never reach the pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CandidateConfig", "find_candidates", "quad_overlaps"]


@dataclass(frozen=True)
class CandidateConfig:
    """min_side_px: shortest side, full-resolution pixels. max_candidates: keep the largest ones.
    block_px: adaptive-threshold window at half resolution (odd)."""

    enabled: bool = True
    min_side_px: float = 10.0
    max_candidates: int = 24
    block_px: int = 21
    threshold_offset: float = 7.0
    approx_eps: float = 0.04

    def __post_init__(self) -> None:
        if self.block_px < 3 or self.block_px % 2 == 0:
            raise ValueError(f"block_px must be odd and >= 3, got {self.block_px}")
        if self.min_side_px <= 0 or self.max_candidates < 0:
            raise ValueError("min_side_px must be > 0 and max_candidates >= 0")


def find_candidates(gray: np.ndarray, cfg: CandidateConfig = CandidateConfig(),
                    exclude: list[np.ndarray] = ()) -> list[np.ndarray]:
    """Convex dark-bordered quads in a uint8 gray frame, largest first.

    Returns (4, 2) float pixel arrays (full resolution), counter-clockwise in the
    image like libapriltag's corners, starting at an arbitrary corner.
    ``exclude`` holds quads already explained (decoded layers).
    """
    import cv2

    if not cfg.enabled or cfg.max_candidates == 0:
        return []
    small = cv2.resize(gray, (gray.shape[1] // 2, gray.shape[0] // 2), interpolation=cv2.INTER_AREA)
    binary = cv2.adaptiveThreshold(small, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV,
                                   cfg.block_px, cfg.threshold_offset)
    contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    min_perim = 4 * cfg.min_side_px / 2
    quads = []
    for c in contours:
        if len(c) < 4:
            continue
        perim = cv2.arcLength(c, True)
        if perim < min_perim:
            continue
        poly = cv2.approxPolyDP(c, cfg.approx_eps * perim, True)
        if len(poly) != 4 or not cv2.isContourConvex(poly):
            continue
        q = (poly.reshape(4, 2).astype(np.float64) + 0.5) * 2 - 0.5  # half-res -> full-res pixels
        sides = np.linalg.norm(q - np.roll(q, 1, axis=0), axis=1)
        if sides.min() < cfg.min_side_px or sides.min() < 0.25 * sides.max():
            continue
        if _signed_area(q) > 0:  # make it counter-clockwise in the image (y down): negative shoelace
            q = q[::-1].copy()
        quads.append(q)
    quads.sort(key=lambda q: -abs(_signed_area(q)))
    out: list[np.ndarray] = []
    for q in quads:
        if any(quad_overlaps(q, e) for e in list(exclude) + out):
            continue
        out.append(q)
        if len(out) >= cfg.max_candidates:
            break
    return out


def _signed_area(q: np.ndarray) -> float:
    x, y = q[:, 0], q[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def quad_overlaps(a: np.ndarray, b: np.ndarray, centre_tol: float = 0.25, scale_tol: float = 1.8) -> bool:
    """Same object: centres within centre_tol x size, sizes within a factor scale_tol."""
    sa, sb = np.sqrt(abs(_signed_area(a))), np.sqrt(abs(_signed_area(b)))
    if sa <= 0 or sb <= 0:
        return False
    ratio = max(sa, sb) / min(sa, sb)
    return ratio < scale_tol and float(np.linalg.norm(a.mean(0) - b.mean(0))) < centre_tol * max(sa, sb)
