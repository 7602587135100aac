"""Printable outputs for a pad: vector SVG/PDF at exact size, a PNG, the spec, tiles.

Vector drawing goes through matplotlib (figure size in inches = page size, axes
in millimetres at 1:1), so the SVG and the PDF come from one drawing function.
Each layer's white cells are one compound path: viewers and printers fill it as
one shape, with no hairline seams between neighbouring cells.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nestedtag.io import atomic_path, atomic_write_bytes, pyplot

from .paper import MM_PER_INCH, PAPER_MM, page_axes, scale_bar
from .spec import PadSpec, PadSpecError
from .texture import pad_image

__all__ = ["PadOutputs", "png_size_px", "write_pad", "write_png", "write_vector", "write_tiles"]

MARGIN_MM = 30.0  # page margin around the pad: labels, scale bar, crop marks
SCALE_BAR_MM = 100.0
TILE_PRINT_MARGIN_MM = 10.0  # most printers can't print closer to the edge
TILE_OVERLAP_MM = 15.0


def png_size_px(size_m: float, dpi: int) -> int:
    """Pixels across the pad at ``dpi``: round(size / 0.0254 * dpi)."""
    return int(round(size_m / 0.0254 * dpi))


@dataclass(frozen=True)
class PadOutputs:
    svg: Path
    pdf: Path
    png: Path
    yaml: Path
    tiles: Path | None


def _cell_paths(spec: PadSpec):
    """Per layer: ((x, y, width) of the tag's square in mm, compound path of its white cells in mm).

    Pad frame mm: x right, y up, origin at the pad centre.
    """
    from matplotlib.path import Path as MPath

    out = []
    for layer in spec.layers:
        cells = layer.cells()
        cm = layer.cell_m * 1000
        x0 = layer.center_m[0] * 1000 - layer.total_width_m * 500
        y_top = layer.center_m[1] * 1000 + layer.total_width_m * 500
        verts, codes = [], []
        for r, c in zip(*np.nonzero(cells == 1)):
            x, y = x0 + c * cm, y_top - (r + 1) * cm
            verts += [(x, y), (x + cm, y), (x + cm, y + cm), (x, y + cm), (x, y)]
            codes += [MPath.MOVETO, MPath.LINETO, MPath.LINETO, MPath.LINETO, MPath.CLOSEPOLY]
        white = MPath(np.array(verts), codes) if verts else None
        out.append(((x0, y_top - layer.total_width_m * 1000, layer.total_width_m * 1000), white))
    return out


def _draw_pad(ax, spec: PadSpec) -> None:
    from matplotlib.patches import PathPatch, Rectangle

    for (x, y, w), white in _cell_paths(spec):
        # black square first; the next layer draws over this one's hole
        ax.add_patch(Rectangle((x, y), w, w, facecolor="black", edgecolor="none", linewidth=0))
        if white is not None:
            ax.add_patch(PathPatch(white, facecolor="white", edgecolor="none", linewidth=0))


def _label(spec: PadSpec) -> str:
    parts = [f"id {layer.tag_id}: {layer.total_width_m * 100:g} cm (tag size {layer.tag_size_m * 100:g} cm)"
             for layer in spec.layers]
    return f"{spec.family} nested pad — " + ", ".join(parts)


def _crop_marks(ax, half: float, length: float = 12.0, gap: float = 2.0) -> None:
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * half, sy * half
            ax.plot([x + sx * gap, x + sx * (gap + length)], [y, y], color="black", lw=0.5)
            ax.plot([x, x], [y + sy * gap, y + sy * (gap + length)], color="black", lw=0.5)


def _scale_bar(ax, x: float, y: float) -> None:
    scale_bar(ax, x, y, SCALE_BAR_MM, "100 mm: measure after printing; must be exactly 100 mm")


def write_vector(spec: PadSpec, svg_path: Path, pdf_path: Path) -> None:
    """pad.svg and pad.pdf: the pad at 100 % on a page with margin, labels, scale bar, crop marks."""
    plt = pyplot()
    half = spec.size_m * 500
    page = 2 * half + 2 * MARGIN_MM
    fig, ax = page_axes(plt, page, page, (-half - MARGIN_MM, half + MARGIN_MM),
                         (-half - MARGIN_MM, half + MARGIN_MM))
    _draw_pad(ax, spec)
    _crop_marks(ax, half)
    ax.text(-half, half + MARGIN_MM / 2, _label(spec), fontsize=7, va="center")
    _scale_bar(ax, -half, -half - MARGIN_MM / 2 - 1.5)
    ax.text(half, -half - MARGIN_MM / 2 + 6, "cut along the crop marks; print at 100 % (no fit-to-page)",
            fontsize=6, ha="right", va="center")
    try:
        for path, fmt in ((svg_path, "svg"), (pdf_path, "pdf")):
            with atomic_path(path) as tmp:
                fig.savefig(tmp, format=fmt)
    finally:
        plt.close(fig)


MAX_PNG_BYTES = 2 * 1024**3  # the PNG is built whole in memory (one byte a pixel): at most 2 GiB


def check_png_size(spec: PadSpec, dpi: int) -> int:
    """The PNG's pixels across, after checking dpi and that the image fits in memory."""
    if not 10 <= dpi <= 2400:
        raise PadSpecError(f"--dpi must be between 10 and 2400, got {dpi}")
    npix = png_size_px(spec.size_m, dpi)
    if npix * npix > MAX_PNG_BYTES:
        side = int(MAX_PNG_BYTES ** 0.5)
        raise PadSpecError(f"a {spec.size_m:g} m pad at {dpi} dpi is {npix} px square ({npix * npix / 1024**3:.0f} GiB "
                           f"in memory); at most {side} px: use --dpi {max(10, int(side * 0.0254 / spec.size_m))} or "
                           "less (the SVG and PDF are vector, exact at any size)")
    return npix


def write_png(spec: PadSpec, path: Path, dpi: int) -> int:
    """The pad alone at ``dpi``, exactly :func:`png_size_px` pixels square; returns that size."""
    import cv2

    npix = check_png_size(spec, dpi)
    band = max(1, 4_000_000 // npix)  # rows per band: bounded memory for large prints
    img = np.empty((npix, npix), np.uint8)
    for r0 in range(0, npix, band):
        r1 = min(npix, r0 + band)
        img[r0:r1] = np.round(pad_image(spec, npix, rows=slice(r0, r1)) * 255).astype(np.uint8)
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - cv2 always encodes uint8 gray
        raise RuntimeError("PNG encoding failed")
    atomic_write_bytes(path, _with_png_dpi(buf.tobytes(), dpi))
    return npix


def _with_png_dpi(png: bytes, dpi: int) -> bytes:
    """Insert a pHYs chunk so image viewers and printers know the physical size."""
    import struct
    import zlib

    ppm = int(round(dpi / 0.0254))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    ihdr_end = 8 + 4 + 4 + 13 + 4  # signature + IHDR chunk
    return png[:ihdr_end] + chunk + png[ihdr_end:]


def write_tiles(spec: PadSpec, path: Path, paper: str) -> int:
    """The pad tiled over sheets at 100 %, with overlap strips and registration marks.

    Page 1 tells how to assemble it. Returns the number of sheets (without page 1).
    """
    plt = pyplot()
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.patches import Rectangle

    if paper not in PAPER_MM:
        raise PadSpecError(f"--paper must be one of {', '.join(PAPER_MM)} or none, got {paper!r}")
    pw, ph = PAPER_MM[paper]
    half = spec.size_m * 500
    border = 20.0  # printed around the pad: registration marks live there
    extent = 2 * (half + border)
    win_w, win_h = pw - 2 * TILE_PRINT_MARGIN_MM, ph - 2 * TILE_PRINT_MARGIN_MM
    step_x, step_y = win_w - TILE_OVERLAP_MM, win_h - TILE_OVERLAP_MM
    ncols = max(1, math.ceil((extent - TILE_OVERLAP_MM) / step_x))
    nrows = max(1, math.ceil((extent - TILE_OVERLAP_MM) / step_y))
    left, top = -half - border, half + border
    seams_x = [left + c * step_x for c in range(1, ncols)]
    seams_y = [top - r * step_y for r in range(1, nrows)]

    with atomic_path(path) as tmp, PdfPages(tmp) as pdf:
        fig, ax = page_axes(plt, pw, ph, (0, pw), (0, ph))
        lines = [
            f"nestedtag pad on {paper.upper()} sheets: {nrows} rows x {ncols} columns ({nrows * ncols} sheets)",
            _label(spec),
            "",
            "1. Print every page at 100 % scale (disable 'fit to page'). Check the 100 mm bar below.",
            f"2. Each sheet overlaps its right and lower neighbours by {TILE_OVERLAP_MM:g} mm (grey strip).",
            "3. Trim each sheet along its dashed left/top trim line (not on the first column/row).",
            "4. Lay the trimmed edge over the neighbour's grey strip so the + registration marks",
            "   in the border coincide and the tag cells line up; tape or glue from the back.",
            "5. Start at the top-left sheet (r1 c1), finish a row, then the next row.",
            "6. Cut along the crop marks; mount flat, matte laminate against sun glare.",
        ]
        for i, line in enumerate(lines):
            ax.text(15, ph - 20 - i * 7, line, fontsize=7, va="top")
        # a map of the sheets
        scale = min((pw - 30) / extent, (ph - 140) / extent)
        ox, oy = 15, 25
        ax.add_patch(Rectangle((ox + border * scale, oy + border * scale), 2 * half * scale,
                               2 * half * scale, facecolor="0.2", edgecolor="none"))
        for r in range(nrows):
            for c in range(ncols):
                x = ox + c * step_x * scale
                y = oy + extent * scale - r * step_y * scale - win_h * scale
                ax.add_patch(Rectangle((x, y), win_w * scale, win_h * scale, fill=False,
                                       edgecolor="tab:red", lw=0.6))
                ax.text(x + 2, y + win_h * scale - 2, f"r{r + 1} c{c + 1}", fontsize=5,
                        color="tab:red", va="top")
        _scale_bar(ax, 15, 10)
        pdf.savefig(fig)
        plt.close(fig)

        for r in range(nrows):
            for c in range(ncols):
                x0, y1 = left + c * step_x, top - r * step_y
                x1, y0 = x0 + win_w, y1 - win_h
                fig = plt.figure(figsize=(pw / MM_PER_INCH, ph / MM_PER_INCH))
                ax = fig.add_axes((TILE_PRINT_MARGIN_MM / pw, TILE_PRINT_MARGIN_MM / ph,
                                   win_w / pw, win_h / ph))
                ax.set_xlim(x0, x1)
                ax.set_ylim(y0, y1)
                ax.set_axis_off()
                _draw_pad(ax, spec)
                _crop_marks(ax, half)
                if c < ncols - 1:  # overlap strip on the right: the next sheet lies on it
                    ax.add_patch(Rectangle((x1 - TILE_OVERLAP_MM, y0), TILE_OVERLAP_MM, win_h,
                                           facecolor="0.5", alpha=0.15, edgecolor="none"))
                if r < nrows - 1:
                    ax.add_patch(Rectangle((x0, y0), win_w, TILE_OVERLAP_MM,
                                           facecolor="0.5", alpha=0.15, edgecolor="none"))
                if c > 0:
                    ax.axvline(x0 + TILE_OVERLAP_MM, color="black", lw=0.4, ls="--")
                if r > 0:
                    ax.axhline(y1 - TILE_OVERLAP_MM, color="black", lw=0.4, ls="--")
                # registration marks in the border, on every seam, seen on both neighbours
                for sx in seams_x:
                    for y in (half + border / 2, -half - border / 2):
                        _cross(ax, sx + TILE_OVERLAP_MM / 2, y)
                for sy in seams_y:
                    for x in (-half - border / 2, half + border / 2):
                        _cross(ax, x, sy - TILE_OVERLAP_MM / 2)
                fig.text(0.5, 1 - 4 / ph, f"r{r + 1} c{c + 1} of {nrows}x{ncols}", ha="center",
                         va="top", fontsize=6)
                pdf.savefig(fig)
                plt.close(fig)
    return nrows * ncols


def _cross(ax, x: float, y: float, size: float = 5.0) -> None:
    ax.plot([x - size, x + size], [y, y], color="black", lw=0.4)
    ax.plot([x, x], [y - size, y + size], color="black", lw=0.4)


def write_pad(spec: PadSpec, out_dir: str | os.PathLike, dpi: int = 300,
              paper: str | None = None) -> PadOutputs:
    """Write pad.svg, pad.pdf, pad.png, pad.yaml (and pad_tiles.pdf with ``paper``) into out_dir."""
    out = Path(out_dir)
    # everything that can be refused is checked before the first file is written
    if paper not in (None, "none") and paper not in PAPER_MM:
        raise PadSpecError(f"--paper must be one of {', '.join(PAPER_MM)} or none, got {paper!r}")
    check_png_size(spec, dpi)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PadSpecError(f"can't create output folder {out}: {exc.strerror}") from None
    write_png(spec, out / "pad.png", dpi)
    write_vector(spec, out / "pad.svg", out / "pad.pdf")
    tiles = None
    if paper not in (None, "none"):
        tiles = out / "pad_tiles.pdf"
        write_tiles(spec, tiles, paper)
    spec.save(out / "pad.yaml")  # last: the spec the detector loads describes files that exist
    return PadOutputs(out / "pad.svg", out / "pad.pdf", out / "pad.png", out / "pad.yaml", tiles)
