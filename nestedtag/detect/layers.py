"""Stage 4: the nested-geometry check. Accepted layers must agree with each other.

Each layer's four corners give a homography from the pad plane to the image;
the outer layer's homography predicts where every inner layer must be (same
centre, 1/5 the scale, same orientation). The largest mutually consistent set
of layers is kept (decoded before verified, then those whose cells read as their
code, then by score); the rest are reported as outliers and never reach the pose.
"""

from __future__ import annotations

import itertools

import numpy as np

from nestedtag.geometry.quad import apply_homography, homography_from_quads, mean_side
from nestedtag.pad import PadSpec

from .decode import LayerDetection

__all__ = ["consistent_layers", "prediction_error"]


def prediction_error(pad: PadSpec, outer: LayerDetection, inner: LayerDetection,
                     outer_px: np.ndarray, inner_px: np.ndarray) -> float:
    """Where ``outer``'s homography puts ``inner``'s corners, off by this fraction of inner's size.

    outer_px, inner_px : (4, 2) undistorted corners.
    """
    H = homography_from_quads(pad.layers[outer.layer].corners_m[:, :2], outer_px)
    pred = apply_homography(H, pad.layers[inner.layer].corners_m[:, :2])
    return float(np.linalg.norm(pred - inner_px, axis=1).max()) / max(mean_side(inner_px), 1e-9)


def consistent_layers(pad: PadSpec, dets: list[LayerDetection], undistorted: list[np.ndarray],
                      tol: float = 0.2, read: frozenset = frozenset(),
                      whole: frozenset = frozenset()) -> tuple[list[int], list[int]]:
    """Indices into ``dets`` of the kept and of the rejected detections.

    One detection per layer survives (decoded first, then the higher score); a
    set is consistent when every pair passes :func:`prediction_error` < tol,
    predicting the smaller layer from the larger. Of consistent sets of one size,
    the one with the most decoded layers wins, then the most in ``read`` (indices of
    undecoded layers whose cells read as their code: a witness the score is not), then the
    most in ``whole`` (indices of layers whose whole printed tag is in view: one cut by the
    frame edge never enters the pose), then the highest score.
    """
    best_per_layer: dict[int, int] = {}
    for i, d in enumerate(dets):
        j = best_per_layer.get(d.layer)
        if j is None or (d.decoded, d.score) > (dets[j].decoded, dets[j].score):
            best_per_layer[d.layer] = i
    cand = sorted(best_per_layer.values(), key=lambda i: dets[i].layer)
    ok_pair: dict[tuple[int, int], bool] = {}
    for a, b in itertools.combinations(cand, 2):  # layers sorted: a is the outer one
        ok_pair[(a, b)] = prediction_error(pad, dets[a], dets[b], undistorted[a], undistorted[b]) < tol
    best: tuple = ()
    best_key = (-1,)
    for size in range(len(cand), 0, -1):
        for subset in itertools.combinations(cand, size):
            if all(ok_pair[p] for p in itertools.combinations(subset, 2)):
                key = (size, sum(dets[i].decoded for i in subset), sum(i in read for i in subset),
                       sum(i in whole for i in subset), sum(dets[i].score for i in subset))
                if key > best_key:
                    best, best_key = subset, key
        if best:
            break
    kept = list(best)
    return kept, [i for i in range(len(dets)) if i not in kept]
