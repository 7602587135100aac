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

import numpy as np

__all__ = ["refine_corners"]

_SAMPLES_PER_SIDE = 24
_MAX_REACH_PX = 6.0  # wider windows only add noise


def refine_corners(gray: np.ndarray, corners: np.ndarray, min_cell_px: float = 3.0) -> np.ndarray:
    """Refined (4, 2) corners, or the input unchanged where the tag is too small or the fit fails.

    corners : (4, 2) counter-clockwise in the image (libapriltag's order).
    """
    import cv2

    c = np.asarray(corners, float)
    sides = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
    cell = sides.min() / 6.0  # 6 cells across the border square
    if cell < min_cell_px:
        return c.copy()
    reach = min(0.45 * cell, _MAX_REACH_PX)
    offsets = np.linspace(-reach, reach, max(7, int(2 * reach) * 2 + 1))
    ts = np.linspace(0.12, 0.88, _SAMPLES_PER_SIDE)
    a = c
    b = np.roll(c, -1, axis=0)
    d = (b - a) / sides[:, None]
    # inward normal: corners are counter-clockwise in the image (y down), so inside is to the right
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    centre = c.mean(axis=0)
    flip = np.sign(np.einsum("ij,ij->i", centre - a, nrm))
    nrm *= flip[:, None]
    base = a[:, None, :] + ts[None, :, None] * (b - a)[:, None, :]  # (4, S, 2)
    pts = base[:, :, None, :] + offsets[None, None, :, None] * nrm[:, None, None, :]  # (4, S, O, 2)
    mx = pts[..., 0].astype(np.float32).reshape(-1, offsets.size)
    my = pts[..., 1].astype(np.float32).reshape(-1, offsets.size)
    prof = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    prof = prof.reshape(4, ts.size, offsets.size)
    # Edge position from the area under the profile: for a step edge blurred by any symmetric
    # kernel and area-sampled, x* = x_end - integral(p - lo) / (hi - lo) is exact, and noise
    # enters it with zero mean (a gradient peak or a clipped-gradient centroid is biased by
    # blur or by noise). lo and hi: mean levels over the outer quarter of each side.
    q = max(2, offsets.size // 4)
    lo = prof[..., :q].mean(axis=2)
    hi = prof[..., -q:].mean(axis=2)
    contrast = hi - lo
    step = offsets[1] - offsets[0]
    area = ((prof[..., 1:] + prof[..., :-1]) * 0.5 - lo[..., None]).sum(axis=2) * step  # trapezoid
    pos = offsets[-1] - area / np.where(contrast > 1e-3, contrast, 1.0)
    weight = np.where((contrast > 8.0) & (np.abs(pos) < reach), contrast, 0.0)
    edge_pts = base + pos[..., None] * nrm[:, None, :]
    lines = []
    for s in range(4):
        w = weight[s]
        if w.sum() <= 0 or np.count_nonzero(w > 0.25 * w.max()) < 6:
            return c.copy()
        keep = w > 0.25 * w.max()
        p, ww = edge_pts[s][keep], w[keep]
        m = (p * ww[:, None]).sum(0) / ww.sum()
        q = (p - m) * np.sqrt(ww)[:, None]
        _, _, vt = np.linalg.svd(q, full_matrices=False)
        n = vt[1]  # line normal
        lines.append(np.array([n[0], n[1], -n @ m]))
    out = np.empty((4, 2))
    for i in range(4):  # corner i is where side i-1 meets side i
        p = np.cross(lines[i - 1], lines[i])
        if abs(p[2]) < 1e-12:
            return c.copy()
        out[i] = p[:2] / p[2]
    if np.abs(out - c).max() > 0.5 * cell:  # the fit wandered off: keep the input
        return c.copy()
    return out
