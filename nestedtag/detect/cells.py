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


def cell_agreement(gray: np.ndarray, corners: np.ndarray, layer: Layer, data_only: bool = False) -> tuple[int, int]:
    """(known cells, mismatching cells) over the 10x10 cells outside the hole.

    data_only: count only the 48 code cells, not the black and white rings every tag of
    the family shares (those only set the threshold).
    """
    import cv2

    H = homography_from_quads(layer.corners_m[:, :2], corners)
    g = layer.cell_corners_m[:, :, :2]
    centres = (g[:-1, :-1] + g[1:, 1:]) / 2  # (10, 10, 2) pad frame, row 0 at the top
    px = apply_homography(H, centres.reshape(-1, 2)).astype(np.float32)
    h, w = gray.shape
    inside = (px[:, 0] >= 0) & (px[:, 0] <= w - 1) & (px[:, 1] >= 0) & (px[:, 1] <= h - 1)
    vals = cv2.remap(gray, px[:, 0].reshape(10, 10), px[:, 1].reshape(10, 10), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).astype(np.float32).reshape(-1)
    want = layer.cells().reshape(-1)
    ring = np.zeros((10, 10), bool)
    ring[1, 1:9] = ring[8, 1:9] = ring[1:9, 1] = ring[1:9, 8] = True  # the black ring
    white = np.zeros((10, 10), bool)
    white[2, 2:8] = white[7, 2:8] = white[2:8, 2] = white[2:8, 7] = True  # the white ring
    dark, bright = np.median(vals[ring.reshape(-1)]), np.median(vals[white.reshape(-1)])
    if bright - dark < 20:
        return 0, 0
    mid = (dark + bright) / 2
    known = inside & (want != HOLE) & (vals < 250) & (vals > 5)  # saturated or black-clipped: unknown
    if data_only:
        known &= ~(ring | white).reshape(-1)
    got = vals > mid
    mism = known & (got != (want == 1))
    return int(known.sum()), int(mism.sum())
