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


_NEXT, _PREV = np.array([1, 2, 3, 0]), np.array([3, 0, 1, 2])


@cache
def _stations(n: int) -> np.ndarray:
    """Where along a side its n profiles are taken (fractions of the side)."""
    return np.linspace(_T0, _T1, n)


@cache
def _powers(n: int) -> np.ndarray:
    """(n, 3): 1, t and t^2 at the n stations."""
    t = _stations(n)
    return np.stack([np.ones(n), t, t * t], axis=1)


@cache
def _profile_weights(n_off: int) -> np.ndarray:
    """(n_off, 3): a profile times these is (lo, hi, trapezoid sum): the mean levels of its outer
    and inner quarter, and the trapezoid rule's sum (every sample, the two ends at half weight)."""
    q = max(2, n_off // 4)
    W = np.zeros((n_off, 3))
    W[:q, 0] = 1.0 / q
    W[-q:, 1] = 1.0 / q
    W[:, 2] = 1.0
    W[[0, -1], 2] = 0.5
    return W


def refine_corners(gray: np.ndarray, corners: np.ndarray, min_cell_px: float = 3.0,
                   recentre_below_cell_px: float = 0.0) -> np.ndarray:
    """Refined (4, 2) corners, or the input unchanged where the tag is too small or the fit fails.

    corners : (4, 2) counter-clockwise in the image (libapriltag's order).
    recentre_below_cell_px : a tag with cells under this is refined twice. Its profiles reach
        less than half a cell either side of the edge, about a blurred edge's width, so a first
        guess a few tenths of a pixel off biases the area under each profile; from the first
        fit they are centred on the edge. Decoded layers of bench seeds 21 and 23, median
        corner RMS once -> twice: sharp 18-21 px sides 0.030 -> 0.017 px, blurred and noisy
        0.157 -> 0.135; above 24 px (4 px cells) no change.
    """
    c = np.asarray(corners, float)
    cell = float(np.hypot(*(c[_NEXT] - c).T).min()) / 6.0  # 6 cells across the border square
    if cell < min_cell_px:
        return c.copy()
    out = _refined(gray, c)
    if out is not None and cell < recentre_below_cell_px:
        again = _refined(gray, out)
        if again is not None and np.abs(again - c).max() <= 0.5 * cell:
            out = again
    return c.copy() if out is None else out


def _refined(gray: np.ndarray, c: np.ndarray) -> np.ndarray | None:
    """One refinement of (4, 2) float corners c; None where the fit fails or wanders off."""
    import cv2

    e = c[_NEXT] - c  # side k runs from corner k to corner k + 1
    sides = np.hypot(e[:, 0], e[:, 1])
    smin = float(sides.min())
    cell = smin / 6.0
    # one profile per pixel of side: on 1.5-5 m frames this cut the p95 range error of IPPE on
    # the refined corners from 0.023 % (a fixed 24 per side) to 0.017 %
    n_ts = int(min(max((_T1 - _T0) * smin, _MIN_SAMPLES), _MAX_SAMPLES))
    ts = _stations(n_ts)
    reach = min(0.45 * cell, _MAX_REACH_PX)
    n_off = max(7, int(2 * reach) * 2 + 1)
    step = 2 * reach / (n_off - 1)
    d = e / sides[:, None]
    # inward normal: perpendicular to the side, on the side of the quad's centre
    nrm = np.empty((4, 2))
    nrm[:, 0], nrm[:, 1] = -d[:, 1], d[:, 0]
    to_centre = 0.25 * c.sum(axis=0) - c
    nrm[(to_centre[:, 0] * nrm[:, 0] + to_centre[:, 1] * nrm[:, 1]) < 0] *= -1.0
    # A side's profiles form a grid that is an affine image of the pixel grid (row: station along
    # the side, column: offset along the normal from -reach), so warpAffine samples it directly
    M = np.empty((4, 2, 3))  # per side: [normal step | station step | first sample]
    M[:, :, 0] = step * nrm
    M[:, :, 1] = (ts[1] - ts[0]) * e
    M[:, :, 2] = c + ts[0] * e - reach * nrm
    prof = np.empty((4, n_ts, n_off), np.float32)
    for k in range(4):
        prof[k] = cv2.warpAffine(gray, M[k], (n_off, n_ts), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
    # Edge position from the area under the profile: for a step edge blurred by any symmetric
    # kernel and area-sampled, x* = x_end - integral(p - lo) / (hi - lo) is exact, and noise
    # enters it with zero mean (a gradient peak or a clipped-gradient centroid is biased by
    # blur or by noise). lo and hi: mean levels over the outer quarter of each side.
    lo, hi, trap = (prof.reshape(-1, n_off) @ _profile_weights(n_off)).T.reshape(3, 4, n_ts)
    contrast = hi - lo
    area = (trap - (n_off - 1) * lo) * step
    pos = reach - area / np.where(contrast > 1e-3, contrast, 1.0)  # along the normal, from the side
    weight = np.where((contrast > 8.0) & (np.abs(pos) < reach), contrast, 0.0)
    wmax = weight.max(axis=1, keepdims=True)
    w = np.where(weight > 0.25 * wmax, weight, 0.0)
    if wmax.min() <= 0 or np.add.reduce(w > 0, axis=1).min() < 6:
        return None
    # one weighted total-least-squares line per side, all four at once, in each side's own frame
    # (u along the side from corner k, v = pos along the normal): the line's normal is the
    # eigenvector of the smaller eigenvalue of the weighted 2x2 scatter (closed form)
    # the weighted moments of (u, v) per side from three products (u = t * side: the stations'
    # powers are cached), then the central ones
    s0, st, stt = (w @ _powers(n_ts)).T
    wv = w * pos
    sv, stv = (wv @ _powers(n_ts)[:, :2]).T
    svv = np.einsum("ij,ij->i", wv, pos)
    mu, mv = sides * st / s0, sv / s0
    suu = sides * sides * (stt - st * st / s0)
    svv = svv - sv * sv / s0
    suv = sides * (stv - st * sv / s0)
    theta = 0.5 * np.arctan2(2 * suv, suu - svv)  # direction of the line from the u axis
    # its normal (-sin, cos) in (u, v), in the image: -sin * d + cos * nrm; a point on it: the mean
    sn, cs = np.sin(theta)[:, None], np.cos(theta)[:, None]
    nx, ny = (cs * nrm - sn * d).T
    m = c + mu[:, None] * d + mv[:, None] * nrm
    cl = -(nx * m[:, 0] + ny * m[:, 1])
    # corner k is where side k-1 meets side k: the cross product of the two lines
    j = _PREV
    pz = nx[j] * ny - ny[j] * nx
    if np.abs(pz).min() < 1e-12:
        return None
    out = np.empty((4, 2))
    out[:, 0] = (ny[j] * cl - cl[j] * ny) / pz
    out[:, 1] = (cl[j] * nx - nx[j] * cl) / pz
    if np.abs(out - c).max() > 0.5 * cell:  # the fit wandered off: keep the input
        return None
    return out
