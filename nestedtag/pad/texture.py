"""The pad as a picture: its cells on one fine grid, and exact area-averaged rasters.

Every raster of the pad (the printed PNG, the renderer's texture) comes from
:func:`pad_image`, which gives each pixel the exact share of white inside it.
The pad is piecewise constant on a grid of the innermost layer's cells, so the
pixel box filter is separable and exact at any resolution, with no supersampling.
"""

from __future__ import annotations

import numpy as np

from .spec import HOLE, HOLE_CELLS, TOTAL_CELLS, PadSpec

__all__ = ["pad_cells", "pad_image", "pixels_from_pad"]


def pad_cells(spec: PadSpec) -> np.ndarray:
    """(n, n) float32 in {0, 1}: the whole pad on a grid of the innermost layer's cells.

    n = 10 * 5**(len(layers) - 1); row 0 at the top as printed. The innermost
    layer's own hole is black (as libapriltag's ``apriltag_to_image`` draws it).
    """
    n_layers = len(spec.layers)
    grid: np.ndarray | None = None
    for layer in reversed(spec.layers):
        cells = layer.cells().astype(np.float32)
        if grid is None:
            cells[cells == HOLE] = 0.0
            grid = cells
            continue
        up = grid.shape[0] // HOLE_CELLS  # fine cells per cell of this layer
        big = np.kron(np.where(cells == HOLE, 0.0, cells), np.ones((up, up), np.float32))
        h0 = (TOTAL_CELLS - HOLE_CELLS) // 2 * up
        big[h0:h0 + grid.shape[0], h0:h0 + grid.shape[0]] = grid
        grid = big
    assert grid is not None and grid.shape[0] == TOTAL_CELLS * 5 ** (n_layers - 1)
    return grid


def _coverage(n: int, npix: int) -> tuple[np.ndarray, np.ndarray]:
    """1-D box filter from n cells to npix pixels: (npix, k) cell indices and weights.

    Pixel p covers cells [p c, (p + 1) c) with c = n / npix; weights are the
    overlap lengths / c, so each row sums to 1.
    """
    c = n / npix
    k = int(np.ceil(c)) + 1
    lo = np.arange(npix) * c
    first = np.floor(lo).astype(int)
    idx = first[:, None] + np.arange(k)[None, :]
    overlap = np.minimum(idx + 1, lo[:, None] + c) - np.maximum(idx, lo[:, None])
    w = np.clip(overlap, 0.0, None) / c
    return np.minimum(idx, n - 1), w.astype(np.float32)


def pad_image(spec: PadSpec, npix: int, rows: slice | None = None) -> np.ndarray:
    """Area-averaged raster of the pad alone, (npix, npix) float32 in [0, 1].

    Pixel (r, c) covers [c, c+1] x [r, r+1] of the pad's width scaled to npix.
    The pad is constant on each cell of :func:`pad_cells`, so the box filter is
    separable and exact: filter the cell grid along x, then along y.
    ``rows`` renders only a band of rows (large prints are made in bands).
    """
    if npix < 1:
        raise ValueError(f"npix must be >= 1, got {npix}")
    cells = pad_cells(spec)
    n = cells.shape[0]
    idx, w = _coverage(n, npix)
    rows = rows or slice(0, npix)
    ridx, rw = idx[rows], w[rows]
    # only the cell rows these pixel rows touch
    used = np.unique(ridx[rw > 0])
    remap = np.zeros(n, int)
    remap[used] = np.arange(used.size)
    sub = cells[used]
    along_x = np.zeros((used.size, npix), np.float32)
    for j in range(idx.shape[1]):
        along_x += sub[:, idx[:, j]] * w[:, j]
    out = np.zeros((ridx.shape[0], npix), np.float32)
    for j in range(ridx.shape[1]):
        out += along_x[remap[ridx[:, j]]] * rw[:, j:j + 1]
    return np.clip(out, 0.0, 1.0)


def pixels_from_pad(points_m: np.ndarray, size_m: float, npix: int) -> np.ndarray:
    """Pad-frame points (x right, y up, m) -> pixel coordinates in a :func:`pad_image`.

    points_m : (N, 2) or (N, 3); returns (N, 2) float pixels, OpenCV convention
    (pixel centres at integers, y down).
    """
    points_m = np.asarray(points_m, float)
    k = npix / size_m
    x = (points_m[:, 0] + size_m / 2) * k - 0.5
    y = (size_m / 2 - points_m[:, 1]) * k - 0.5
    return np.stack([x, y], axis=1)
