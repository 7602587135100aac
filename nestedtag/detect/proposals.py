"""Stage 2c: candidate quads from the dense corner model (``training/corners.py``), through ONNX
Runtime (no torch on the flight side).

The model sees the whole frame at 320x180 and says, per layer, where border-square corners are
and where each one's pad centre is. Corners whose centres agree make a quad (three make one
too: the fourth completes the parallelogram). The quads go to the verifier CNN like any
candidate; they are never a pose by themselves. Only run when nothing decoded.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nestedtag.io import DATA_DIR

__all__ = ["CornerProposer", "CORNER_MODEL", "load_default_proposer", "INPUT_WH", "STRIDE", "VEC_SCALE",
           "LAYERS", "normalise"]

CORNER_MODEL = DATA_DIR / "corners.onnx"
# the model's contract, shared with its frames (datasets/corners.py) and training (training/corners.py)
INPUT_WH = (320, 180)  # the frame at this size (1280x720 at a quarter)
STRIDE = 4  # input pixels per output cell
VEC_SCALE = 64.0  # the centre vector is predicted in units of this many input pixels
LAYERS = 3  # heatmap, offset and vector channels per layer, outermost first


def normalise(images: np.ndarray) -> np.ndarray:
    """uint8 frames (..., H, W) -> float32, zero mean and unit deviation per frame (fog and dusk
    look like daylight to the model)."""
    x = images.astype(np.float32)
    m = x.mean(axis=(-2, -1), keepdims=True)
    sd = x.std(axis=(-2, -1), keepdims=True)
    return (x - m) / np.maximum(sd, 1.0)


class CornerProposer:
    """``proposer(gray) -> [(layer, (4, 2) corners)]``: quads in full-resolution pixels, in
    libapriltag's rotational sense, starting at an arbitrary corner; best first."""

    def __init__(self, path: str | Path = CORNER_MODEL, threads: int = 1, threshold: float = 0.3,
                 per_layer: int = 8) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        self.threshold = threshold
        self.per_layer = per_layer

    def maps(self, gray: np.ndarray) -> np.ndarray:
        """(15, 45, 80) raw outputs for a uint8 frame (resized to 320x180)."""
        import cv2

        x = normalise(cv2.resize(gray, INPUT_WH, interpolation=cv2.INTER_AREA))
        return self.session.run(None, {"frame": x[None, None]})[0][0]

    def __call__(self, gray: np.ndarray) -> list[tuple[int, np.ndarray]]:
        import cv2

        out = self.maps(gray)
        sx, sy = gray.shape[1] / INPUT_WH[0], gray.shape[0] / INPUT_WH[1]
        found = []
        for k in range(LAYERS):
            heat = 1 / (1 + np.exp(-out[k]))
            peak = (heat >= cv2.dilate(heat, np.ones((3, 3), np.uint8))) & (heat > self.threshold)
            rows, cols = np.nonzero(peak)
            if len(rows) == 0:
                continue
            top = np.argsort(-heat[rows, cols])[:self.per_layer]
            rows, cols = rows[top], cols[top]
            pos = np.column_stack([cols + out[LAYERS + 2 * k, rows, cols],
                                   rows + out[LAYERS + 2 * k + 1, rows, cols]]) * STRIDE
            vec = np.column_stack([out[3 * LAYERS + 2 * k, rows, cols],
                                   out[3 * LAYERS + 2 * k + 1, rows, cols]]) * VEC_SCALE
            for quad, score in _group(pos, pos + vec, heat[rows, cols]):
                full = np.column_stack([(quad[:, 0] + 0.5) * sx - 0.5, (quad[:, 1] + 0.5) * sy - 0.5])
                found.append((score, k, full))
        found.sort(key=lambda f: -f[0])
        return [(k, q) for _, k, q in found]


def _group(pos: np.ndarray, centre: np.ndarray, score: np.ndarray):
    """Yields (quad (4, 2), score) from corner positions whose pad centres agree (within half the
    corner's distance to its centre, 2 px at least: the centre vectors of a 50-250 px tag are
    2-20 px off), strongest corners first, each at least 60 deg from the others around the
    group's centre (one per corner of the quad)."""
    free = np.ones(len(pos), bool)
    reach = np.linalg.norm(centre - pos, axis=1)
    for i in np.argsort(-score):
        if not free[i]:
            continue
        d = np.linalg.norm(centre - centre[i], axis=1)
        members = np.nonzero(free & (d < 2.0 + 0.5 * np.maximum(reach, reach[i])))[0]
        members = members[np.argsort(-score[members])]
        c = centre[members].mean(axis=0)
        ang = np.arctan2(pos[members, 1] - c[1], pos[members, 0] - c[0])
        chosen: list[int] = []
        taken: list[float] = []  # the chosen corners' angles
        for m, a in zip(members, ang):
            if all(abs((a - b + np.pi) % (2 * np.pi) - np.pi) > np.pi / 3 for b in taken):
                chosen.append(int(m))
                taken.append(float(a))
            if len(chosen) == 4:
                break
        if len(chosen) < 3:
            continue
        free[chosen] = False
        chosen_ang = np.arctan2(pos[chosen, 1] - c[1], pos[chosen, 0] - c[0])
        order = np.argsort(chosen_ang)
        q = pos[np.array(chosen)[order]]
        if len(q) == 3:  # the fourth corner completes the parallelogram, opposite the middle one
            sa = np.sort(chosen_ang)
            gaps = np.diff(np.concatenate([sa, [sa[0] + 2 * np.pi]]))
            j = int(np.argmax(gaps))  # the missing corner lies in the widest angular gap
            a, b, m = q[j], q[(j + 1) % 3], q[(j + 2) % 3]
            q = np.insert(q, j + 1, a + b - m, axis=0)
        if not _convex(q):
            continue
        area = 0.5 * float(np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]))
        if area > 0:  # libapriltag's sense: a negative oriented area in image coordinates
            q = q[::-1].copy()
        yield q, float(score[chosen].mean())


def _convex(q: np.ndarray) -> bool:
    e = q[[1, 2, 3, 0]] - q
    z = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    return bool(np.all(z > 0) or np.all(z < 0))


def load_default_proposer() -> CornerProposer | None:
    """The bundled corner model, or None when it is not installed."""
    return CornerProposer() if CORNER_MODEL.exists() else None
