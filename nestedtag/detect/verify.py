"""Stage 3 hook (Algorithm 1, step 2): a verifier judges candidate quads.

The detector calls ``verifier(gray, quads)`` and gets one :class:`Verdict` per
quad. A verdict names the layer (or None: not the pad) and, when accepted, the
refined corners in libapriltag's order. A verifier for any pad (``oriented``
False) cannot know the layer or which corner is the tag's corner 0 (both depend
on the id's code): it says how sure it is that the quad is a tag of the family
and gives the corners in the quad's own order;
the detector's cell read then names the layer and the corner order.
``nestedtag.detect.onnx_verifier`` implements this with the bundled CNN; any
object with this call works.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["Verdict", "Verifier"]


@dataclass(frozen=True, eq=False)
class Verdict:
    layer: int | None  # pad layer index, None = not a pad tag (or, not oriented: not known)
    score: float  # probability of ``layer`` (not oriented: of "a tag of the family")
    corners: np.ndarray | None = None  # (4, 2) px in libapriltag's order when accepted (not oriented: the quad's)
    oriented: bool = True  # False: a verifier for any pad (layer and corner 0 from the cell read)


class Verifier(Protocol):
    def __call__(self, gray: np.ndarray, quads: list[np.ndarray]) -> list[Verdict]: ...
