"""Printed pages at exact size: paper sizes, a figure whose axes are millimetres 1:1, a scale bar.

Shared by the pad (``generate``) and the calibration board (``nestedtag.calib.board``).
"""

from __future__ import annotations

__all__ = ["MM_PER_INCH", "PAPER_MM", "page_axes", "scale_bar"]

MM_PER_INCH = 25.4
PAPER_MM = {"a4": (210.0, 297.0), "a3": (297.0, 420.0), "letter": (215.9, 279.4)}


def page_axes(plt, width_mm: float, height_mm: float, x_range, y_range):
    """A figure of exactly width x height mm whose single axes maps mm 1:1."""
    fig = plt.figure(figsize=(width_mm / MM_PER_INCH, height_mm / MM_PER_INCH))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(*x_range)
    ax.set_ylim(*y_range)
    ax.set_axis_off()
    return fig, ax


def scale_bar(ax, x: float, y: float, length_mm: float, text: str, fontsize: float = 7) -> None:
    """Alternating 10 mm black and white blocks, 3 mm high, from (x, y) mm, with ``text`` after it."""
    from matplotlib.patches import Rectangle

    for i in range(int(round(length_mm / 10))):
        ax.add_patch(Rectangle((x + i * 10, y), 10, 3, facecolor="black" if i % 2 == 0 else "white",
                               edgecolor="black", linewidth=0.3))
    ax.text(x + length_mm + 3, y + 1.5, text, fontsize=fontsize, va="center")
