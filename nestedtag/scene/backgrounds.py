"""What the pad is seen against: procedural water, and quad-like clutter (hard negatives)."""

from __future__ import annotations

import numpy as np

__all__ = ["water_background", "draw_clutter", "clutter_frames"]


def water_background(height: int, width: int, rng: np.random.Generator, level: float = 0.35) -> np.ndarray:
    """Procedural water: swell, ripples, sky-reflection gradient and glints. (H, W) float32 in [0, 1]."""
    import cv2

    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    img = np.full((height, width), level, np.float32)
    for _ in range(6):
        k = rng.uniform(0.005, 0.05)
        a = rng.uniform(0, np.pi)
        img += rng.uniform(0.01, 0.05) * np.sin(k * (np.cos(a) * x + np.sin(a) * y) + rng.uniform(0, 6.3))
    noise = cv2.GaussianBlur(rng.normal(0, 1, (height // 4 + 1, width // 4 + 1)).astype(np.float32), (0, 0), 1.5)
    img += 0.06 * cv2.resize(noise, (width, height), interpolation=cv2.INTER_CUBIC)
    img += rng.uniform(-0.1, 0.1) * (y / height - 0.5)
    glints = (rng.random((height, width)) > 0.9993).astype(np.float32)
    img += 0.6 * cv2.GaussianBlur(glints, (0, 0), 1.2) * 8
    return np.clip(img, 0, 1)


def draw_clutter(img: np.ndarray, rng: np.random.Generator, count: int) -> np.ndarray:
    """Quad-like clutter on a (H, W) uint8 or float image in place: boxes, tiles, nested squares
    (the most pad-like thing there is). Returns img."""
    import cv2

    h, w = img.shape[:2]
    scale = 255 if img.dtype == np.uint8 else 1.0
    for _ in range(count):
        c = rng.uniform([0, 0], [w, h])
        s = rng.uniform(8, 160) * w / 1280
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(s), float(s * rng.uniform(0.7, 1.4))),
                             float(rng.uniform(0, 90))))
        cv2.fillPoly(img, [np.round(box).astype(np.int32)], float(rng.uniform(0, 1)) * scale)
        if rng.random() < 0.3:
            inner = c + (box - c) * rng.uniform(0.3, 0.7)
            cv2.fillPoly(img, [np.round(inner).astype(np.int32)], float(rng.uniform(0, 1)) * scale)
    return img


def clutter_frames(camera, n: int, seed: int = 12):
    """Background-only frames full of quads: boxes, tiles, nested squares, on water or flat."""
    rng = np.random.default_rng(seed)
    base = (water_background(camera.height, camera.width, rng) * 255).astype(np.uint8)
    for i in range(n):
        img = base.copy() if i % 2 else np.full_like(base, int(rng.integers(60, 200)))
        draw_clutter(img, rng, int(rng.integers(20, 60)))
        yield np.clip(img.astype(np.float32) + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
