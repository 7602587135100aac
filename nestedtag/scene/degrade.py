"""Image degradations with OpenCV only (the flight side has no albumentations): blur and noise,
and the adverse classes at a tester's severities (the severe bench and `dataset synth --severe`)."""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["motion_blur_kernel", "degrade", "adverse", "ADVERSE", "ADVERSE_CLASSES"]

ADVERSE = ("low_contrast", "motion_blur", "glare", "occlusion", "partial")  # "partial" is a view, not an effect
# every class alone, then every pair: what the severe bench reports and the corner model trains on
ADVERSE_CLASSES = tuple((k,) for k in ADVERSE) + tuple(itertools.combinations(ADVERSE, 2))


def motion_blur_kernel(n: int, angle_deg: float) -> np.ndarray:
    """(m, m) float32 line kernel of length n at angle_deg, summing to 1, centred on its
    middle cell (m = n, or n + 1 for an even n: the line's two end cells weigh half).

    Centred on the cell ``cv2.filter2D`` anchors at (m // 2), a blurred frame shows the scene
    where it was at mid-exposure: the view the frame is rendered for. An (n, n) kernel of an
    even length is centred between cells and moved every frame it blurred by 0.5-0.9 px
    (bench frames with such a blur: lateral errors 10-50x the pose covariance's)."""
    import cv2

    m = n | 1
    k = np.zeros((m, m), np.float32)
    k[m // 2, :] = 1.0
    if m > n:
        k[m // 2, [0, -1]] = 0.5
    c = (m - 1) / 2
    k = cv2.warpAffine(k, cv2.getRotationMatrix2D((c, c), angle_deg, 1.0), (m, m))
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


def _target(truth):
    """The largest layer whole in view (and over 12 px): the tag a glare blob or an occluder is
    sized by. Not simply the outer layer: when it runs out of the frame (close up, or the partial
    class) a bar a third of its width across the centre hides every layer in view."""
    visible = [L for L in truth if L.in_view and L.width_px > 12]
    return max(visible, key=lambda L: L.width_px) if visible else max(truth, key=lambda L: L.width_px)


def adverse(img: np.ndarray, kind: str, truth, rng: np.random.Generator) -> np.ndarray:
    """One adverse class at a tester's severity (``nestedtag.bench.severe`` lists them) on a float32
    frame of grey levels, before sensor noise; ``truth``: the layers' projected truth, outermost first."""
    import cv2

    h, w = img.shape[:2]
    if kind == "low_contrast":
        level = rng.uniform(60, 190)
        return (img / 255.0 - 0.5) * (rng.uniform(0.03, 0.10) * 255) + level
    if kind == "motion_blur":
        return cv2.filter2D(img, -1, motion_blur_kernel(int(rng.integers(15, 46)), rng.uniform(0, 180)))
    if kind == "glare":
        tag = _target(truth)
        area = tag.width_px**2 * (10 / 6) ** 2  # the whole printed tag, not its border square
        r = np.sqrt(rng.uniform(0.1, 1 / 3) * area / np.pi)
        c = tag.corners.mean(0) + rng.uniform(-0.35, 0.35, 2) * tag.width_px
        yy, xx = np.mgrid[0:h, 0:w]
        d2 = ((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (r * r)
        core = np.where(d2 <= 1, 255.0, 255.0 * np.exp(-(d2 - 1) * 3))  # saturated core, bright halo
        return np.maximum(img, core.astype(np.float32))
    if kind == "occlusion":
        # "a third of the outer tag's width": of the outermost tag in view. Sized by the pad's outer
        # tag while that was out of the frame (about half of the occlusion frames, all of
        # occlusion+partial), the bar covered over 90 % of the cells of every layer in view on 15,
        # 27 and 22 of the 100 occlusion frames of severe seeds 100, 101, 21: no one could see the pad
        outer = _target(truth)
        width = rng.uniform(0.1, 1 / 3) * outer.width_px * 10 / 6
        c = outer.corners.mean(0)
        if rng.random() < 0.5:  # along the border instead of across the centre
            side = int(rng.integers(4))
            a, b = outer.corners[side], outer.corners[(side + 1) % 4]
            c = (a + b) / 2
        ang = rng.uniform(0, np.pi)
        d = np.array([np.cos(ang), np.sin(ang)]) * 3 * outer.width_px
        n = np.array([-np.sin(ang), np.cos(ang)]) * width / 2
        poly = np.array([c - d - n, c + d - n, c + d + n, c - d + n])
        mask = np.zeros((h, w), np.float32)
        cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 1.0)
        if rng.random() < 0.5:  # a blurred occluder (out of focus, a leg close to the lens)
            k = int(max(3, width * 0.3)) | 1
            mask = cv2.GaussianBlur(mask, (k, k), 0)
        value = rng.uniform(5, 50) if rng.random() < 0.5 else rng.uniform(200, 250)
        return img * (1 - mask) + value * mask
    if kind == "partial":
        return img  # the view itself is the class
    raise ValueError(kind)
