"""Stage 3 hook (Algorithm 1, step 2): a verifier judges candidate quads.

The detector calls ``verifier(gray, quads)`` and gets one :class:`Verdict` per
quad. A verdict names the layer (or None: not the pad) and, when accepted, the
refined corners in libapriltag's order. ``nestedtag.detect.onnx_verifier``
implements this with the bundled CNN; any object with this call works.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["Verdict", "Verifier"]


@dataclass(frozen=True, eq=False)
class Verdict:
    layer: int | None  # pad layer index, None = not a pad tag
    score: float  # probability of ``layer``
    corners: np.ndarray | None = None  # (4, 2) px in libapriltag's order when accepted


class Verifier(Protocol):
    def __call__(self, gray: np.ndarray, quads: list[np.ndarray]) -> list[Verdict]: ...
