"""Stage 2b: candidate quads from straight edge segments, for borders that glare or an occluder breaks.

The contour stage (candidates.py) needs the tag's black ring closed: a glare blob over one
side or a bar across the tag cuts it, and the quad is gone although most of all four sides is
still in view (``bench --hard --severe``: on glare and occlusion misses the CNN and the cell
read accept the true quad, but no contour comes near it). Here the sides are found one by one:

1. straight segments (OpenCV's LSD, half resolution or less), each with its bright side: the border
   square of tagCustom48h12 is dark outside (the black ring) and bright inside (the white ring);
2. pairs of roughly parallel segments whose bright sides face each other (opposite sides);
3. two such pairs, roughly perpendicular, make a quad: the intersections of the four lines;
   or, with the fourth side hidden, one pair and a segment across it, the fourth line parallel
   to that segment as far from it as the pair is apart (a square seen almost head-on; the
   CNN's corners and the edge refinement correct the rest). Each segment must lie on its side,
   and the segments must cover enough of the perimeter; four-sided quads come first;
4. where asked (``max_corner_quads``): squares on two adjacent sides alone, for a bar and a
   glare blob that hide the other two (two about perpendicular segments, each bright towards
   the other; the side the longer one's reach from the corner). A guess: the CNN places the
   corners, and the pipeline reads their cells as any quad's (``LineQuads.corners``).

Only run when nothing decoded or verified (about 10 ms on a noisy 720p frame, the same at
any size: the segments are found at most 640 px wide). The quads go to the verifier CNN, and a layer from
one needs its cells to read as the layer's code; they are never a pose by themselves.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np

from .candidates import NEAR_DUPLICATE

__all__ = ["LineQuads", "line_quads"]

_MIN_SEG_PX = 5.0  # half-resolution pixels
_MIN_STEP = 12.0  # grey levels across a segment (bright side minus dark side)
_PARALLEL_COS = np.cos(np.radians(30))  # opposite sides: within 30 deg (perspective)
_PERP_COS = np.cos(np.radians(50))  # adjacent sides: 50-130 deg apart
_MAX_PAIRS = 80  # opposite pairs kept (longest first): bounds the pair-of-pairs search
_MIN_COVER = 0.45  # of the perimeter, by the four segments
_LSD_SCALE = 0.8  # LSD's own down-scaling of the half-resolution frame
_MIN_CORNER_COVER = 0.5  # of a corner quad's two sides, by their segments


_LOCAL = threading.local()


def _lsd():
    """This thread's line segment detector. Made once: a new one costs 2.5 ms on its first
    frame (its buffers), a third of what it then takes to find the segments at 640x360."""
    if not hasattr(_LOCAL, "lsd"):
        import cv2

        _LOCAL.lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_NONE, _LSD_SCALE)
    return _LOCAL.lsd


def _segments(small: np.ndarray, max_segments: int | None = None):
    """(p, d, nrm, length): segment start, unit direction, unit normal towards the bright side,
    length, for the segments long and sharp enough; the ``max_segments`` longest of them."""
    import cv2

    found = _lsd().detect(small)[0]
    if found is None:
        return None
    S = found.reshape(-1, 4).astype(np.float64)
    p, q = S[:, :2], S[:, 2:]
    length = np.sqrt(((q - p) ** 2).sum(axis=1))
    keep = length >= _MIN_SEG_PX
    p, q, length = p[keep], q[keep], length[keep]
    if len(p) < 4:
        return None
    d = (q - p) / length[:, None]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    # the step across each segment at three stations, 2 px either side
    ts = np.array([0.25, 0.5, 0.75])
    st = p[:, None, :] + ts[None, :, None] * (q - p)[:, None, :]  # (n, 3, 2)
    a = (st + 2.0 * nrm[:, None, :]).astype(np.float32)
    b = (st - 2.0 * nrm[:, None, :]).astype(np.float32)
    va = cv2.remap(small, a[..., 0], a[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    vb = cv2.remap(small, b[..., 0], b[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    step = va.astype(np.float64).mean(axis=1) - vb.astype(np.float64).mean(axis=1)
    keep = np.abs(step) >= _MIN_STEP
    if max_segments is not None and keep.sum() > max_segments:
        keep &= length >= np.sort(length[keep])[-max_segments]
    nrm = nrm * np.sign(step)[:, None]
    return p[keep], d[keep], nrm[keep], length[keep]


def _intersect(p1, d1, p2, d2):
    """Intersections of the lines p1 + s d1 and p2 + u d2, row by row; (n, 2) and |det|."""
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    safe = np.where(np.abs(det) > 1e-9, det, 1e-9)
    w = p2 - p1
    s = (w[:, 0] * d2[:, 1] - w[:, 1] * d2[:, 0]) / safe
    return p1 + s[:, None] * d1, np.abs(det)


def _quads(P, D, seglen, seen, min_side):
    """(corners (m, 4, 2), coverage (m,)) of the valid quads among m candidates, each four
    lines (point P, direction D) around it, seglen the length of the segment on each side and
    seen whether there is one: each corner where neighbouring lines meet at a real angle, each
    segment inside its side's span (10 % slack), the segments covering enough of the perimeter."""
    m = len(P)
    if m == 0:
        return np.zeros((0, 4, 2)), np.zeros(0)
    corners = np.empty_like(P)
    good = np.ones(m, bool)
    for k in range(4):  # corner k: side k meets side k+1
        c, det = _intersect(P[:, k], D[:, k], P[:, (k + 1) % 4], D[:, (k + 1) % 4])
        corners[:, k] = c
        good &= det > 0.3
    cover = np.zeros(m)
    perim = np.zeros(m)
    for k in range(4):
        c0, c1 = corners[:, (k - 1) % 4], corners[:, k]  # side k runs between these corners
        e = c1 - c0
        L = np.sqrt((e * e).sum(axis=1))
        perim += L
        u = e / np.maximum(L, 1e-9)[:, None]
        s0 = ((P[:, k] - c0) * u).sum(axis=1) / np.maximum(L, 1e-9)
        s1 = s0 + seglen[:, k] * (D[:, k] * u).sum(axis=1) / np.maximum(L, 1e-9)
        lo, hi = np.minimum(s0, s1), np.maximum(s0, s1)
        good &= (~seen[:, k] | ((lo > -0.1) & (hi < 1.1))) & (L >= min_side)
        cover += np.where(seen[:, k], np.clip(hi, 0, 1) * L - np.clip(lo, 0, 1) * L, 0.0)
    good &= cover >= _MIN_COVER * np.maximum(perim, 1e-9)
    return corners[good], (cover / np.maximum(perim, 1e-9))[good]


class LineQuads(NamedTuple):
    """Quads (4, 2) in full-resolution pixels, best covered first, in libapriltag's rotational
    sense (negative oriented area in image coordinates). sides: from three or four sides;
    corners: squares guessed from two adjacent sides (``max_corner_quads``), which need more of
    their cells to read (the pipeline reads them as any quad, not as a line quad the CNN is sure of)."""

    sides: list[np.ndarray]
    corners: list[np.ndarray]


def line_quads(gray: np.ndarray, min_side_px: float = 10.0, max_quads: int = 8,
               max_width_px: int = 640, max_segments: int | None = 400, max_corner_quads: int = 0) -> LineQuads:
    """Quads from straight edge segments (``LineQuads``), at most ``max_quads`` from three or
    four sides and ``max_corner_quads`` from two.

    The segments are found on the frame scaled down by an integer factor, at least 2, to at
    most ``max_width_px`` wide (1280 and 1920 px: 640 px): LSD's cost grows with the pixels (at
    3840x2160 and half width it took 83 ms on clutter), and tags too small to be seen there
    decode or verify by the other stages.
    On the analysis seeds 100 and 101 of ``bench --hard --severe`` (default pad), 360-640 px
    gave the same pose rates, 2-4 ms faster at 400 px; but on glare and occlusion frames of
    other pads (any-pad model, seeds 5-9) 427 px found 68 poses where 640 px found 76, and 2
    were off (none at 640): the width stays 640.

    Only the ``max_segments`` longest segments pair up (the search below is quadratic in
    them): a frame of blurred water with sensor noise, contrast-normalised, gave 1703
    segments and took 205 ms here, 64 ms with 400. On the 408 frames this stage sees on seed
    100 of ``bench --hard --severe`` (raw and normalised; 90 segments median, 1148 p99) 400
    gave the same quads as no limit on every frame (200: 10 differed).
    """
    import cv2

    h, w = gray.shape[:2]
    # an integer factor: OpenCV's area averaging is 3x faster there than at a fractional one
    scale = 1.0 / max(2, int(np.ceil(w / max_width_px)))
    small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    min_side = max(min_side_px * scale, 4.0)  # shortest side, in the scaled frame's pixels
    seg = _segments(small, max_segments)
    if seg is None or len(seg[0]) < 2:
        return LineQuads([], [])
    p, d, nrm, length = seg
    n = len(p)
    mid = p + 0.5 * length[:, None] * d
    # every test below is on dot products of one segment's direction or normal with another's
    # midpoint or direction: (n, n) matrices from three products, cheaper than gathering pairs
    dd = d @ d.T  # cos of the angle between segments i and j
    nm = nrm @ mid.T  # nm[i, j] = nrm_i . mid_j, so (mid_j - mid_i) . nrm_i = nm[i, j] - nm[i, i]
    dm = d @ mid.T
    across = nm - np.diag(nm)[:, None]  # how far j lies on i's bright side
    along = dm - np.diag(dm)[:, None]  # how far j lies along i
    # opposite sides: parallel-ish, bright sides facing each other, apart by a plausible side
    ok = (np.abs(dd) >= _PARALLEL_COS) & (across > 0) & (across.T > 0) & (across >= min_side) \
        & (np.abs(along) < across)  # facing, not offset
    i, j = np.nonzero(np.triu(ok, 1))
    sep = across[i, j]
    order = np.argsort(-np.minimum(length[i], length[j]))[:_MAX_PAIRS]
    i, j, sep = i[order], j[order], sep[order]
    # two opposite pairs, about perpendicular, about as far apart: a quad
    a, b = np.triu_indices(len(i), 1)
    ok = (np.abs(dd[i[a], i[b]]) <= _PERP_COS) & (sep[a] < 4 * sep[b]) & (sep[b] < 4 * sep[a])
    a, b = a[ok], b[ok]
    sides = np.stack([i[a], i[b], j[a], j[b]], axis=1)  # around the quad: A1, B1, A2, B2
    c4, s4 = _quads(p[sides], d[sides], length[sides], np.ones((len(a), 4), bool), min_side)
    # three sides seen (glare or an occluder over the fourth): an opposite pair and one segment
    # across it; the fourth side parallel to that one, as far from it as the pair is apart
    off = across[i]  # (pairs, n): how far segment k lies inside pair a, from its first side
    k = np.arange(n)
    ok = (np.abs(dd[i]) <= _PERP_COS) & (k != i[:, None]) & (k != j[:, None]) & (off > 0) & (off < sep[:, None])
    a, k = np.nonzero(ok)
    P = np.stack([p[i[a]], p[k], p[j[a]], p[k] + sep[a][:, None] * nrm[k]], axis=1)
    D = np.stack([d[i[a]], d[k], d[j[a]], d[k]], axis=1)
    Ls = np.stack([length[i[a]], length[k], length[j[a]], np.zeros(len(a))], axis=1)
    seen = np.ones((len(a), 4), bool)
    seen[:, 3] = False
    c3, s3 = _quads(P, D, Ls, seen, min_side)
    corners = np.concatenate([c4, c3])
    score = np.concatenate([s4, s3 - 1.0])  # any four-sided quad first
    out = _best(corners, score, scale, min_side, max_quads, [])
    if max_corner_quads <= 0:
        return LineQuads(out, [])
    cq, cs = _corner_quads(p, d, nrm, length, dd, min_side)
    return LineQuads(out, _best(cq, cs, scale, min_side, max_corner_quads, out))


def _best(corners, score, scale, min_side, limit, before) -> list[np.ndarray]:
    """Up to ``limit`` convex quads among ``corners``, best ``score`` first, in full-resolution
    pixels and libapriltag's rotational sense, none a near duplicate of another or of ``before``
    (``quad_overlaps`` with NEAR_DUPLICATE, here on arrays: corner quads come by the hundred, most
    of them near duplicates, and the pairwise calls took 6 ms a frame)."""
    import cv2

    out: list[np.ndarray] = []
    if limit <= 0 or len(corners) == 0:
        return out
    full = (corners + 0.5) / scale - 0.5

    def size_centre(q):  # (m, 4, 2) -> sizes (m,), centres (m, 2), as quad_overlaps has them
        a, b = q[:, 2] - q[:, 0], q[:, 3] - q[:, 1]
        return np.sqrt(np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) / 2), q.mean(axis=1)

    size, centre = size_centre(full)
    if before:
        kept_size, kept_centre = size_centre(np.asarray(before, float))
    else:
        kept_size, kept_centre = np.zeros(0), np.zeros((0, 2))
    tol_c, tol_s = NEAR_DUPLICATE["centre_tol"], NEAR_DUPLICATE["scale_tol"]
    for k in np.argsort(-score):
        if len(out) >= limit:
            break
        big = np.maximum(size[k], kept_size)
        dup = (size[k] > 0) & (kept_size > 0) & (big / np.maximum(np.minimum(size[k], kept_size), 1e-12) < tol_s) \
            & (((centre[k] - kept_centre) ** 2).sum(axis=1) < (tol_c * big) ** 2)
        if dup.any():
            continue
        q = corners[k].astype(np.float32)
        area = cv2.contourArea(q, oriented=True)
        if not cv2.isContourConvex(q) or abs(area) < min_side ** 2:
            continue
        out.append(full[k][::-1].copy() if area > 0 else full[k])
        kept_size, kept_centre = np.append(kept_size, size[k]), np.vstack([kept_centre, centre[k]])
    return out


def _corner_quads(p, d, nrm, length, dd, min_side):
    """(corners (m, 4, 2), score (m,)): squares on two adjacent sides only (a bar and a glare blob
    together hide the other two): two about perpendicular segments, each on one ray from where
    their lines meet, each bright towards the other; the square's side the longer reach."""
    i, k = np.nonzero(np.triu(np.abs(dd) <= _PERP_COS, 1))
    if len(i) == 0:
        return np.zeros((0, 4, 2)), np.zeros(0)
    c, _ = _intersect(p[i], d[i], p[k], d[k])

    def ray(a):  # unit vector from the corner along segment a, its near and far reach
        s0 = ((p[a] - c) * d[a]).sum(axis=1)
        s1 = s0 + length[a]
        sign = np.where(s0 + s1 >= 0, 1.0, -1.0)
        near = np.minimum(s0 * sign, s1 * sign)
        return d[a] * sign[:, None], near, np.maximum(s0 * sign, s1 * sign)

    ui, ni, fi = ray(i)
    uk, nk, fk = ray(k)
    side = np.maximum(fi, fk)
    ok = ((nrm[i] * uk).sum(axis=1) > 0) & ((nrm[k] * ui).sum(axis=1) > 0) \
        & (ni > -0.1 * side) & (nk > -0.1 * side) & (ni < 0.5 * side) & (nk < 0.5 * side) \
        & (side >= min_side) & (length[i] + length[k] >= _MIN_CORNER_COVER * 2 * side)
    c, ui, uk, side = c[ok], ui[ok], uk[ok], side[ok]
    s = side[:, None]
    q = np.stack([c, c + s * ui, c + s * (ui + uk), c + s * uk], axis=1)
    return q, (length[i][ok] + length[k][ok]) / (2 * side)
