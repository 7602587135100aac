"""Calibration boards: spec (YAML), vector PDF at exact size, and a raster for rendering.

Board frame: origin at the board centre, x right, y up as printed, z out of the
face (the pad's convention). ``squares`` counts squares (9x6 has 8x5 inner corners).
ChArUco boards use OpenCV's aruco module (DICT_5X5_250 by default).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from nestedtag.errors import ConfigError
from nestedtag.io import atomic_write_text, load_yaml, pyplot, save_figure
from nestedtag.pad.paper import PAPER_MM, page_axes, scale_bar

__all__ = ["BoardSpec", "BoardError", "write_board_pdf", "board_cells"]



class BoardError(ConfigError):
    """A board spec that can't be printed or detected."""


@dataclass(frozen=True)
class BoardSpec:
    type: str = "charuco"  # or "chessboard"
    cols: int = 9  # squares across
    rows: int = 6  # squares down
    square_mm: float = 25.0
    marker_mm: float | None = None  # ChArUco marker side; default 0.75 x square
    dictionary: str = "DICT_5X5_250"

    def __post_init__(self) -> None:
        if self.type not in ("charuco", "chessboard"):
            raise BoardError(f"board type must be 'charuco' or 'chessboard', got {self.type!r}")
        if self.cols < 3 or self.rows < 3:
            raise BoardError(f"a board needs at least 3x3 squares (2x2 inner corners), got {self.cols}x{self.rows}")
        if not self.square_mm > 0:
            raise BoardError(f"--square-mm must be > 0, got {self.square_mm}")
        if self.marker_mm is not None and not 0 < self.marker_mm < self.square_mm:
            raise BoardError(f"marker_mm must be between 0 and square_mm ({self.square_mm}), got {self.marker_mm}")
        if self.type == "charuco":
            import cv2

            if not hasattr(cv2.aruco, self.dictionary):
                raise BoardError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_5X5_250)")
            n = (self.cols * self.rows) // 2
            size = int(self.dictionary.split("_")[-1])
            if n > size:
                raise BoardError(f"a {self.cols}x{self.rows} ChArUco board needs {n} markers; "
                                 f"{self.dictionary} has {size}")

    @property
    def symmetric(self) -> bool:
        """A chessboard with both counts odd or both even looks the same after a half turn: its
        corners' order, and so the board's pose, is ambiguous. That does not matter for the
        intrinsics (every view's pose is solved for), which is all calibration uses; a use of the
        board's orientation must refuse it (:meth:`require_orientation`)."""
        return self.type == "chessboard" and (self.cols % 2) == (self.rows % 2)

    def require_orientation(self, why: str) -> None:
        if self.symmetric:
            raise BoardError(f"a {self.cols}x{self.rows} chessboard is symmetric under a half turn, so its "
                             f"orientation is ambiguous and {why} needs it; use one odd and one even count "
                             "(e.g. 9x6 squares) or a ChArUco board")

    @property
    def width_mm(self) -> float:
        return self.cols * self.square_mm

    @property
    def height_mm(self) -> float:
        return self.rows * self.square_mm

    @property
    def inner_corners(self) -> tuple[int, int]:
        return self.cols - 1, self.rows - 1

    def object_points(self) -> np.ndarray:
        """(N, 3) inner corners in metres, board frame, in OpenCV's detection order
        (row by row from the top-left inner corner, as printed)."""
        c, r = self.inner_corners
        s = self.square_mm / 1000
        xs = (np.arange(c) + 1) * s - self.width_mm / 2000
        ys = self.height_mm / 2000 - (np.arange(r) + 1) * s
        x, y = np.meshgrid(xs, ys)
        return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)

    def charuco_board(self):
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        marker = self.marker_mm or 0.75 * self.square_mm
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_mm / 1000, marker / 1000, d)

    # -- files

    def save(self, path: str | os.PathLike) -> None:
        import yaml

        d = {"type": self.type, "squares": [self.cols, self.rows], "square_mm": self.square_mm,
             "inner_corners": list(self.inner_corners)}
        if self.type == "charuco":
            d["marker_mm"] = self.marker_mm or 0.75 * self.square_mm
            d["dictionary"] = self.dictionary
        atomic_write_text(path, "# nestedtag calibration board; `squares` counts squares, not inner corners\n"
                          + yaml.safe_dump(d, sort_keys=False))

    @classmethod
    def load(cls, path: str | os.PathLike) -> BoardSpec:

        d = load_yaml(path, BoardError, "board spec", "make one with `nestedtag calib board --out DIR`")
        try:
            cols, rows = d["squares"]
            return cls(d.get("type", "charuco"), int(cols), int(rows), float(d["square_mm"]),
                       d.get("marker_mm"), d.get("dictionary", "DICT_5X5_250"))
        except (KeyError, TypeError, ValueError) as exc:
            raise BoardError(f"{path}: not a board spec ({exc}); need squares: [cols, rows] and square_mm") from None

    @classmethod
    def parse_squares(cls, text: str) -> tuple[int, int]:
        try:
            a, b = text.lower().split("x")
            return int(a), int(b)
        except ValueError:
            raise BoardError(f"--squares must look like 9x6 (squares across x down), got {text!r}") from None


def board_cells(spec: BoardSpec, px_per_square: int = 32) -> np.ndarray:
    """(rows * px, cols * px) float32 in {0, 1}: the board as printed, row 0 at the top."""
    if spec.type == "chessboard":
        r, c = np.indices((spec.rows, spec.cols))
        cells = ((r + c) % 2 == 1).astype(np.float32)  # top-left square white
        return np.kron(cells, np.ones((px_per_square, px_per_square), np.float32))
    img = spec.charuco_board().generateImage((spec.cols * px_per_square, spec.rows * px_per_square), marginSize=0)
    return (img > 127).astype(np.float32)


def write_board_pdf(spec: BoardSpec, path: str | os.PathLike, paper: str | None = "a4") -> None:
    """The board at exact size on a page (paper size, or just large enough), with a 50 mm scale bar."""
    from matplotlib.patches import Rectangle

    plt = pyplot()

    margin = 15.0
    need_w, need_h = spec.width_mm + 2 * margin, spec.height_mm + 2 * margin + 15
    if paper in (None, "none"):
        pw, ph = need_w, need_h
    else:
        if paper not in PAPER_MM:
            raise BoardError(f"--paper must be one of {', '.join(PAPER_MM)} or none, got {paper!r}")
        pw, ph = PAPER_MM[paper]
        if need_w > pw or need_h > ph:
            pw, ph = ph, pw  # landscape
        if need_w > pw or need_h > ph:
            raise BoardError(f"a {spec.width_mm:g} x {spec.height_mm:g} mm board does not fit on {paper}; "
                             "use a smaller --square-mm, a larger --paper, or --paper none")
    fig, ax = page_axes(plt, pw, ph, (0, pw), (0, ph))
    x0, y0 = (pw - spec.width_mm) / 2, (ph - spec.height_mm) / 2 + 5
    cells = board_cells(spec, 8 if spec.type == "chessboard" else 64)
    n_r, n_c = cells.shape
    sx, sy = spec.width_mm / n_c, spec.height_mm / n_r
    ax.add_patch(Rectangle((x0, y0), spec.width_mm, spec.height_mm, facecolor="white", edgecolor="none"))
    # black runs per row as rectangles: exact edges, few shapes
    for r in range(n_r):
        row = cells[r] < 0.5
        c = 0
        while c < n_c:
            if row[c]:
                start = c
                while c < n_c and row[c]:
                    c += 1
                ax.add_patch(Rectangle((x0 + start * sx, y0 + spec.height_mm - (r + 1) * sy), (c - start) * sx,
                                       sy * 1.001, facecolor="black", edgecolor="none", linewidth=0))
            c += 1
    scale_bar(ax, x0, y0 - 12, 50, "50 mm: check after printing at 100 %", fontsize=6)
    ax.text(x0, y0 + spec.height_mm + 4,
            f"{spec.type} {spec.cols}x{spec.rows} squares ({spec.inner_corners[0]}x{spec.inner_corners[1]} inner "
            f"corners), square {spec.square_mm:g} mm", fontsize=6)
    save_figure(fig, path, format="pdf")
