"""Faint frames: whether a frame is low contrast, which of its pixels show something in front of the
fog (glare, an occluder), and a denoised, locally normalised copy for the decoder and the cell reads
(fog, haze, dusk: ``bench --hard --severe`` low contrast, 3-10 % of full scale in sensor noise)."""

from __future__ import annotations

import numpy as np

__all__ = ["low_contrast", "normalise_contrast", "occluder_pixels", "unknown_pixels"]


def low_contrast(gray: np.ndarray, limit: float) -> bool:
    """Whether the frame has less contrast than ``limit`` grey levels (on every 4th pixel: cheap):
    its 1st-99th percentile range is less, or, outliers of one sign aside, every step between
    neighbouring samples (4 px apart) is.

    The outliers (more than limit / 2 from the frame's median, on a 3x3 mean of the samples
    against noise) are a glare blob (bright, clipped) or an occluder (a dark or bright bar) over
    a foggy frame: they used to be its contrast (severe seed 100: 118-141 grey levels on low
    contrast + glare frames, all missed; 15 of 20 low contrast + occlusion frames not sent to the
    enhanced copy). Outliers of both signs are a clear object (a pad's black and white cells
    against water): not low contrast. The step keeps a small clear pad on calm water beside glare
    out: its edges step 211-218 where fog steps at most 50, and the enhanced copy hurt it (classic
    bench --hard glare: 97.5 -> 85 % without the step)."""
    import cv2

    g = gray[::4, ::4]
    lo, hi = np.percentile(g, (1, 99))
    if hi - lo < limit:
        return True
    s = cv2.blur(g, (3, 3)).astype(np.int16)
    m = float(np.median(s))
    dark, bright = s < m - limit / 2, (s > m + limit / 2) | (g >= 250)
    few = max(4, g.size // 1000)  # samples of noise, not an object
    far = dark | bright
    if (dark.sum() > few and bright.sum() > few) or far.sum() > g.size // 2:
        return False
    away = cv2.erode((~far & (g > 5)).astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    f = g.astype(np.int16)
    dx = np.abs(np.diff(f, axis=1))[away[:, 1:] & away[:, :-1]]
    dy = np.abs(np.diff(f, axis=0))[away[1:] & away[:-1]]
    return max(int(dx.max(initial=0)), int(dy.max(initial=0))) < limit


def unknown_pixels(gray: np.ndarray, outlier: float, sigma: float = 1.5) -> np.ndarray:
    """(h, w) bool: pixels of a foggy frame that show something else than the scene behind the
    fog: clipped (>= 250: glare) or, smoothed (Gaussian, sigma px), more than ``outlier`` grey
    levels from the fog's level (a dark or bright occluder), with a 9 px margin (the halo, a
    blurred edge). The fog's level is a median over 31 x 31 cells of 16 px (the frame at 1/16
    size), so a bar up to about 250 px wide does not move it, and a slow gradient does."""
    import cv2

    h, w = gray.shape
    small = cv2.resize(gray, (max(1, w // 16), max(1, h // 16)), interpolation=cv2.INTER_AREA)
    k = max(3, min(31, (min(small.shape) - 1) | 1))
    level = cv2.resize(cv2.medianBlur(small, k), (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    f = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), sigma)
    return _with_margin((gray >= 250) | (np.abs(f - level) > outlier))


def _with_margin(mask: np.ndarray) -> np.ndarray:
    """The mask grown by 4 px on every side (a 9 x 9 square): a blob's halo, a blurred edge."""
    import cv2

    return cv2.dilate(mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)


def occluder_pixels(unknown: np.ndarray, gray: np.ndarray) -> np.ndarray:
    """The parts of ``unknown`` (unknown_pixels) without a clipped pixel (>= 250): occluders, not
    glare."""
    import cv2

    _, lab = cv2.connectedComponents(unknown.astype(np.uint8), connectivity=8)
    glare = np.unique(lab[gray >= 250])
    return unknown & ~np.isin(lab, glare[glare > 0])


def normalise_contrast(gray: np.ndarray, sigma: float = 1.5, unknown: np.ndarray | None = None) -> np.ndarray:
    """Denoised (Gaussian, sigma px) and locally normalised (zero mean, unit deviation over a
    window of 1/20 of the frame width) copy of a frame, as uint8 around 128. A symmetric blur
    and a smooth normalisation move no step edge; a 3 % contrast pad in sigma-8 noise decodes
    in it (measured in docs/detector.md).

    unknown: (h, w) bool, pixels that take the local mean of the rest first (``unknown_pixels``);
    default: the clipped ones (>= 250) and a 9 px margin. A glare blob's or an occluder's edge
    would otherwise set the local deviation and hide a faint pad beside it."""
    import cv2

    f = gray.astype(np.float32)
    win = max(15, gray.shape[1] // 20) | 1
    if unknown is None:
        unknown = gray >= 250
        if unknown.any():
            unknown = _with_margin(unknown)
    if unknown.any():
        lit = (~unknown).astype(np.float32)
        fill = cv2.blur(f * lit, (win, win)) / np.maximum(cv2.blur(lit, (win, win)), 1e-3)
        f = np.where(unknown, fill, f)
    f = cv2.GaussianBlur(f, (0, 0), sigma)
    m = cv2.blur(f, (win, win))
    v = cv2.blur(f * f, (win, win)) - m * m
    return np.clip(128 + (f - m) * (48 / np.sqrt(np.maximum(v, 1.0))), 0, 255).astype(np.uint8)
