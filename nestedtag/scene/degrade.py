"""Image degradations with OpenCV only (the flight side has no albumentations): blur and noise."""

from __future__ import annotations

import numpy as np

__all__ = ["motion_blur_kernel", "degrade"]


def motion_blur_kernel(n: int, angle_deg: float) -> np.ndarray:
    """(n, n) float32 line kernel of length n at angle_deg, summing to 1."""
    import cv2

    k = np.zeros((n, n), np.float32)
    k[n // 2, :] = 1.0 / n
    M = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), angle_deg, 1.0)
    k = cv2.warpAffine(k, M, (n, n))
    return k / max(float(k.sum()), 1e-6)


def degrade(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Motion or defocus blur and sensor noise, with OpenCV only (the flight side has no albumentations)."""
    import cv2

    img = image.astype(np.float32)
    if rng.random() < 0.5:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 1.5))
    else:
        img = cv2.filter2D(img, -1, motion_blur_kernel(int(rng.integers(3, 8)), rng.uniform(0, 180)))
    img += rng.normal(0, rng.uniform(2, 6), img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)
