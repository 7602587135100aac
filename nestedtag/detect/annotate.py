"""Drawing detections on frames for people: layer outlines, pad axes, range."""

from __future__ import annotations

import numpy as np

from nestedtag.geometry.camera import Camera
from nestedtag.pad import PadSpec

from .result import FrameResult

__all__ = ["annotate"]

_COLOURS = [(0, 200, 255), (0, 255, 0), (255, 80, 255), (255, 255, 0)]  # BGR per layer


def annotate(frame: np.ndarray, result: FrameResult, pad: PadSpec, camera: Camera) -> np.ndarray:
    """A BGR copy of ``frame`` with outlines (solid: decoded, dashed look: verified), axes and range."""
    import cv2

    img = frame.copy()
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    for q in result.candidates:
        cv2.polylines(img, [np.round(q).astype(np.int32)], True, (90, 90, 90), 1, cv2.LINE_AA)
    for d in result.layers:
        col = _COLOURS[d.layer % len(_COLOURS)]
        pts = np.round(d.corners).astype(np.int32)
        cv2.polylines(img, [pts], True, col, 2 if d.decoded else 1, cv2.LINE_AA)
        cv2.circle(img, tuple(pts[0]), 4, col, -1, cv2.LINE_AA)  # corner 0 marks orientation
        cv2.putText(img, d.label(), tuple(pts[3] + [0, -6]), cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, 1, cv2.LINE_AA)
    if result.pose is not None:
        p = result.pose
        L = pad.layers[min(p.layers)].tag_size_m / 2
        axes = np.array([[0, 0, 0], [L, 0, 0], [0, L, 0], [0, 0, L]], float)
        px = camera.scaled_to(img.shape[1], img.shape[0]).project(axes @ p.R_cp.T + p.t_cp)
        o = tuple(np.round(px[0]).astype(int))
        for k, col in enumerate([(0, 0, 255), (0, 255, 0), (255, 0, 0)]):  # x red, y green, z blue
            cv2.line(img, o, tuple(np.round(px[k + 1]).astype(int)), col, 2, cv2.LINE_AA)
        text = f"range {p.range_m:.2f} m  reproj {p.reproj_px:.2f} px  layers {','.join(map(str, p.layers))}"
    else:
        text = "no pose"
    cv2.putText(img, text, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 1, cv2.LINE_AA)
    return img
