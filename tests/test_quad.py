"""Quad geometry (geometry/quad.py): squares whose one side an occluder took, made whole; the
fast paths of mean_side and apply_homography against OpenCV and plain numpy."""

import cv2
import numpy as np
import pytest

from nestedtag.geometry.quad import apply_homography, mean_side, squared_on_side


def _square(rng, side=100.0):
    a = rng.uniform(0, 2 * np.pi)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    unit = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) - 0.5
    return rng.uniform(200, 600, 2) + side * unit @ R.T


@pytest.mark.parametrize("k", [0, 1, 2, 3])
@pytest.mark.parametrize("cut", [-0.35, -0.1, 0.2, 0.4])
def test_a_square_with_one_side_moved_is_made_whole(rng, k, cut):
    """Side k slid along the adjacent sides (a bar's edge inside the tag: cut < 0; a bright bar
    merged with the white ring: cut > 0) comes back; the other two corners do not move."""
    sq = _square(rng)
    moved = sq.copy()
    a, b, c, d = (sq[(k + j) % 4] for j in range(4))
    moved[k] = a + cut * (a - d)
    moved[(k + 1) % 4] = b + cut * (b - c)
    out = squared_on_side(moved, k)
    np.testing.assert_allclose(out, sq, atol=1e-9)
    for j in (k + 2, k + 3):
        np.testing.assert_array_equal(out[j % 4], moved[j % 4])


def test_a_whole_square_stays_as_it_is(rng):
    sq = _square(rng)
    for k in range(4):
        np.testing.assert_allclose(squared_on_side(sq, k), sq, atol=1e-9)


def test_mean_side_and_apply_homography_match_the_reference_formulas(rng):
    """The plain-float path for quads (and the general one for other polygons) against numpy's
    closed-polygon perimeter; apply_homography against cv2.perspectiveTransform."""
    for n in (4, 4, 4, 5, 7):
        poly = rng.uniform(-500, 1500, (n, 2))
        ref = float(np.linalg.norm(poly - np.roll(poly, 1, axis=0), axis=1).mean())
        assert mean_side(poly) == pytest.approx(ref, rel=1e-12)
    H = np.eye(3) + rng.normal(0, 0.2, (3, 3))
    H[2] = rng.normal(0, 1e-3, 3)
    H[2, 2] = 1.0
    pts = rng.uniform(0, 1000, (9, 2))
    ref = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), H).reshape(-1, 2)
    np.testing.assert_allclose(apply_homography(H, pts), ref, rtol=1e-10, atol=1e-8)
