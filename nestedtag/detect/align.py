"""Corners from the whole printed layer: its code aligned to the frame (ECC, a homography).

The edge refinement (refine.py) places each side from the border's step edge alone. On a
small tag under heavy noise, or with a glare blob or an occluder over part of its border,
that edge is too faint or too short, and the corners the CNN and the refinement give stay
5-15 px off on a 40-60 px tag, most of a cell: the cell read then fails on a quad the CNN
called the pad at 0.97-1.00 (``bench --hard --severe``, low contrast with glare or
occlusion). The layer's printed picture is known, its code cells included, so every pixel of
the tag can place it: OpenCV's ``findTransformECC`` fits the homography that maximises the
correlation between the layer's raster (its inner layers drawn in its hole) and the frame,
with the pixels that show something in front of the pad (a foggy frame's ``unknown`` mask)
left out, starting from the corners at hand.

It only proposes corners. A layer found this way still needs its cells to read as its code
on the new corners, by the same rule as any other read.

Under motion blur the cells do not read: a 15-45 px smear mixes each cell with its
neighbours, and the true corners of a pad the CNN called the pad at 1.00 read 6-19 cells
wrong (severe motion blur + occlusion frames). The frame's blur is known, though (its
direction and length, deblur.py), and the printed picture smeared the same way is what the
frame shows: ``blur`` smears the template by it, and :func:`code_margin` asks whether the
layer's own code explains the frame better than every other code of the family in its place,
in every quarter turn, would (the whole picture's correlation, not cell by cell).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from nestedtag.geometry.quad import mean_side
from nestedtag.pad import PadSpec
from nestedtag.pad.texture import pad_cells, pixels_from_pad

__all__ = ["align_to_code", "code_margin"]

_MIN_PPC, _MAX_PPC = 3, 12  # template pixels per cell: about the frame's, within these
_ITERATIONS, _EPS = 60, 1e-5
_SIGMA = 1.1  # frame pixels: both images are smoothed by the same physical width (the frames are
# noisy). ECC's own smoothing (one kernel in each image's pixels) blurred the template, drawn at
# another scale, by another width, and pulled the corners 0.15-0.25 px inwards on clean renders
# (0.24 % of range at 0.9 m); a template blurred to the frame's scale: see test_align.py
_MARGIN_PPC = 6  # code_margin's template pixels per cell at most (its cost grows with the square;
# a smear spans cells: 6 and 12 gave leads within 0.011 on seed 100's smeared layers, vs 32 codes)


@lru_cache(maxsize=32)
def _template(spec: PadSpec, layer: int, ppc: int) -> tuple[np.ndarray, np.ndarray]:
    """(raster (10 ppc, 10 ppc) float32 in grey levels, the layer's corners (4, 2) in its pixels):
    the layer's whole printed tag, its inner layers in the hole."""
    import cv2

    grid = pad_cells(spec)  # the pad at one pixel per innermost cell
    n = grid.shape[0]
    L = spec.layers[layer]
    o = pixels_from_pad(L.outline_m, spec.size_m, n)
    x0, y0 = int(round(o[:, 0].min() + 0.5)), int(round(o[:, 1].min() + 0.5))
    w = int(round(o[:, 0].max() - o[:, 0].min()))
    crop = grid[y0:y0 + w, x0:x0 + w]
    size = 10 * ppc
    interp = cv2.INTER_AREA if w > size else cv2.INTER_NEAREST
    raster = cv2.resize(crop, (size, size), interpolation=interp) * 255.0
    s = size / w
    corners = (pixels_from_pad(L.corners_m, spec.size_m, n) - [x0, y0] + 0.5) * s - 0.5
    return raster.astype(np.float32), corners


def align_to_code(gray: np.ndarray, corners: np.ndarray, spec: PadSpec, layer: int,
                  mask: np.ndarray | None = None, max_move: float = 0.35,
                  blur: tuple[float, float] | None = None, reject_outliers: bool = False
                  ) -> tuple[np.ndarray, float] | None:
    """(corners (4, 2), correlation) of the layer aligned to the frame from ``corners`` (the
    layer's, in its order), or None where ECC does not converge, moves a corner by more than
    ``max_move`` of the side (it went to another structure), or where the layer's printed tag
    runs out of the frame.

    mask : (h, w) uint8, nonzero where the frame's pixels show the pad (None: all of them).
    blur : (length px, angle deg as for ``scene.degrade.motion_blur_kernel``) of a straight
        motion blur over the frame: the template is smeared by it (None: a sharp frame).
    reject_outliers : fit a second time without the pixels the first fit leaves unexplained
        (``_outliers``: a bar across the tag, a glare halo); the correlation is then the
        second fit's, over the pixels kept, and None where under _OUTLIER_MIN_KEPT of the
        tag's pixels are kept.
    """
    import cv2

    c = np.asarray(corners, float)
    side = mean_side(c)
    ppc = _ppc(side)
    tc = _template(spec, layer, ppc)[1]
    n = 10 * ppc - 0.5
    outline = cv2.perspectiveTransform(np.float32([[[-0.5, -0.5], [n, -0.5], [n, n], [-0.5, n]]]),
                                       cv2.getPerspectiveTransform(tc.astype(np.float32), c.astype(np.float32)))[0]
    if (outline < 0).any() or (outline[:, 0] > gray.shape[1] - 1).any() or (outline[:, 1] > gray.shape[0] - 1).any():
        return None  # the printed tag runs out of the frame: what is left of it placed a 550 px one 1.3 px off
    # the frame near the tag (a side around it): ECC differentiates and warps all it is given
    x0, y0 = np.maximum(np.floor(c.min(axis=0) - side).astype(int), 0)
    x1, y1 = np.ceil(c.max(axis=0) + side).astype(int) + 1
    img = gray[y0:y1, x0:x1].astype(np.float32)
    if img.shape[0] < 8 or img.shape[1] < 8:
        return None
    if mask is not None:
        # the masked pixels take the mean of those shown before the smoothing, so that a masked
        # blob's grey levels do not bleed into the pixels beside it (a saturated one over a
        # 4 %-contrast tag pulled the fit 2-4 px)
        mask = np.ascontiguousarray(mask[y0:y1, x0:x1])
        shown = mask > 0
        if not shown.any():
            return None
        img[~shown] = img[shown].mean()
    img = cv2.GaussianBlur(img, (0, 0), _SIGMA)
    tpl, tc = _smoothed(spec, layer, ppc, side, _template_blur(blur, tc, c))
    warp = cv2.getPerspectiveTransform(tc.astype(np.float32), (c - [x0, y0]).astype(np.float32))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, _ITERATIONS, _EPS)
    try:
        cc, warp = cv2.findTransformECC(tpl, img, warp.astype(np.float32),
                                        cv2.MOTION_HOMOGRAPHY, criteria, mask, 1)
        if reject_outliers:
            kept = _outliers(img, tpl, warp, mask, side / 6)
            if kept is None:
                return None
            cc, warp = cv2.findTransformECC(tpl, img, warp, cv2.MOTION_HOMOGRAPHY, criteria, kept, 1)
    except cv2.error:  # no convergence, or a singular system (a flat patch)
        return None
    out = cv2.perspectiveTransform(tc.reshape(-1, 1, 2).astype(np.float32), warp).reshape(4, 2) + [x0, y0]
    out = out.astype(float)
    if not np.all(np.isfinite(out)) or np.linalg.norm(out - c, axis=1).max() > max_move * side:
        return None
    return out, float(cc)


_OUTLIER_SHARE = 0.5  # a pixel is unexplained this share of the tag's black-to-white span off the fitted template
_OUTLIER_MIN_BLOB = 0.6  # cells: unexplained pixels count where they make a blob this wide
_OUTLIER_MIN_KEPT = 0.3  # of the tag's pixels, for a fit without the unexplained ones


def _outliers(img: np.ndarray, tpl: np.ndarray, warp: np.ndarray, mask: np.ndarray | None,
              cell_px: float) -> np.ndarray | None:
    """The mask (uint8) of the pixels of ``img`` a second fit may use: those ``mask`` allows
    (all where None) less the ones the template warped by ``warp`` leaves unexplained. Gain and
    offset are fitted by least squares over the printed tag; a pixel is unexplained more than
    _OUTLIER_SHARE of the tag's black-to-white span off, and counts only in a blob at least
    _OUTLIER_MIN_BLOB of a cell (``cell_px``) wide (not the thin lines a fit a few px off leaves
    along every edge), grown by a pixel. None where under _OUTLIER_MIN_KEPT of the tag's pixels
    are left.

    A bar across the tag or a glare halo over it is not in the template: a fit over every
    pixel settles where it explains them best, 3-4 px off on a 50-110 px tag, with a
    correlation of 0.6-0.7 (glare + occlusion frames of a fresh severe draw, seed 10131)."""
    import cv2

    h, w = img.shape
    pred = cv2.warpPerspective(tpl, warp, (w, h), flags=cv2.INTER_LINEAR)
    tag = cv2.warpPerspective(np.ones_like(tpl, np.uint8), warp, (w, h), flags=cv2.INTER_NEAREST) > 0
    use = tag if mask is None else tag & (mask > 0)
    n = int(use.sum())
    if n < 16:
        return None
    x, y = pred[use].astype(np.float64), img[use].astype(np.float64)
    gain, offset = np.polyfit(x, y, 1)
    res = np.abs(img - (gain * pred + offset))
    bad = (use & (res > _OUTLIER_SHARE * abs(gain) * float(np.ptp(tpl)))).view(np.uint8)
    # blobs and bars, not the thin lines along every edge a fit a few px off leaves
    k = max(3, int(round(_OUTLIER_MIN_BLOB * cell_px)) | 1)
    bad = cv2.morphologyEx(bad, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    bad = cv2.dilate(bad, np.ones((3, 3), np.uint8)).view(bool)
    if (use & ~bad).sum() < _OUTLIER_MIN_KEPT * tag.sum():
        return None
    out = np.ones((h, w), np.uint8) if mask is None else (mask > 0).astype(np.uint8)
    out[bad] = 0
    return out


def code_margin(gray: np.ndarray, corners: np.ndarray, spec: PadSpec, layer: int,
                blur: tuple[float, float] | None = None) -> float:
    """How much better the layer's printed tag (its inner layers in its hole), smoothed and
    smeared as in :func:`align_to_code`, correlates with the frame at ``corners`` than the best
    other code of the family printed in its place, any id in any quarter turn: the correlation's
    lead. -1 where the printed tag runs out of the frame.

    Every code at once: the template is linear in its code bits (a fixed part, the rings and
    the hole, plus one smeared cell pattern per bit), so the correlation's numerator and norm
    for all 4 x 42,211 codes come from 48 cell patterns and two small matrix products."""
    import cv2

    c = np.asarray(corners, float)
    side = mean_side(c)
    ppc = min(_ppc(side), _MARGIN_PPC)
    tc0 = _template(spec, layer, ppc)[1]
    fixed, cells, tc = _code_parts(spec, layer, ppc, side, _template_blur(blur, tc0, c))
    H = cv2.getPerspectiveTransform(tc.astype(np.float32), c.astype(np.float32))
    n = fixed.shape[0] - 0.5
    outline = cv2.perspectiveTransform(np.float32([[[-0.5, -0.5], [n, -0.5], [n, n], [-0.5, n]]]), H)[0]
    if (outline < 0).any() or (outline[:, 0] > gray.shape[1] - 1).any() or (outline[:, 1] > gray.shape[0] - 1).any():
        return -1.0
    # the frame in the template's pixels, smoothed as align_to_code smooths it (in its own pixels)
    x0, y0 = np.maximum(np.floor(outline.min(axis=0)).astype(int) - 4, 0)
    x1, y1 = np.ceil(outline.max(axis=0)).astype(int) + 5
    crop = cv2.GaussianBlur(gray[y0:y1, x0:x1].astype(np.float32), (0, 0), _SIGMA)
    shift = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], float)
    seen = cv2.warpPerspective(crop, shift @ H, fixed.shape[::-1], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    seen = (seen - seen.mean()).ravel().astype(np.float64)
    # a code's template: fixed + sum over its white bits of cells[k]; centred, as the correlation is
    f = fixed.ravel().astype(np.float64)
    f -= f.mean()
    Q = cells.reshape(len(cells), -1).astype(np.float64)
    Q -= Q.mean(axis=1, keepdims=True)
    r, h, G = Q @ seen, Q @ f, Q @ Q.T
    bits, own = _family_bits(), spec.layers[layer].tag_id
    norm = max(float(np.sqrt(seen @ seen)), 1e-9)
    best_other, ours = -np.inf, 0.0
    for turn, perm in enumerate(_turns()):
        # every code turned: its bit k is the unturned code's bit perm[k], so the turn moves the
        # per-bit terms instead of the (n, nbits) code bits
        rp, hp, Gp = np.empty_like(r), np.empty_like(h), np.empty_like(G)
        rp[perm], hp[perm] = r, h
        Gp[np.ix_(perm, perm)] = G
        num = float(seen @ f) + bits @ rp.astype(np.float32)
        quad = ((bits @ Gp.astype(np.float32)) * bits).sum(axis=1)
        cc = num / (np.sqrt(np.maximum(float(f @ f) + 2 * (bits @ hp.astype(np.float32)) + quad, 1e-9)) * norm)
        if turn == 0:
            ours = float(cc[own])
            cc[own] = -np.inf
        best_other = max(best_other, float(cc.max()))
    return ours - best_other


@lru_cache(maxsize=1)
def _turns() -> tuple[np.ndarray, ...]:
    """For each quarter turn of the 10x10 grid (0 first): the permutation of the code bits it
    makes (the rings and the hole turn onto themselves)."""
    from nestedtag.pad.spec import code_bit_cells

    rows, cols = code_bit_cells()
    index = np.full((10, 10), -1)
    index[rows, cols] = np.arange(len(rows))
    out = tuple(np.rot90(index, k)[rows, cols] for k in range(4))
    assert all((p >= 0).all() for p in out)
    return out


@lru_cache(maxsize=1)
def _family_bits() -> np.ndarray:
    """(n, nbits) float32 0/1: every code of the family, bit k as in ``code_bit_cells``."""
    from nestedtag.detect.cells import _code_book

    codes, _, _, weights = _code_book()
    return ((codes[:, None] & weights[None, :]) > 0).astype(np.float32)


def _code_parts(spec: PadSpec, layer: int, ppc: int, side: float, kernel: tuple[int, float] | None):
    """(fixed part, (nbits, h, w) one per code bit's white cell, the template's corners): the
    layer's template (:func:`_smoothed`) split into what every code shares (rings, hole, black
    code cells) and each bit's contribution, all smoothed and smeared alike."""
    from nestedtag.pad.spec import code_bit_cells

    rows, cols = code_bit_cells()
    tpl, _ = _template(spec, layer, ppc)
    black = tpl.copy()
    for r, c in zip(rows, cols):
        black[r * ppc:(r + 1) * ppc, c * ppc:(c + 1) * ppc] = 0.0
    ((fixed, shift),) = _smoothed_rasters([black], ppc, side, kernel, 127.5)
    parts = []
    for r, c in zip(rows, cols):
        one = np.zeros_like(tpl)
        one[r * ppc:(r + 1) * ppc, c * ppc:(c + 1) * ppc] = 255.0
        parts.append(one)
    smeared = [t for t, _ in _smoothed_rasters(parts, ppc, side, kernel, 0.0)]
    return fixed, np.stack(smeared), _template(spec, layer, ppc)[1] + shift


def _ppc(side: float) -> int:
    """Template pixels per cell for a border square ``side`` px wide (the corners span 6 cells)."""
    return int(np.clip(round(side / 6), _MIN_PPC, _MAX_PPC))


def _template_blur(blur: tuple[float, float] | None, tc: np.ndarray, corners: np.ndarray) -> tuple[int, float] | None:
    """The frame's motion blur (length px, angle deg) in the template's pixels: through the
    homography's local derivative at the tag's centre; None for none (or under 2 px)."""
    import cv2

    if blur is None:
        return None
    length, angle = blur
    a = np.radians(angle)
    v = np.array([np.cos(a), -np.sin(a)]) * length  # on screen: y down, the angle counter-clockwise
    H = cv2.getPerspectiveTransform(tc.astype(np.float32), np.asarray(corners, np.float32))
    m = tc.mean(axis=0)
    p = cv2.perspectiveTransform(np.float32([[m + [0.5, 0], m - [0.5, 0], m + [0, 0.5], m - [0, 0.5]]]), H)[0]
    u = np.linalg.solve(np.column_stack([p[0] - p[1], p[2] - p[3]]), v)
    n = int(round(float(np.linalg.norm(u))))
    return (n, float(np.degrees(np.arctan2(-u[1], u[0])))) if n >= 2 else None


def _smoothed(spec: PadSpec, layer: int, ppc: int, side: float,
              kernel: tuple[int, float] | None) -> tuple[np.ndarray, np.ndarray]:
    """(template, its corners): the layer's printed tag (its inner layers in the hole) smoothed
    by the frame's smoothing in its own pixels and smeared by ``kernel`` (template px, deg)."""
    tpl, tc = _template(spec, layer, ppc)
    ((out, shift),) = _smoothed_rasters([tpl], ppc, side, kernel, 127.5)
    return out, tc + shift


def _smoothed_rasters(rasters, ppc: int, side: float, kernel: tuple[int, float] | None,
                      margin: float) -> list[tuple[np.ndarray, float]]:
    """[(raster smoothed and smeared, the shift of its pixels)] for rasters of a layer's
    template: on a margin of ``margin`` grey (what lies around the printed tag is unknown:
    127.5; 0 for a part of a template, linear in its pixels)."""
    import cv2

    from nestedtag.scene.degrade import motion_blur_kernel

    sigma = max(_SIGMA * ppc / (side / 6), 0.3)
    # the template, smoothed as the frame is, on a grey margin, then cut to the tag's inside by
    # two of the smoothing's sigmas: its edge pixels are the tag's own, not a reflection of the
    # edge the smoothing invents (that pulled the fit 0.05-0.2 px). Cut by half a cell instead:
    # severe seeds 100 / 101 1 and 1 pose fewer. A motion blur smears it after the smoothing,
    # on a margin wide enough for its half length
    pad = ppc + (kernel[0] // 2 + 1 if kernel is not None else 0)
    cut = ppc + max(1, int(np.ceil(2 * sigma)))
    drop = cut + pad - ppc
    k = motion_blur_kernel(*kernel) if kernel is not None else None
    out = []
    for raster in rasters:
        t = cv2.copyMakeBorder(raster, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=margin)
        t = cv2.GaussianBlur(t, (0, 0), sigma)
        if k is not None:
            t = cv2.filter2D(t, -1, k, borderType=cv2.BORDER_REPLICATE)
        out.append((np.ascontiguousarray(t[drop:-drop, drop:-drop]), float(ppc - cut)))
    return out
