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
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from nestedtag.geometry.quad import mean_side
from nestedtag.pad import PadSpec
from nestedtag.pad.texture import pad_cells, pixels_from_pad

__all__ = ["align_to_code"]

_MIN_PPC, _MAX_PPC = 3, 12  # template pixels per cell: about the frame's, within these
_ITERATIONS, _EPS = 60, 1e-5
_SIGMA = 1.1  # frame pixels: both images are smoothed by the same physical width (the frames are
# noisy). ECC's own smoothing (one kernel in each image's pixels) blurred the template, drawn at
# another scale, by another width, and pulled the corners 0.15-0.25 px inwards on clean renders
# (0.24 % of range at 0.9 m); a template blurred to the frame's scale: see test_align.py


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
                  mask: np.ndarray | None = None, max_move: float = 0.35) -> tuple[np.ndarray, float] | None:
    """(corners (4, 2), correlation) of the layer aligned to the frame from ``corners`` (the
    layer's, in its order), or None where ECC does not converge, moves a corner by more than
    ``max_move`` of the side (it went to another structure), or where the layer's printed tag
    runs out of the frame.

    mask : (h, w) uint8, nonzero where the frame's pixels show the pad (None: all of them).
    """
    import cv2

    c = np.asarray(corners, float)
    side = mean_side(c)
    ppc = int(np.clip(round(side / 6), _MIN_PPC, _MAX_PPC))  # the corners span 6 cells
    tpl, tc = _template(spec, layer, ppc)
    n = tpl.shape[0] - 0.5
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
    # the template, smoothed as the frame is, on a grey margin (what lies around the printed tag
    # is unknown), then cut to the tag's inside by two of the smoothing's sigmas: its edge pixels
    # are the tag's own, not a reflection of the edge the smoothing invents (that pulled the fit
    # 0.05-0.2 px). Cut by half a cell instead: severe seeds 100 / 101 1 and 1 pose fewer
    sigma = max(_SIGMA * ppc / (side / 6), 0.3)
    pad = ppc
    cut = pad + max(1, int(np.ceil(2 * sigma)))
    tpl = cv2.copyMakeBorder(tpl, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=127.5)
    tpl = cv2.GaussianBlur(tpl, (0, 0), sigma)
    tpl = np.ascontiguousarray(tpl[cut:-cut, cut:-cut])
    tc = tc + pad - cut
    warp = cv2.getPerspectiveTransform(tc.astype(np.float32), (c - [x0, y0]).astype(np.float32))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, _ITERATIONS, _EPS)
    try:
        cc, warp = cv2.findTransformECC(tpl, img, warp.astype(np.float32),
                                        cv2.MOTION_HOMOGRAPHY, criteria, mask, 1)
    except cv2.error:  # no convergence, or a singular system (a flat patch)
        return None
    out = cv2.perspectiveTransform(tc.reshape(-1, 1, 2).astype(np.float32), warp).reshape(4, 2) + [x0, y0]
    out = out.astype(float)
    if not np.all(np.isfinite(out)) or np.linalg.norm(out - c, axis=1).max() > max_move * side:
        return None
    return out, float(cc)
