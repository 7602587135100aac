"""The layer's printed code aligned to the frame (detect/align.py): seeded renders with known corners."""

import numpy as np
import pytest

from nestedtag import Camera
from nestedtag.detect.align import align_to_code
from nestedtag.detect.refine import refine_corners
from nestedtag.scene.backgrounds import water_background
from nestedtag.scene.render import render_pad
from nestedtag.scene.views import random_view


@pytest.fixture(scope="module")
def cam():
    return Camera.default()


def _faint_view(spec, cam, rng, height_m):
    """A 4 %-contrast render with sensor noise (sigma 5), as the severe bench's low-contrast class."""
    R, t = random_view(rng, height_m, rng.uniform(0, 30), cam)
    r = render_pad(spec, cam, R, t, water_background(cam.height, cam.width, rng))
    img = (r.image / 255.0 - 0.5) * (0.04 * 255) + 120 + rng.normal(0, 5, r.image.shape)
    return np.clip(img, 0, 255).astype(np.uint8), r


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_faint_noisy_tag_aligns_from_corners_most_of_a_cell_off(spec, cam, seed):
    """A 50-80 px outer tag at 4 % contrast in noise, its corners 4-7 px off (most of a cell):
    the code's alignment lands within 0.5 px, where the edge refinement from the same corners
    does not (seeds 1-8: aligned 0.13-0.27 px, correlation 0.94-0.95; refined 6.5-6.9 px)."""
    rng = np.random.default_rng(seed)
    img, r = _faint_view(spec, cam, rng, rng.uniform(6.0, 9.0))
    truth = r.layers[0].corners
    start = truth + rng.uniform(4, 7, (4, 2)) * rng.choice([-1, 1], (4, 2))
    found = align_to_code(img, start, spec, 0)
    assert found is not None
    corners, cc = found
    assert cc > 0.8, cc
    assert np.abs(corners - truth).max() < 0.5, np.abs(corners - truth).max()
    assert np.abs(refine_corners(img, start) - truth).max() > 1.0


def test_pixels_left_out_do_not_pull_the_alignment(spec, cam):
    """A saturated blob over part of a faint tag, left out by the mask: within 0.7 px of the
    truth (seeds 4-11: 0.33-0.56 px); with the blob's pixels in, the fit fails (those seeds: all)."""
    rng = np.random.default_rng(4)
    img, r = _faint_view(spec, cam, rng, 5.0)
    truth = r.layers[0].corners
    c = truth.mean(axis=0) + 0.3 * (truth[0] - truth.mean(axis=0))
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    blob = (xx - c[0]) ** 2 + (yy - c[1]) ** 2 < (0.3 * np.linalg.norm(truth[0] - truth[1])) ** 2
    img[blob] = 255
    start = truth + rng.uniform(-5, 5, (4, 2))
    mask = (~blob).astype(np.uint8)
    corners, _ = align_to_code(img, start, spec, 0, mask)
    assert np.abs(corners - truth).max() < 0.7
    unmasked = align_to_code(img, start, spec, 0)
    assert unmasked is None or np.abs(unmasked[0] - truth).max() > 1.0


def test_no_alignment_on_water(spec, cam):
    """Started on background, the alignment fails, leaves, or correlates weakly: never a tag."""
    rng = np.random.default_rng(5)
    img = (water_background(cam.height, cam.width, rng) * 255).astype(np.uint8)
    for _ in range(5):
        c = rng.uniform([200, 200], [1000, 500])
        s = rng.uniform(30, 120)
        start = c + s / 2 * np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]], float)
        found = align_to_code(img, start, spec, 0)
        assert found is None or found[1] < 0.5, found


def test_no_bias_on_clean_renders(spec, cam):
    """On clean renders, started 2 px off, the aligned corners sit on the truth with no inward
    pull: ECC's own smoothing blurred the template (drawn at another scale) by another width and
    reflected its edge, which pulled the corners 0.15-0.25 px inwards, 0.24 % of range at 0.9 m
    (measured: mean radial offset under 0.03 px, every corner within 0.11 px, at 34-326 px)."""
    from nestedtag.scene.views import look_at

    rng = np.random.default_rng(3)
    radial, worst = [], 0.0
    for pos in ((0.2, 0.1, 1.5), (0.0, 0.0, 2.0), (0.5, 0.3, 2.5), (0.0, 0.0, 3.0), (0.3, 0.1, 6.0)):
        r = render_pad(spec, cam, *look_at(pos, (0, 0, 0)), 0.5)
        for k in (0, 1):
            truth = r.layers[k].corners
            if np.linalg.norm(truth[0] - truth[1]) < 30:
                continue
            corners, cc = align_to_code(r.image, truth + rng.uniform(-2, 2, (4, 2)), spec, k)
            e, m = corners - truth, truth.mean(axis=0)
            radial += [float(e[i] @ (truth[i] - m) / np.linalg.norm(truth[i] - m)) for i in range(4)]
            worst = max(worst, float(np.abs(e).max()))
    assert len(radial) >= 32 and abs(np.mean(radial)) < 0.05 and worst < 0.2, (np.mean(radial), worst)


def test_a_tag_cut_by_the_frame_is_not_aligned(spec, cam):
    """The outer tag at 0.9 m runs out of the 720 px frame: what is left of it placed it 1.3 px
    off, where the edges do better, so the alignment declines."""
    from nestedtag.scene.views import look_at

    r = render_pad(spec, cam, *look_at((0.05, 0.02, 0.9), (0, 0, 0)), 0.5)
    assert align_to_code(r.image, r.layers[0].corners, spec, 0) is None
    assert align_to_code(r.image, r.layers[1].corners, spec, 1) is not None


def _smeared_view(spec, cam, seed):
    """A 90-190 px outer tag at 2.5-5 m smeared by a 20-40 px straight motion blur at any angle
    (the severe bench's range), sensor noise sigma 2.5; the view depends on the seed alone, so
    pads of other ids come out alike."""
    import cv2

    from nestedtag.scene.degrade import motion_blur_kernel

    rng = np.random.default_rng(seed)
    R, t = random_view(rng, rng.uniform(2.5, 5.0), rng.uniform(0, 30), cam)
    r = render_pad(spec, cam, R, t, water_background(cam.height, cam.width, np.random.default_rng(seed + 1000)))
    blur = (int(rng.integers(20, 41)), float(rng.uniform(0, 180)))
    img = cv2.filter2D(r.image.astype(np.float32), -1, motion_blur_kernel(*blur)) + rng.normal(0, 2.5, r.image.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8), r, blur, rng


def test_a_smeared_tag_aligns_to_its_code_smeared_alike(spec, cam):
    """Started 10 % of the side off, the code smeared by the frame's blur lands on the smeared
    tag closer than the sharp code does (seeds 1-8: 0.1-0.5 % of the side, mean 0.18 %, against
    0.1-2.4 %, mean 0.71 %); a smear at the wrong angle would fit worse than none."""
    smeared, sharp = [], []
    for seed in range(1, 9):
        img, r, blur, rng = _smeared_view(spec, cam, seed)
        truth = r.layers[0].corners
        w = np.linalg.norm(truth[0] - truth[1])
        start = truth + rng.uniform(-0.1 * w, 0.1 * w, (4, 2))
        for out, b in ((smeared, blur), (sharp, None)):
            found = align_to_code(img, start, spec, 0, blur=b)
            assert found is not None
            out.append(np.abs(found[0] - truth).max() / w)
    assert max(smeared) < 0.01 and np.mean(smeared) < 0.5 * np.mean(sharp), (smeared, sharp)


def test_the_code_margin_names_the_pad_under_motion_blur(spec, cam):
    """At the true corners of a smeared pad the layer's own code, smeared alike, explains the
    frame better than every other code of the family in every turn (seeds 1-12: by 0.15-0.21);
    the same view of a pad whose outer tag has another id puts our code far behind the best one
    (its own: -0.42 to -0.32)."""
    from nestedtag.detect.align import code_margin
    from nestedtag.pad import PadSpec

    other = PadSpec.nested(ids=(5, 1, 2))
    for seed in range(1, 5):
        img, r, blur, _ = _smeared_view(spec, cam, seed)
        assert code_margin(img, r.layers[0].corners, spec, 0, blur) > 0.1
        img, r, blur, _ = _smeared_view(other, cam, seed)
        assert code_margin(img, r.layers[0].corners, spec, 0, blur) < -0.2


def test_a_bar_and_a_glare_blob_left_out_of_the_alignment_place_the_tag(spec, cam):
    """reject_outliers: a glare blob and a bar across a 50-95 px outer tag (the severe bench's own
    adverse effects), the corners 2.5-4 px off and the clipped pixels masked as the detector
    masks them. A fit over every other pixel settles where it explains the bar and the glare's
    halo best; fitted again without the pixels it leaves unexplained, it lands within 1 px and
    correlates at least 0.8 on most seeds (seeds 1-20 when written: 14 against 4)."""
    from nestedtag.bench.severe import adverse
    from nestedtag.detect.pipeline import _shown

    good = {False: 0, True: 0}
    for seed in range(1, 21):
        rng = np.random.default_rng(seed)
        R, t = random_view(rng, rng.uniform(5, 9), rng.uniform(0, 30), cam)
        r = render_pad(spec, cam, R, t, water_background(cam.height, cam.width, rng))
        img = r.image.astype(np.float32)
        for kind in ("glare", "occlusion"):
            img = adverse(img, kind, r.layers, rng)
        img = np.clip(np.round(img + rng.normal(0, 2.5, img.shape)), 0, 255).astype(np.uint8)
        truth = r.layers[0].corners
        start = truth + rng.uniform(2.5, 4, (4, 2)) * rng.choice([-1, 1], (4, 2))
        for robust in good:
            found = align_to_code(img, start, spec, 0, _shown(img, None), reject_outliers=robust)
            good[robust] += found is not None and found[1] >= 0.8 and np.abs(found[0] - truth).max() < 1.0
    assert good[True] >= 12 and good[False] <= 6, good
