"""Candidate patches for the verifier: positives from labels, negatives from the candidate stage.

Positives: every labelled layer fully in view, cut from the label's corners rolled
by a random rotation and jittered (what an edge candidate looks like), plus the
edge candidates that do match a label. Negatives: edge candidates that match no
label (the tag's own inner rings included: a wrong-scale quad is not the tag),
and candidates from background-only frames. Neither: a candidate near a layer's
corners, or covering half of a layer (IoU >= 0.5, e.g. three corners right and
one pulled away by glare): it shows the pad, so it is no "not a pad" example.
Targets: the class (layer, or ``n_layers`` for not-a-pad), the rotation r (the
tag's corner i is the quad's corner (i + r) % 4), and the corner offsets in
patch units.

any_ids (a model for any pad, trained on frames of random pads): the class counts
the layers nested inside the tag (the innermost 0; the outer of a 3-layer pad 2,
of a 2-layer pad 1; ``n_layers`` is then the most layers a pad may have), and the
offsets are in the quad's own corner order with r = 0: which corner is the tag's
corner 0 depends on the id's code, which the detector's cell read finds.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from nestedtag.detect.candidates import CandidateConfig, find_candidates
from nestedtag.detect.patch import CANONICAL, OFFSET_SCALE, PATCH, cut_patch, normalise
from nestedtag.geometry.quad import apply_homography

from .format import Frame, load_frames

__all__ = ["make_patches", "load_patches", "PatchDataset", "split_frames"]

MIN_WIDTH_PX = 10.0
MIN_CONTRAST = 8.0  # std of gray levels over a positive's border square; below: invisible (fog, a leg over it)
MATCH_MIN_PX = 3.0  # half-resolution candidates are off by up to ~2 px: never match tighter than this
NEAR_PAD_IOU = 0.5  # a candidate covering a layer this much shows the pad: no negative (one corner off, say)
PATCHES_VERSION = 4  # bump when the sampling changes: it is part of the cache key (4: low-contrast frames normalised)


def _match(quad: np.ndarray, corners: np.ndarray, tol: float) -> int | None:
    """Rotation r with quad[(i + r) % 4] ~ corners[i] (all within tol px), or None."""
    for r in range(4):
        if np.abs(quad[(np.arange(4) + r) % 4] - corners).max() < tol:
            return r
    return None


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two convex quads (px)."""
    import cv2

    a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
    inter, _ = cv2.intersectConvexConvex(a, b)
    union = abs(cv2.contourArea(a)) + abs(cv2.contourArea(b)) - inter
    return float(inter / union) if union > 0 else 0.0


def _targets(H: np.ndarray, corners: np.ndarray, r: int) -> np.ndarray:
    p = apply_homography(H, corners)
    return ((p - CANONICAL[(np.arange(4) + r) % 4]) / OFFSET_SCALE).reshape(-1)


def make_patches(frames: list[Frame], n_layers: int, seed: int = 0, jitter: int = 2, progress: bool = False,
                 any_ids: bool = False):
    """Arrays: X (N, PATCH, PATCH) uint8, cls (N,), rot (N,), off (N, 8) float32, frame (N,) index."""
    import cv2

    rng = np.random.default_rng(seed)
    X, C, R, O, F = [], [], [], [], []

    def add(gray, quad, c, r, corners, fidx):
        patch, H = cut_patch(gray, quad)
        if c < n_layers and patch[12:36, 12:36].std() < MIN_CONTRAST:
            return  # a label nobody could see: teaching it would be teaching noise
        if corners is not None and any_ids:  # the quad's own order: its corner j is the tag's (j - r) % 4
            corners, r = corners[(np.arange(4) - r) % 4], 0
        X.append(patch)
        C.append(c)
        R.append(r)
        O.append(_targets(H, corners, r) if corners is not None else np.zeros(8))
        F.append(fidx)

    cand_cfg = CandidateConfig(max_candidates=16, min_side_px=8.0)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="cutting patches", unit="frame")
    for f in frames:
        gray = _as_the_detector_sees(cv2.imread(str(f.path), cv2.IMREAD_GRAYSCALE))
        fidx = int(f.label["index"])
        # the class: the layer, or (any_ids) how many layers lie inside it
        labelled = [(len(f.layers) - 1 - L["layer"] if any_ids else L["layer"], np.asarray(L["corners"], float),
                     L["width_px"]) for L in f.layers
                    if L["in_view"] and L["width_px"] >= MIN_WIDTH_PX and L["layer"] < n_layers]
        for k, corners, width in labelled:
            for _ in range(jitter):
                r = int(rng.integers(4))
                quad = corners[(np.arange(4) - r) % 4] + rng.normal(0, 0.03 * width, (4, 2)).clip(
                    -0.08 * width, 0.08 * width)
                add(gray, quad, k, r, corners, fidx)
        for quad in find_candidates(gray, cand_cfg):
            hit = None
            for k, corners, width in labelled:
                r = _match(quad, corners, max(0.12 * width, MATCH_MIN_PX))
                if r is not None:
                    hit = (k, r, corners)
                    break
            # a candidate on any layer (labelled or not, any rotation, even loosely, or one corner
            # astray but covering the layer) is no negative: it shows the pad
            near_pad = any(_match(quad, np.asarray(L["corners"]), max(0.25 * L["width_px"], 2 * MATCH_MIN_PX))
                           is not None or _iou(quad, L["corners"]) >= NEAR_PAD_IOU for L in f.layers)
            if hit is not None:
                add(gray, quad, hit[0], hit[1], hit[2], fidx)
            elif not near_pad:
                add(gray, quad, n_layers, 0, None, fidx)
    if not X:
        return (np.zeros((0, PATCH, PATCH), np.uint8), np.zeros(0, np.int64), np.zeros(0, np.int64),
                np.zeros((0, 8), np.float32), np.zeros(0, np.int64))
    return (np.stack(X), np.array(C, np.int64), np.array(R, np.int64), np.array(O, np.float32),
            np.array(F, np.int64))


def _as_the_detector_sees(gray: np.ndarray) -> np.ndarray:
    """The frame the detector's CNN would cut its patches from: a low-contrast frame (fog, dusk)
    goes through the same normalised copy as in ``Detector`` (its low-contrast retry, with its
    default settings); any other frame as it is. The detector makes that copy only when nothing
    decoded in the frame, which on such frames is nearly always; a layer that did decode needs no
    CNN. Patch version 3 cut them from the foggy frame itself, which the CNN never sees then."""
    from nestedtag.detect.config import DetectorConfig
    from nestedtag.detect.contrast import low_contrast, normalise_contrast, unknown_pixels

    span = DetectorConfig().low_contrast_span
    if not low_contrast(gray, span):
        return gray
    return normalise_contrast(gray, unknown=unknown_pixels(gray, span / 2))


def load_patches(data_dir: str | Path, n_layers: int, seed: int = 0, progress: bool = False, any_ids: bool = False):
    """make_patches over a dataset folder, cached in DIR/patches-<hash>.npz (hash of the labels)."""
    from nestedtag.io import atomic_path

    d = Path(data_dir)
    frames = load_frames(d)
    key = [f.label["index"] for f in frames] + [n_layers, seed, PATCH, PATCHES_VERSION] + (["any"] if any_ids else [])
    h = hashlib.sha1(json.dumps(key).encode()).hexdigest()[:10]
    cache = d / f"patches-{h}.npz"
    if cache.exists():
        z = np.load(cache)
        return z["X"], z["cls"], z["rot"], z["off"], z["frame"]
    X, C, R, O, F = make_patches(frames, n_layers, seed, progress=progress, any_ids=any_ids)
    with atomic_path(cache, suffix=".npz") as tmp:
        np.savez_compressed(tmp, X=X, cls=C, rot=R, off=O, frame=F)
    return X, C, R, O, F


def split_frames(frame_ids: np.ndarray, val_frac: float = 0.2, seed: int = 0) -> np.ndarray:
    """Boolean mask of validation samples: whole frames go to one side (80/20 like the paper)."""
    ids = np.unique(frame_ids)
    rng = np.random.default_rng(seed)
    val = set(rng.choice(ids, size=max(1, int(round(val_frac * len(ids)))), replace=False).tolist())
    return np.array([i in val for i in frame_ids])


class PatchDataset:
    """torch Dataset over patch arrays; ``train`` adds photometric jitter (a separate eval transform)."""

    def __init__(self, X, cls, rot, off, train: bool, seed: int = 0) -> None:
        self.X, self.cls, self.rot, self.off, self.train = X, cls, rot, off, train
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.X)

    def __getitem__(self, i):
        import torch

        x = self.X[i].astype(np.float32) / 255.0
        if self.train:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            x = np.clip(x * rng.uniform(0.6, 1.4) + rng.uniform(-0.2, 0.2) + rng.normal(0, 0.02, x.shape), 0, 1)
        x = normalise(x)
        return (torch.from_numpy(x[None].astype(np.float32)), int(self.cls[i]), int(self.rot[i]),
                torch.from_numpy(self.off[i]))
