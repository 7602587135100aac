"""Stage 1: decoded tags from libapriltag, mapped to pad layers by id."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nestedtag.apriltag import AprilTagDetector, DetectorParams
from nestedtag.pad import PadSpec

__all__ = ["LayerDetection", "Decoder"]


@dataclass(frozen=True, eq=False)
class LayerDetection:
    """One pad layer found in a frame.

    corners : (4, 2) float pixels as seen (distorted), libapriltag's order
        (bottom-left, bottom-right, top-right, top-left as printed).
    decoded : read by libapriltag; otherwise accepted by the verifier CNN.
    score : libapriltag's decision margin for decoded layers, the verifier's
        probability for verified ones.
    tracked : (video) not decoded: followed from an earlier frame by optical flow, then
        accepted by the verifier and the cell read (corners as tracked).
    """

    tag_id: int
    layer: int
    corners: np.ndarray
    decoded: bool
    score: float
    hamming: int = 0
    tracked: bool = False

    def label(self) -> str:
        """How annotations name it: layer, id, and for an undecoded layer how it was found."""
        return f"L{self.layer} id{self.tag_id}" + (
            "" if self.decoded else f" {'tracked' if self.tracked else 'cnn'} {self.score:.2f}")

    def to_json(self) -> dict:
        out = {"id": self.tag_id, "layer": self.layer, "corners": np.round(self.corners, 3).tolist(),
               "decoded": self.decoded, "score": round(float(self.score), 4)}
        if self.tracked:
            out["tracked"] = True
        return out


class Decoder:
    """libapriltag on a frame; detections of ids not on the pad are dropped."""

    def __init__(self, pad: PadSpec, params: DetectorParams | Callable[[int], DetectorParams]) -> None:
        """params: libapriltag's settings, or a function of the image's width giving them (large
        frames: coarser quads, more threads; DetectorConfig.apriltag_for)."""
        self.pad = pad
        self._params_for = params if callable(params) else (lambda width: params)
        self._dets: dict[DetectorParams, AprilTagDetector] = {}  # one libapriltag instance per setting used
        self._by_width: dict[int, AprilTagDetector] = {}  # per frame: no settings built again
        self._layer_of = {layer.tag_id: k for k, layer in enumerate(pad.layers)}

    def _detector_for(self, width: int) -> AprilTagDetector:
        det = self._by_width.get(width)
        if det is None:
            params = self._params_for(width)
            if params not in self._dets:
                self._dets[params] = AprilTagDetector(params)
            det = self._by_width[width] = self._dets[params]
        return det

    @property
    def settings_used(self) -> tuple[DetectorParams, ...]:
        """The libapriltag settings this decoder has run with so far."""
        return tuple(self._dets)

    def __call__(self, gray: np.ndarray, roi: tuple[int, int, int, int] | None = None) -> list[LayerDetection]:
        """Decode the frame, or only the region ``roi`` = (x0, y0, x1, y1) of it (corners are
        returned in the whole frame's pixels either way)."""
        if roi is None:
            img, off = gray, np.zeros(2)
        else:
            x0, y0, x1, y1 = roi
            img, off = gray[y0:y1, x0:x1], np.array([x0, y0], float)
        out = []
        # a region is searched with the settings for its own width: in video the pad's region of
        # a 1080p or 4K frame gets the finer quad search of smaller frames (docs/detector.md)
        for d in self._detector_for(img.shape[1]).detect(img):
            k = self._layer_of.get(d.id)
            if k is not None:
                out.append(LayerDetection(d.id, k, d.corners + off, True, d.decision_margin, d.hamming))
        return out

    def close(self) -> None:
        for det in self._dets.values():
            det.close()
        self._dets.clear()
        self._by_width.clear()
