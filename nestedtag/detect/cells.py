"""A soft read of a tag's cells: does this quad carry this layer's code?

For a quad the CNN accepted, sample every cell centre through the layer's
homography, threshold at the midpoint of its own black and white border rings,
and compare with the cells the layer must show. Cells washed out by glare
(near saturation) or lost in shadow count as unknown, not as errors, and so do code
cells under an occluder where the tag's rings show one (``_occluded``). A quad
with enough known cells and few mismatches carries the code; random boxes and
tiles don't (tagCustom48h12 codes differ in at least 12 bits). The detector uses
this to let a single CNN-verified layer make a pose without a decoded one.
:func:`banded_readings` goes further where a bar crosses the tag: the straight band through
the ring cells that read the other way is unknown as a whole (``_band``).
"""

from __future__ import annotations

import numpy as np

from nestedtag.geometry.quad import apply_homography, homography_from_quads
from nestedtag.pad import HOLE, Layer
from nestedtag.pad.spec import code_bit_cells

__all__ = ["cell_agreement", "cell_agreement_any_order", "best_other_code", "banded_readings"]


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


_DATA = ~(_RING | _WHITE)  # code cells (and the hole)
_MIN_RING_HITS = 2  # white-ring cells reading black that mark an occluder (noise flips one)
_MIN_RING_CELLS = 4  # of each ring's cells (32 black, 24 white) in view to set the threshold


def _occluded(white: np.ndarray) -> np.ndarray:
    """(10, 10) bool: code cells a dark occluder covers, as far as the rings show. White-ring
    cells that read black (at least _MIN_RING_HITS) are under something dark, and so are the
    black-reading code cells joined to them (4-neighbours, through such cells): they are
    unknown, not wrong. A dark bar across a tag turns its inner code cells black, and a read
    that counted them as mismatches refused a layer whose outer code ring (36 of the 48 cells)
    was in plain view.

    Only dark occluders: the same rule for bright ones (black-ring cells reading white) added
    poses on occlusion frames but also let in wrong ones under glare, whose near-saturated
    cells read as a bright occluder (any-pad model, glare and occlusion frames of seeds 5-9:
    92 right and 2 wrong poses against 82 and 0 with dark occluders only, 76 and 0 without)."""
    import cv2

    wrong = _WHITE & ~white
    if wrong.sum() < _MIN_RING_HITS:
        return np.zeros((10, 10), bool)
    _, lab = cv2.connectedComponents((wrong | (_DATA & ~white)).astype(np.uint8), connectivity=4)
    hit = np.unique(lab[wrong])
    return np.isin(lab, hit[hit > 0]) & _DATA


def _reading(vals: np.ndarray, inside: np.ndarray, occluded_unknown: bool):
    """(white, usable) (10, 10) bool: each cell read against the midpoint of the tag's own black
    and white rings, and whether its reading counts (in the frame, not clipped, not under an
    occluder); None where the rings are too alike (bright - dark < 20) to read anything.
    Cell for cell, so a grid turned by quarter turns reads as the turned reading (both rings
    turn onto themselves)."""
    usable = inside & (vals < 250) & (vals > 5)  # saturated or black-clipped: unknown
    # the threshold from the ring cells that show the tag: one out of the frame, black-clipped
    # or under an occluder's 0 says nothing of its grey level. A saturated one stays: glare over
    # the white ring still says it is bright (without them a blob over it left no threshold:
    # classic bench --hard glare 90 -> 66 %)
    shown = inside & (vals > 5)
    ring, white_ring = vals[_RING & shown], vals[_WHITE & shown]
    if ring.size < _MIN_RING_CELLS or white_ring.size < _MIN_RING_CELLS:
        return None
    dark, bright = np.median(ring), np.median(white_ring)
    if bright - dark < 20:
        return None
    white = vals > (dark + bright) / 2
    if occluded_unknown:
        usable &= ~_occluded(white)
    return white, usable


_BAND_SPAN = 4  # cells: rings' wrong cells this far apart along their axis lie on a band across the tag
_BAND_MARGIN = 0.75  # cells beyond the farthest wrong ring cell's distance from the band's axis
_MIN_BAND_HITS = 2


def _band(white: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """(10, 10) bool: the cells an occluder across the tag covers, as the rings show it. Every
    tag of the family has the same black and white rings, so a ring cell that reads the other
    way is under something (a bright bar reads white on the black ring, a dark one black on the
    white ring) whatever the code. Where such cells lie far apart (a bar across the tag) they
    span a straight band: the line through them (their principal axis) and every cell within the
    farthest one's distance of it, plus _BAND_MARGIN; where they lie together (a bar over one
    side, a small blob), those cells and their 8 neighbours. A bright bar over the code cells
    reads white like the print: only the black ring shows it, two cells from the inner code
    (``_occluded``'s flood through cells reading black cannot follow it there)."""
    import cv2

    wrong = ((_RING & white) | (_WHITE & ~white)) & usable
    ys, xs = np.nonzero(wrong)
    if len(ys) < _MIN_BAND_HITS:
        return np.zeros((10, 10), bool)
    pts = np.stack([xs, ys], 1).astype(float)
    mid = pts.mean(axis=0)
    axis = np.linalg.svd(pts - mid)[2][0]
    if np.ptp((pts - mid) @ axis) < _BAND_SPAN:
        return cv2.dilate(wrong.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
    normal = np.array([-axis[1], axis[0]])
    gy, gx = np.mgrid[0:10, 0:10]
    across = np.abs((np.stack([gx, gy], -1) - mid) @ normal)
    return across <= np.abs((pts - mid) @ normal).max() + _BAND_MARGIN


def banded_readings(gray: np.ndarray, corners: np.ndarray, layers) -> np.ndarray | None:
    """(len(layers), 4, 2) int as :func:`cell_agreement_any_order` (code cells only), with the
    cells of an occluder's band across the tag (``_band``) unknown as well as those of
    ``_reading``; None where the quad's cells do not read at all."""
    read = _reading(*_sample(gray, corners, layers[0]), True)
    if read is None:
        return None
    white, usable = read
    return _any_order(white, usable & ~_band(white, usable), layers, True)


def _any_order(white: np.ndarray, usable: np.ndarray, layers, data_only: bool) -> np.ndarray:
    """(len(layers), 4, 2) int: (known, mismatching) of a reading as each layer in each corner
    order r (see cell_agreement_any_order)."""
    # the grid read at np.roll(corners, -r) is this reading turned by -r quarter turns: (4, 10, 10)
    white, usable = (np.stack([np.rot90(x, -r) for r in range(4)]) for x in (white, usable))
    want = np.stack([layer.cells() for layer in layers])[:, None]  # (layers, 1, 10, 10)
    out = np.zeros((len(layers), 4, 2), int)
    out[..., 0], out[..., 1] = _compare(white, usable, want, data_only)
    return out


def _compare(white: np.ndarray, usable: np.ndarray, want: np.ndarray, data_only: bool):
    """(known, mismatching) counts over the last two axes (any leading axes broadcast)."""
    known = usable & (want != HOLE)
    if data_only:
        known &= _DATA
    mism = known & (white != (want == 1))
    return known.sum(axis=(-2, -1)), mism.sum(axis=(-2, -1))


def cell_agreement(gray: np.ndarray, corners: np.ndarray, layer: Layer, data_only: bool = False,
                   occluded_unknown: bool = True) -> tuple[int, int]:
    """(known cells, mismatching cells) over the 10x10 cells outside the hole.

    data_only: count only the 48 code cells, not the black and white rings every tag of
    the family shares (those only set the threshold). occluded_unknown: code cells an
    occluder covers, as the rings show (see _occluded), are unknown rather than wrong.
    """
    read = _reading(*_sample(gray, corners, layer), occluded_unknown)
    if read is None:
        return 0, 0
    known, mism = _compare(*read, layer.cells(), data_only)
    return int(known), int(mism)


def cell_agreement_any_order(gray: np.ndarray, corners: np.ndarray, layers, data_only: bool = True,
                             occluded_unknown: bool = True) -> np.ndarray:
    """(len(layers), 4, 2) int: (known, mismatching) cells of the quad read as each layer with
    the tag's corner i at the quad's corner (i + r) % 4, for r = 0..3 (a model for any pad
    gives corners in the quad's own order). The cells are sampled once: every layer has the
    same 10x10 grid in its own units, and a cyclic shift of the corners turns it by 90 deg."""
    read = _reading(*_sample(gray, corners, layers[0]), occluded_unknown)
    if read is None:
        return np.zeros((len(layers), 4, 2), int)
    return _any_order(*read, layers, data_only)


_CODE_BOOK = None


def _code_book():
    """(codes (n,) uint64, cell rows (nbits,), cell columns (nbits,), bit weights (nbits,) uint64):
    the family's codes and where each code bit sits in the 10x10 grid (``code_bit_cells``)."""
    global _CODE_BOOK
    if _CODE_BOOK is None:
        from nestedtag.apriltag import load_family

        fam = load_family()
        rows, cols = code_bit_cells()
        _CODE_BOOK = (np.array(fam.codes, np.uint64), rows, cols,
                      np.uint64(1) << np.arange(fam.nbits - 1, -1, -1).astype(np.uint64))
    return _CODE_BOOK


def best_other_code(gray: np.ndarray, corners: np.ndarray, layer: Layer,
                    occluded_unknown: bool = True) -> tuple[int, int, int]:
    """(known code cells, mismatches against the layer's own code as placed, fewest mismatches
    against any other code of the family in any quarter turn, or this code turned).

    A decoder's view of the quad, for refusing a look-alike: the CNN takes other tags of the
    family, nested like ours, for our layers, and their cells then read as their own code
    (0-5 mismatches) and not ours (12-17). (0, 0, 0) where nothing reads."""
    read = _reading(*_sample(gray, corners, layer), occluded_unknown)
    if read is None:
        return 0, 0, 0
    codes, rows, cols, weights = _code_book()
    own = layer.tag_id
    best = None
    for r in range(4):
        white, usable = (np.rot90(x, -r)[rows, cols] for x in read)
        value = np.bitwise_or.reduce(weights * white.astype(np.uint64))
        mask = np.bitwise_or.reduce(weights * usable.astype(np.uint64))
        mism = np.bitwise_count((codes ^ value) & mask)
        if r == 0:
            known, ours = int(usable.sum()), int(mism[own])
            mism[own] = 255
        b = int(mism.min())
        best = b if best is None else min(best, b)
    return known, ours, best
