"""Frames for the dense corner model (``training/corners.py``): whole frames at a quarter of
1280x720, each with the image positions of every layer's four border-square corners.

Most frames carry an adverse class or pair of ``bench --hard --severe`` (drawn with other
seeds than the bench's), some are plain, some are background only (clutter, water); the pad's
ids are random, so the model learns the family's border squares, not one pad's codes. One
``.npz`` per shard, written atomically; a shard already there is kept (resumable).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nestedtag.detect.proposals import INPUT_WH
from nestedtag.errors import ConfigError

__all__ = ["corner_frames", "build_corner_set", "load_corner_set"]


def corner_frames(n: int, seed: int, background: float = 0.15, plain: float = 0.25):
    """Yields (image (180, 320) uint8, corners (3, 4, 2) float32 in input px, in view (3, 4) bool)
    for ``n`` frames: a share ``background`` without a pad, ``plain`` with only sensor noise, the
    rest with one adverse class or pair of the severe bench, at its severities."""
    import cv2

    from nestedtag.geometry.camera import Camera
    from nestedtag.pad import PadSpec
    from nestedtag.scene.backgrounds import clutter_frames, water_background
    from nestedtag.scene.degrade import ADVERSE_CLASSES, adverse
    from nestedtag.scene.render import render_pad
    from nestedtag.scene.views import adverse_view

    cam = Camera.default()
    rng = np.random.default_rng(seed)
    bgs = [water_background(cam.height, cam.width, np.random.default_rng(seed * 7 + k)) for k in range(4)]
    clutter = clutter_frames(cam, n, seed * 7 + 5)
    scale = cam.width / INPUT_WH[0]  # full-resolution pixels per model-input pixel (area downscaling)
    for i in range(n):
        u = rng.random()
        corners = np.zeros((3, 4, 2), np.float32)
        seen = np.zeros((3, 4), bool)
        if u < background:
            img = next(clutter) if rng.random() < 0.6 else np.clip(
                bgs[i % len(bgs)] * 255 + rng.normal(0, rng.uniform(2, 8), bgs[0].shape), 0, 255).astype(np.uint8)
            yield cv2.resize(img, INPUT_WH, interpolation=cv2.INTER_AREA), corners, seen
            continue
        cls = () if u < background + plain else ADVERSE_CLASSES[int(rng.integers(len(ADVERSE_CLASSES)))]
        ids = rng.choice(200, 3, replace=False)
        spec = PadSpec.nested(ids=tuple(int(k) for k in ids))
        R, t = adverse_view(spec, cam, rng, "partial" in cls)
        r = render_pad(spec, cam, R, t, bgs[i % len(bgs)])
        img = r.image.astype(np.float32)
        for kind in cls:
            img = adverse(img, kind, r.layers, rng)
        sigma = rng.uniform(3, 8) if "low_contrast" in cls else rng.uniform(1.5, 4)
        img = np.clip(np.round(img + rng.normal(0, sigma, img.shape)), 0, 255).astype(np.uint8)
        for k, L in enumerate(r.layers[:3]):
            c = np.asarray(L.corners, np.float32)
            corners[k] = (c + 0.5) / scale - 0.5
            seen[k] = (c[:, 0] >= 0) & (c[:, 0] <= cam.width - 1) & (c[:, 1] >= 0) & (c[:, 1] <= cam.height - 1)
        yield cv2.resize(img, INPUT_WH, interpolation=cv2.INTER_AREA), corners, seen


def build_corner_set(out_dir: str | Path, n: int, seed: int, shard_size: int = 250, progress: bool = True) -> Path:
    """Writes ``n`` frames as shards ``corners-<seed>-<k>.npz`` under out_dir (atomically; shards
    already there are kept, so an interrupted run resumes)."""
    if n <= 0 or shard_size <= 0:
        raise ConfigError(f"frames and shard size must be > 0, got {n} and {shard_size}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    shards = range((n + shard_size - 1) // shard_size)
    if progress:
        from tqdm import tqdm

        shards = tqdm(shards, desc="corner shards", unit="shard")
    for k in shards:
        path = out / f"corners-{seed}-{k:03d}.npz"
        if path.exists():
            continue
        m = min(shard_size, n - k * shard_size)
        frames = list(corner_frames(m, seed * 1000 + k))
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, images=np.stack([f[0] for f in frames]), corners=np.stack([f[1] for f in frames]),
                            seen=np.stack([f[2] for f in frames]))
        tmp.replace(path)
    return out


def load_corner_set(*dirs: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(images (N, 180, 320) uint8, corners (N, 3, 4, 2), seen (N, 3, 4)) of every shard under dirs."""
    paths = sorted(p for d in dirs for p in Path(d).glob("corners-*.npz") if not p.name.endswith(".tmp.npz"))
    if not paths:
        raise ConfigError(f"no corner shards (corners-*.npz) under {', '.join(map(str, dirs))}: "
                          "make them with `nestedtag dataset corners`")
    parts = [np.load(p) for p in paths]
    return tuple(np.concatenate([z[key] for z in parts]) for key in ("images", "corners", "seen"))
