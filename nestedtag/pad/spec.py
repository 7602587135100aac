"""The nested landing pad: layer geometry in the pad frame, YAML load/save, validation.

Pad frame P (paper Fig. 2; OpenCV ArUco / IPPE_SQUARE convention): origin at
the pad centre, x to the right and y up as printed, z out of the printed face
toward the camera. All lengths in metres.

tagCustom48h12 is a 10x10-cell tag (``total_width``) whose detected quad is the
edge between its black and white border rings, 6 cells wide
(``width_at_border``): the *tag size* every AprilTag pose solver wants is
0.6 x the printed width. Users get this wrong by a factor of 1/0.6 = 1.67, so
here the tag size is derived from the printed width and can't be set.
The family leaves a 2x2-cell hole in the centre; the next layer, 1/5 of the
width, is printed in it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from nestedtag.apriltag import load_family
from nestedtag.errors import NestedtagError
from nestedtag.io import atomic_write_text, load_yaml

__all__ = ["Layer", "PadSpec", "PadSpecError", "tag_cells", "code_bit_cells", "HOLE"]

TOTAL_CELLS = 10  # tagCustom48h12 total_width
BORDER_CELLS = 6  # tagCustom48h12 width_at_border
HOLE_CELLS = 2  # the centre hole, where the next layer goes
NEST_RATIO = HOLE_CELLS / TOTAL_CELLS  # 1/5
HOLE = 2  # value of a hole cell in tag_cells()
_REL_TOL = 1e-6


class PadSpecError(NestedtagError, ValueError):
    """A pad spec that can't be printed or detected; the message says how to fix it."""


MAX_LAYERS = 5  # the raster grid of 10 * 5**(L-1) cells: 6250 across for 5 layers, 31250 for 6


def _tag_id(value, what: str) -> int:
    """An integer tag id; 1.7 or "3" are refused, not rounded."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise PadSpecError(f"{what} must be a whole number (a tagCustom48h12 id), got {value!r}")
    return int(value)


def code_bit_cells() -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns), (nbits,) int each: the cell of the 10x10 grid (row 0 at the top) that
    carries each code bit, bit i being the code's (nbits - 1 - i)-th binary digit, as in
    libapriltag's ``apriltag_to_image``."""
    fam = load_family()
    start = (fam.total_width - fam.width_at_border) // 2
    return np.array(fam.bit_y) + start, np.array(fam.bit_x) + start


def tag_cells(tag_id: int) -> np.ndarray:
    """Cells of one tagCustom48h12 tag as printed, row 0 at the top.

    Returns (10, 10) uint8: 0 black, 1 white, ``HOLE`` for the 2x2 centre hole.
    Built from the family's code book and bit layout (the same rule as
    libapriltag's ``apriltag_to_image``; a test compares the two).
    """
    fam = load_family()
    if not 0 <= tag_id < fam.ncodes:
        raise PadSpecError(f"tag id {tag_id} is outside {fam.name}'s range 0..{fam.ncodes - 1}")
    cells = np.zeros((fam.total_width, fam.total_width), np.uint8)
    start = (fam.total_width - fam.width_at_border) // 2
    end = start + fam.width_at_border - 1
    # reversed border: the ring at width_at_border is white, the ring outside it black
    cells[start, start:end + 1] = cells[end, start:end + 1] = 1
    cells[start:end + 1, start] = cells[start:end + 1, end] = 1
    code = fam.codes[tag_id]
    rows, cols = code_bit_cells()
    for i in range(fam.nbits):
        if code >> (fam.nbits - 1 - i) & 1:
            cells[rows[i], cols[i]] = 1
    h0 = (fam.total_width - HOLE_CELLS) // 2
    cells[h0:h0 + HOLE_CELLS, h0:h0 + HOLE_CELLS] = HOLE
    return cells


@dataclass(frozen=True)
class Layer:
    """One tag of the pad.

    tag_id: tagCustom48h12 id, 0..42210.
    total_width_m: printed width of the whole 10x10-cell tag.
    center_m: (x, y) of the tag centre in the pad frame.
    """

    tag_id: int
    total_width_m: float
    center_m: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_m", tuple(float(c) for c in self.center_m))
        if not np.isfinite(self.total_width_m) or self.total_width_m <= 0:
            raise PadSpecError(
                f"layer {self.tag_id}: total_width_m must be a positive number of metres, "
                f"got {self.total_width_m}"
            )

    @property
    def tag_size_m(self) -> float:
        """Edge between the white and black border rings: 0.6 x total width."""
        return self.total_width_m * BORDER_CELLS / TOTAL_CELLS

    @property
    def cell_m(self) -> float:
        return self.total_width_m / TOTAL_CELLS

    @cached_property
    def corners_m(self) -> np.ndarray:
        """(4, 3) detection corners in the pad frame, libapriltag's order:
        bottom-left, bottom-right, top-right, top-left as printed. Read-only: computed once
        (the detector asks for them several times a frame)."""
        h = self.tag_size_m / 2
        cx, cy = self.center_m
        c = np.array([[cx - h, cy - h, 0], [cx + h, cy - h, 0],
                      [cx + h, cy + h, 0], [cx - h, cy + h, 0]], float)
        c.setflags(write=False)
        return c

    @property
    def outline_m(self) -> np.ndarray:
        """(4, 3) corners of the whole printed tag (all 10x10 cells), in the order of corners_m."""
        h = self.total_width_m / 2
        cx, cy = self.center_m
        return np.array([[cx - h, cy - h, 0], [cx + h, cy - h, 0],
                         [cx + h, cy + h, 0], [cx - h, cy + h, 0]], float)

    @property
    def cell_corners_m(self) -> np.ndarray:
        """(11, 11, 3) every cell corner in the pad frame, [row, col], row 0 at the top."""
        g = np.arange(TOTAL_CELLS + 1) * self.cell_m - self.total_width_m / 2
        cx, cy = self.center_m
        x, y = np.meshgrid(cx + g, cy - g)
        return np.stack([x, y, np.zeros_like(x)], axis=-1)

    def cells(self) -> np.ndarray:
        """(10, 10) uint8 cells as printed (see :func:`tag_cells`)."""
        return tag_cells(self.tag_id)


@dataclass(frozen=True)
class PadSpec:
    """An ordered list of nested layers, outermost first."""

    layers: tuple[Layer, ...]
    family: str = "tagCustom48h12"
    name: str = "nested pad"

    def __post_init__(self) -> None:
        object.__setattr__(self, "layers", tuple(self.layers))
        self._validate()

    # -- construction

    @classmethod
    def nested(cls, size_m: float = 0.8, ids=(0, 1, 2)) -> PadSpec:
        """The paper's pad: layers of 80, 16, 3.2 cm for the defaults."""
        ids = tuple(_tag_id(i, "--ids") for i in ids)
        if not ids:
            raise PadSpecError("a pad needs at least one layer id, got none; e.g. --ids 0 1 2")
        if not np.isfinite(size_m) or size_m <= 0:
            raise PadSpecError(f"pad size must be a positive number of metres, got {size_m}")
        layers = tuple(Layer(i, size_m * NEST_RATIO ** k) for k, i in enumerate(ids))
        return cls(layers)

    @property
    def size_m(self) -> float:
        return self.layers[0].total_width_m

    def layer_index(self, tag_id: int) -> int | None:
        for k, layer in enumerate(self.layers):
            if layer.tag_id == tag_id:
                return k
        return None

    # -- validation

    def _validate(self) -> None:
        if self.family != "tagCustom48h12":
            raise PadSpecError(
                f"family {self.family!r} is not supported; nestedtag pads use tagCustom48h12, "
                "the family with a centre hole for nesting"
            )
        if not self.layers:
            raise PadSpecError("a pad needs at least one layer, got none")
        if len(self.layers) > MAX_LAYERS:
            raise PadSpecError(f"a pad has at most {MAX_LAYERS} layers, got {len(self.layers)}: layer {MAX_LAYERS + 1} "
                               f"would be 1/{5 ** MAX_LAYERS} of the outer width (its cells "
                               f"{self.layers[0].total_width_m / 10 / 5 ** MAX_LAYERS * 1000:.2g} mm), beyond any "
                               "printer and camera")
        fam = load_family()
        seen: set[int] = set()
        for layer in self.layers:
            if not 0 <= layer.tag_id < fam.ncodes:
                raise PadSpecError(
                    f"tag id {layer.tag_id} is outside {fam.name}'s range 0..{fam.ncodes - 1}"
                )
            if layer.tag_id in seen:
                raise PadSpecError(
                    f"tag id {layer.tag_id} is used twice; every layer needs its own id "
                    "(libapriltag merges overlapping detections of one id)"
                )
            seen.add(layer.tag_id)
        for k in range(1, len(self.layers)):
            parent, child = self.layers[k - 1], self.layers[k]
            want = parent.total_width_m * NEST_RATIO
            if abs(child.total_width_m - want) > _REL_TOL * want:
                raise PadSpecError(
                    f"layer {k} (id {child.tag_id}) is {child.total_width_m:g} m wide but must be "
                    f"1/5 of layer {k - 1} ({parent.total_width_m:g} m), i.e. {want:g} m, "
                    "to fill its parent's centre hole"
                )
            if np.hypot(child.center_m[0] - parent.center_m[0],
                        child.center_m[1] - parent.center_m[1]) > _REL_TOL * parent.total_width_m:
                raise PadSpecError(
                    f"layer {k} (id {child.tag_id}) is centred at {child.center_m} but must sit in "
                    f"the centre hole of layer {k - 1}, at {parent.center_m}"
                )

    # -- YAML

    def to_dict(self) -> dict:
        return {
            "family": self.family,
            "name": self.name,
            "units": "m",
            "layers": [
                {
                    "id": layer.tag_id,
                    "total_width_m": layer.total_width_m,
                    "tag_size_m": layer.tag_size_m,
                    "center_m": list(layer.center_m),
                    "corners_m": layer.corners_m[:, :2].tolist(),
                }
                for layer in self.layers
            ],
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "pad spec") -> PadSpec:
        if not isinstance(data, dict) or "layers" not in data:
            raise PadSpecError(
                f"{source}: expected a mapping with a 'layers' list (write one with `nestedtag pad`)"
            )
        if data.get("units", "m") != "m":
            raise PadSpecError(f"{source}: units must be 'm', got {data['units']!r}")
        raw = data["layers"]
        if not isinstance(raw, list):
            raise PadSpecError(f"{source}: 'layers' must be a list, got {type(raw).__name__}")
        layers = []
        for k, item in enumerate(raw):
            if not isinstance(item, dict) or "id" not in item or "total_width_m" not in item:
                raise PadSpecError(f"{source}: layer {k} needs 'id' and 'total_width_m'")
            try:
                layer = Layer(_tag_id(item["id"], f"{source}: layer {k} id"), float(item["total_width_m"]),
                              tuple(item.get("center_m", (0.0, 0.0))))
            except (TypeError, ValueError) as exc:
                if isinstance(exc, PadSpecError):
                    raise
                raise PadSpecError(f"{source}: layer {k} has a non-numeric field ({exc})") from None
            if "tag_size_m" in item:
                got = float(item["tag_size_m"])
                if abs(got - layer.tag_size_m) > _REL_TOL * layer.tag_size_m:
                    raise PadSpecError(
                        f"{source}: layer {k} says tag_size_m {got:g} but a tagCustom48h12 tag "
                        f"{layer.total_width_m:g} m wide has tag size {layer.tag_size_m:g} m "
                        "(0.6 x total width); fix total_width_m or drop tag_size_m"
                    )
            layers.append(layer)
        return cls(tuple(layers), family=data.get("family", "tagCustom48h12"),
                   name=str(data.get("name", "nested pad")))

    @classmethod
    def load(cls, path: str | os.PathLike) -> PadSpec:
        data = load_yaml(path, PadSpecError, "pad spec", "make one with `nestedtag pad --out DIR`")
        return cls.from_dict(data, source=str(path))

    def save(self, path: str | os.PathLike) -> None:
        import yaml

        header = ("# nestedtag pad spec. tag_size_m (0.6 x total_width_m) is what AprilTag\n"
                  "# pose solvers call the tag size; corners_m are the detection corners.\n")
        atomic_write_text(path, header + yaml.safe_dump(self.to_dict(), sort_keys=False))

