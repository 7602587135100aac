"""The nested pad: its spec (``spec``), its picture (``texture``), its printable files (``generate``)."""

from .spec import BORDER_CELLS, HOLE, HOLE_CELLS, NEST_RATIO, TOTAL_CELLS, Layer, PadSpec, PadSpecError, tag_cells

__all__ = ["BORDER_CELLS", "HOLE", "HOLE_CELLS", "NEST_RATIO", "TOTAL_CELLS", "Layer", "PadSpec", "PadSpecError",
           "tag_cells"]
