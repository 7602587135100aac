"""A soft read of a tag's cells: does this quad carry this layer's code?

For a quad the CNN accepted, sample every cell centre through the layer's
homography, threshold at the midpoint of its own black and white border rings,
and compare with the cells the layer must show. Cells washed out by glare
(near saturation) or lost in shadow count as unknown, not as errors. A quad
with enough known cells and few mismatches carries the code; random boxes and
tiles don't (tagCustom48h12 codes differ in at least 12 bits). The detector uses
this to let a single CNN-verified layer make a pose without a decoded one.
"""

from __future__ import annotations

import numpy as np

from nestedtag.geometry.quad import apply_homography, homography_from_quads
from nestedtag.pad import HOLE, Layer

__all__ = ["cell_agreement"]


_RING = np.zeros((10, 10), bool)
_RING[1, 1:9] = _RING[8, 1:9] = _RING[1:9, 1] = _RING[1:9, 8] = True  # the black ring
_WHITE = np.zeros((10, 10), bool)
_WHITE[2, 2:8] = _WHITE[7, 2:8] = _WHITE[2:8, 2] = _WHITE[2:8, 7] = True  # the white ring


def _sample(gray: np.ndarray, corners: np.ndarray, layer: Layer) -> tuple[np.ndarray, np.ndarray]:
    """Grey level at every cell centre (10, 10) and whether the centre is in the frame."""
    import cv2

    H = homography_from_quads(layer.corners_m[:, :2], corners)
    g = layer.cell_corners_m[:, :, :2]
    centres = (g[:-1, :-1] + g[1:, 1:]) / 2  # (10, 10, 2) pad frame, row 0 at the top
    px = apply_homography(H, centres.reshape(-1, 2)).astype(np.float32)
    h, w = gray.shape
    inside = (px[:, 0] >= 0) & (px[:, 0] <= w - 1) & (px[:, 1] >= 0) & (px[:, 1] <= h - 1)
    vals = cv2.remap(gray, px[:, 0].reshape(10, 10), px[:, 1].reshape(10, 10), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    return vals, inside.reshape(10, 10)


def _agreement(vals: np.ndarray, inside: np.ndarray, want: np.ndarray, data_only: bool) -> tuple[int, int]:
    dark, bright = np.median(vals[_RING]), np.median(vals[_WHITE])
    if bright - dark < 20:
        return 0, 0
    mid = (dark + bright) / 2
    known = inside & (want != HOLE) & (vals < 250) & (vals > 5)  # saturated or black-clipped: unknown
    if data_only:
        known &= ~(_RING | _WHITE)
    mism = known & ((vals > mid) != (want == 1))
    return int(known.sum()), int(mism.sum())


def cell_agreement(gray: np.ndarray, corners: np.ndarray, layer: Layer, data_only: bool = False) -> tuple[int, int]:
    """(known cells, mismatching cells) over the 10x10 cells outside the hole.

    data_only: count only the 48 code cells, not the black and white rings every tag of
    the family shares (those only set the threshold).
    """
    vals, inside = _sample(gray, corners, layer)
    return _agreement(vals, inside, layer.cells(), data_only)


def cell_agreement_any_order(gray: np.ndarray, corners: np.ndarray, layers, data_only: bool = True) -> np.ndarray:
    """(len(layers), 4, 2) int: (known, mismatching) cells of the quad read as each layer with
    the tag's corner i at the quad's corner (i + r) % 4, for r = 0..3 (a model for any pad
    gives corners in the quad's own order). The cells are sampled once: every layer has the
    same 10x10 grid in its own units, and a cyclic shift of the corners turns it by 90 deg."""
    vals, inside = _sample(gray, corners, layers[0])
    out = np.zeros((len(layers), 4, 2), int)
    dark, bright = np.median(vals[_RING]), np.median(vals[_WHITE])  # both rings turn onto themselves
    if bright - dark < 20:
        return out
    # the grid read at np.roll(corners, -r) is this grid turned by -r quarter turns: (4, 10, 10)
    v = np.stack([np.rot90(vals, -r) for r in range(4)])[None]
    m = np.stack([np.rot90(inside, -r) for r in range(4)])[None]
    want = np.stack([layer.cells() for layer in layers])[:, None]  # (layers, 1, 10, 10)
    # as _agreement, for every layer and order at once
    known = m & (want != HOLE) & (v < 250) & (v > 5)
    if data_only:
        known &= ~(_RING | _WHITE)
    mism = known & ((v > (dark + bright) / 2) != (want == 1))
    out[..., 0] = known.sum(axis=(2, 3))
    out[..., 1] = mism.sum(axis=(2, 3))
    return out
