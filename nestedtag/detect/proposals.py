"""Stage 2c: candidate quads from the dense corner model (``training/corners.py``), through ONNX
Runtime (no torch on the flight side).

The model sees the whole frame at 320x180 and says, per layer, where border-square corners are
and where each one's pad centre is. Corners whose centres agree make a quad (three make one
too: the fourth completes the parallelogram). The quads go to the verifier CNN like any
candidate; they are never a pose by themselves. Only run when nothing decoded.

At a quarter of the frame's resolution a corner is placed to about one output cell (16 px of
the frame), too coarse for a small tag: on the severe bench's misses (seed 100) the model saw
all four corners of the outer tag in 34 of 54 frames where no candidate came within 10 % of
it, and its quads were 13-40 % of the tag's width off. So a second look: the strongest pad
centres the first pass predicts (``zoom`` of them) are looked at again in a crop of the frame
scaled so the tag is about ``ZOOM_SIDE`` model pixels wide (a nearer pad, to the model), and
the crop's quads come first.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nestedtag.io import DATA_DIR

__all__ = ["CornerProposer", "CORNER_MODEL", "load_default_proposer", "INPUT_WH", "STRIDE", "VEC_SCALE",
           "LAYERS", "ZOOM_SIDE", "normalise", "zoom_crop"]

CORNER_MODEL = DATA_DIR / "corners.onnx"
# the model's contract, shared with its frames (datasets/corners.py) and training (training/corners.py)
INPUT_WH = (320, 180)  # the frame at this size (1280x720 at a quarter)
STRIDE = 4  # input pixels per output cell
VEC_SCALE = 64.0  # the centre vector is predicted in units of this many input pixels
LAYERS = 3  # heatmap, offset and vector channels per layer, outermost first
ZOOM_SIDE = 32.0  # model pixels across a border square in the zoomed look (24: 8, 32: 10, 64: 7 of
# 54 seed-100 misses with a quad within 10 %)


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
                 per_layer: int = 8, zoom: int = 2) -> None:
        """zoom: how many predicted pad centres get a second, zoomed look (0: none)."""
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        self.threshold = threshold
        self.per_layer = per_layer
        self.zoom = zoom

    def maps(self, gray: np.ndarray) -> np.ndarray:
        """(15, 45, 80) raw outputs for a uint8 frame (resized to 320x180)."""
        import cv2

        return self._run(cv2.resize(gray, INPUT_WH, interpolation=cv2.INTER_AREA))

    def _run(self, small: np.ndarray) -> np.ndarray:
        x = normalise(small)
        return self.session.run(None, {"frame": x[None, None]})[0][0]

    def __call__(self, gray: np.ndarray) -> list[tuple[int, np.ndarray]]:
        out = self.maps(gray)
        sx, sy = gray.shape[1] / INPUT_WH[0], gray.shape[0] / INPUT_WH[1]
        to_full = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]])  # model px -> frame px
        peaks = self._peaks(out)
        found = _quads(peaks, to_full)
        zoomed = []
        for centre, side in _pad_centres(peaks)[:self.zoom]:
            width = INPUT_WH[0] * side * sx / ZOOM_SIDE  # the crop, in frame pixels
            if width > 0.6 * gray.shape[1]:
                continue  # the tag is large enough in the first look
            crop, M = zoom_crop(gray, to_full @ np.r_[centre, 1.0], width)
            zoomed += _quads(self._peaks(self._run(crop)), M)
        zoomed.sort(key=lambda f: -f[0])
        found.sort(key=lambda f: -f[0])
        return [(k, q) for _, k, q in zoomed + found]

    def _peaks(self, out: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per layer, its corners above the threshold, strongest first (at most per_layer):
        positions, their predicted pad centres (model pixels) and scores."""
        import cv2

        peaks = []
        for k in range(LAYERS):
            heat = 1 / (1 + np.exp(-out[k]))
            peak = (heat >= cv2.dilate(heat, np.ones((3, 3), np.uint8))) & (heat > self.threshold)
            rows, cols = np.nonzero(peak)
            top = np.argsort(-heat[rows, cols])[:self.per_layer]
            rows, cols = rows[top], cols[top]
            pos = np.column_stack([cols + out[LAYERS + 2 * k, rows, cols],
                                   rows + out[LAYERS + 2 * k + 1, rows, cols]]) * STRIDE
            vec = np.column_stack([out[3 * LAYERS + 2 * k, rows, cols],
                                   out[3 * LAYERS + 2 * k + 1, rows, cols]]) * VEC_SCALE
            peaks.append((pos, pos + vec, heat[rows, cols]))
        return peaks


def _quads(peaks, M: np.ndarray) -> list[tuple[float, int, np.ndarray]]:
    """(score, layer, quad in frame pixels) from one look's peaks; M maps its model pixels to the frame."""
    return [(s, k, quad @ M[:, :2].T + M[:, 2]) for k, (pos, centre, score) in enumerate(peaks)
            for quad, s in _group(pos, centre, score)]


def _pad_centres(peaks) -> list[tuple[np.ndarray, float]]:
    """Where the corners say pads are: (centre in model pixels, that layer's border-square side),
    strongest corner first, one per place and size (a corner is at side / sqrt 2 from its
    centre; an inner layer at the same centre is a closer look)."""
    cands = [(float(s), c, float(np.linalg.norm(c - p)) * np.sqrt(2))
             for pos, centre, score in peaks for p, c, s in zip(pos, centre, score)]
    cands.sort(key=lambda c: -c[0])
    kept: list[tuple[np.ndarray, float]] = []
    for _, c, side in cands:
        if side >= 2.0 and not any(np.linalg.norm(c - o) < max(3.0, 0.5 * s) and 0.5 < side / s < 2.0
                                   for o, s in kept):
            kept.append((c, side))
    return kept


def zoom_crop(gray: np.ndarray, centre, width: float) -> tuple[np.ndarray, np.ndarray]:
    """A model-sized (320x180) crop of the frame, ``width`` frame pixels wide around ``centre``
    (frame pixels, pixel centres at integers; the frame's edge replicated beyond it), and the
    (2, 3) affine map from the crop's pixels to the frame's."""
    import cv2

    s = width / INPUT_WH[0]  # frame pixels per model pixel
    h = s * INPUT_WH[1]
    # model pixel u's centre lies (u + 0.5) s from the crop's edge
    M = np.array([[s, 0.0, centre[0] - width / 2 + 0.5 * s],
                  [0.0, s, centre[1] - h / 2 + 0.5 * s]])
    src, M_src = gray, M
    if s > 1.5:  # shrinking: average first, as the first look's resize does
        f = int(s)
        src = cv2.resize(gray, (gray.shape[1] // f, gray.shape[0] // f), interpolation=cv2.INTER_AREA)
        g = np.array([[gray.shape[1] / src.shape[1]], [gray.shape[0] / src.shape[0]]])  # per axis
        M_src = np.column_stack([M[:, :2] / g, (M[:, 2:] + 0.5) / g - 0.5])
    crop = cv2.warpAffine(src, M_src, INPUT_WH, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)
    return crop, M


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
