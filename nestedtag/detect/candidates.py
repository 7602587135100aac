"""Stage 2 (Algorithm 1, step 1): candidate quads from edges, for tags the decoder missed.

ArUco-style: adaptive threshold on a half-resolution frame, contours, polygon
approximation, convex quadrilaterals of plausible size. Quads that coincide with
a decoded layer (its border rings) are dropped. Without a verifier these are
reported only; they never reach the pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nestedtag.errors import ConfigError

__all__ = ["CandidateConfig", "find_candidates", "quad_overlaps", "NEAR_DUPLICATE"]

# two candidate quads that are one: centres within a tenth of the size, sizes within 15 %
NEAR_DUPLICATE = {"centre_tol": 0.1, "scale_tol": 1.15}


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
            raise ConfigError(f"block_px must be odd and >= 3, got {self.block_px}")
        if self.min_side_px <= 0 or self.max_candidates < 0:
            raise ConfigError("min_side_px must be > 0 and max_candidates >= 0")


def find_candidates(gray: np.ndarray, cfg: CandidateConfig = CandidateConfig(),
                    exclude: list[np.ndarray] = ()) -> list[np.ndarray]:
    """Convex dark-bordered quads in a uint8 gray frame, largest first.

    Returns (4, 2) float pixel arrays (full resolution), in the same rotational
    sense as libapriltag's corners (counter-clockwise as seen on screen, i.e. a
    negative oriented area in image coordinates), starting at an arbitrary corner.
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
        e = q[[1, 2, 3, 0]] - q
        sides = np.sqrt((e * e).sum(axis=1))
        if sides.min() < cfg.min_side_px or sides.min() < 0.25 * sides.max():
            continue
        area = cv2.contourArea(q.astype(np.float32), oriented=True)
        if area > 0:  # libapriltag's sense: counter-clockwise on screen, negative oriented area
            q = q[::-1].copy()
        quads.append((abs(area), q))
    quads.sort(key=lambda aq: -aq[0])
    explained = [_size_centre(e) for e in exclude]
    out: list[np.ndarray] = []
    kept: list[tuple[float, tuple[float, float]]] = []
    for area, q in quads:
        sq, cq = math.sqrt(area), _size_centre(q)[1]
        # an explained layer covers its own rings and outline (up to 10/6 of its size); among
        # candidates only near-duplicates go: an undecoded tag's outline (10 cells) must not
        # hide its border square (6 cells), the quad the verifier knows
        if any(_same(sq, cq, se, ce) for se, ce in explained):
            continue
        if any(_same(sq, cq, se, ce, **NEAR_DUPLICATE) for se, ce in kept):
            continue
        out.append(q)
        kept.append((sq, cq))
        if len(out) >= cfg.max_candidates:
            break
    return out


def _size_centre(q: np.ndarray) -> tuple[float, tuple[float, float]]:
    """(square root of the quad's area, its centre (x, y)). The area: half the cross product of
    its diagonals, exact for any simple quad. Plain floats: this is the per-pair path, where
    numpy's per-call cost on four points was most of the time."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = np.asarray(q, float).tolist()
    return (math.sqrt(abs((x2 - x0) * (y3 - y1) - (y2 - y0) * (x3 - x1)) / 2),
            ((x0 + x1 + x2 + x3) / 4, (y0 + y1 + y2 + y3) / 4))


def _same(sa: float, ca: tuple[float, float], sb: float, cb: tuple[float, float], centre_tol: float = 0.25,
          scale_tol: float = 1.8) -> bool:
    if sa <= 0 or sb <= 0:
        return False
    dx, dy = ca[0] - cb[0], ca[1] - cb[1]
    return max(sa, sb) / min(sa, sb) < scale_tol and dx * dx + dy * dy < (centre_tol * max(sa, sb)) ** 2


def quad_overlaps(a: np.ndarray, b: np.ndarray, centre_tol: float = 0.25, scale_tol: float = 1.8) -> bool:
    """Same object: centres within centre_tol of the size, sizes within a factor scale_tol
    (``NEAR_DUPLICATE``: the same candidate)."""
    return _same(*_size_centre(a), *_size_centre(b), centre_tol, scale_tol)
