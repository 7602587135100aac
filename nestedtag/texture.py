"""The pad as a picture: its cells on one fine grid, and exact area-averaged rasters.

Every raster of the pad (the printed PNG, the renderer's texture) comes from
:func:`pad_image`, which gives each pixel the exact share of white inside it.
The pad is piecewise constant on a grid of the innermost layer's cells, so its
2-D integral is bilinear inside every grid cell; sampling that integral at the
pixel edges and differencing is exact at any resolution, with no supersampling.
"""

from __future__ import annotations

import numpy as np

from .pad import HOLE, HOLE_CELLS, TOTAL_CELLS, PadSpec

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


def pad_image(spec: PadSpec, npix: int, rows: slice | None = None) -> np.ndarray:
    """Area-averaged raster of the pad alone, (npix, npix) float32 in [0, 1].

    Pixel (r, c) covers [c, c+1] x [r, r+1] of the pad's width scaled to npix.
    ``rows`` renders only a band of rows (large prints are made in bands).
    """
    if npix < 1:
        raise ValueError(f"npix must be >= 1, got {npix}")
    cells = pad_cells(spec).astype(np.float64)
    n = cells.shape[0]
    integral = np.zeros((n + 1, n + 1))
    integral[1:, 1:] = cells.cumsum(0).cumsum(1)  # in units of one fine cell's area
    edges = np.linspace(0.0, n, npix + 1)
    i0 = np.minimum(np.floor(edges).astype(int), n - 1)
    f = edges - i0
    rows = rows or slice(0, npix)
    r_idx = np.arange(npix + 1)[rows.start:rows.stop + 1]
    # F(y, x) is bilinear inside each fine cell: interpolate along y, then x
    fy = f[r_idx][:, None]
    along_y = (1 - fy) * integral[i0[r_idx]] + fy * integral[i0[r_idx] + 1]
    F = along_y[:, i0] * (1 - f) + along_y[:, i0 + 1] * f
    area = (n / npix) ** 2
    out = np.diff(np.diff(F, axis=0), axis=1) / area
    return np.clip(out, 0.0, 1.0).astype(np.float32)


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
