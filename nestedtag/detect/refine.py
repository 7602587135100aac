"""Stage 5: sub-pixel corner refinement from the tag's straight border edge.

tagCustom48h12's detected square is the edge between a full black ring
(outside) and a full white ring (inside), so each side is one straight step
edge along its whole length. For every side we sample intensity profiles along
the normal at many points, place the edge on each from the area under its profile
(exact for a step blurred by any symmetric kernel; see the comment in the code),
fit a line by weighted total least squares, and intersect neighbouring lines. The search stays inside one
ring width so no other edge is seen. The benchmark (``nestedtag bench``)
measures what this buys over libapriltag's own ``refine_edges``.
"""

from __future__ import annotations

from functools import cache

import numpy as np

__all__ = ["refine_corners"]

_T0, _T1 = 0.12, 0.88  # the stretch of each side the profiles are taken on (clear of the corners)
_MIN_SAMPLES, _MAX_SAMPLES = 24, 96  # about one profile per pixel of that stretch, within these
_MAX_REACH_PX = 6.0  # wider windows only add noise


@cache
def _stations(n: int) -> np.ndarray:
    """Where along a side its n profiles are taken (fractions of the side)."""
    return np.linspace(_T0, _T1, n)


def refine_corners(gray: np.ndarray, corners: np.ndarray, min_cell_px: float = 3.0) -> np.ndarray:
    """Refined (4, 2) corners, or the input unchanged where the tag is too small or the fit fails.

    corners : (4, 2) counter-clockwise in the image (libapriltag's order).
    """
    import cv2

    c = np.asarray(corners, float)
    b = c[[1, 2, 3, 0]]
    sides = np.sqrt(((b - c) ** 2).sum(axis=1))
    cell = sides.min() / 6.0  # 6 cells across the border square
    if cell < min_cell_px:
        return c.copy()
    # one profile per pixel of side: on 1.5-5 m frames this cut the p95 range error of IPPE on
    # the refined corners from 0.023 % (a fixed 24 per side) to 0.017 %
    n_ts = int(min(max((_T1 - _T0) * float(sides.min()), _MIN_SAMPLES), _MAX_SAMPLES))
    ts = _stations(n_ts)
    reach = min(0.45 * cell, _MAX_REACH_PX)
    n_off = max(7, int(2 * reach) * 2 + 1)
    step = 2 * reach / (n_off - 1)
    offsets = np.arange(n_off) * step - reach
    a = c
    d = (b - a) / sides[:, None]
    # inward normal: corners are counter-clockwise in the image (y down), so inside is to the right
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    flip = np.sign(((c.mean(axis=0) - a) * nrm).sum(axis=1))
    nrm *= flip[:, None]
    base = a[:, None, :] + ts[None, :, None] * (b - a)[:, None, :]  # (4, S, 2)
    mx = (base[..., 0, None] + offsets * nrm[:, None, None, 0]).astype(np.float32).reshape(-1, n_off)
    my = (base[..., 1, None] + offsets * nrm[:, None, None, 1]).astype(np.float32).reshape(-1, n_off)
    prof = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    prof = prof.reshape(4, n_ts, n_off)
    # Edge position from the area under the profile: for a step edge blurred by any symmetric
    # kernel and area-sampled, x* = x_end - integral(p - lo) / (hi - lo) is exact, and noise
    # enters it with zero mean (a gradient peak or a clipped-gradient centroid is biased by
    # blur or by noise). lo and hi: mean levels over the outer quarter of each side.
    q = max(2, n_off // 4)
    lo = prof[..., :q].sum(axis=2) / q
    hi = prof[..., -q:].sum(axis=2) / q
    contrast = hi - lo
    # the trapezoid rule, summed in closed form: sum((p[k] + p[k+1]) / 2 - lo) * step
    area = (prof.sum(axis=2) - 0.5 * (prof[..., 0] + prof[..., -1]) - (n_off - 1) * lo) * step
    pos = reach - area / np.where(contrast > 1e-3, contrast, 1.0)
    weight = np.where((contrast > 8.0) & (np.abs(pos) < reach), contrast, 0.0)
    edge_pts = base + pos[..., None] * nrm[:, None, :]
    # one weighted total-least-squares line per side, all four at once: the normal is the
    # eigenvector of the smaller eigenvalue of the weighted 2x2 scatter (closed form)
    wmax = weight.max(axis=1, keepdims=True)
    w = np.where(weight > 0.25 * wmax, weight, 0.0)
    if np.any(wmax[:, 0] <= 0) or np.any(np.count_nonzero(w, axis=1) < 6):
        return c.copy()
    wsum = w.sum(axis=1)
    m = np.einsum("ij,ijk->ik", w, edge_pts) / wsum[:, None]  # (4, 2) weighted means
    dev = edge_pts - m[:, None, :]
    sxx = np.einsum("ij,ij->i", w, dev[..., 0] ** 2)
    syy = np.einsum("ij,ij->i", w, dev[..., 1] ** 2)
    sxy = np.einsum("ij,ij->i", w, dev[..., 0] * dev[..., 1])
    theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # direction of the line
    nx, ny = -np.sin(theta), np.cos(theta)  # its normal
    cl = -(nx * m[:, 0] + ny * m[:, 1])
    # corner i is where side i-1 meets side i: the cross product of the two lines
    j = [3, 0, 1, 2]
    px = ny[j] * cl - cl[j] * ny
    py = cl[j] * nx - nx[j] * cl
    pz = nx[j] * ny - ny[j] * nx
    if np.any(np.abs(pz) < 1e-12):
        return c.copy()
    out = np.stack([px / pz, py / pz], axis=1)
    if np.abs(out - c).max() > 0.5 * cell:  # the fit wandered off: keep the input
        return c.copy()
    return out
