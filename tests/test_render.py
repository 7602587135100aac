"""The one renderer: ground truth agrees with libapriltag at every distance; masks; distortion."""

import numpy as np
import pytest

from nestedtag.apriltag import AprilTagDetector
from nestedtag.geometry.camera import Camera
from nestedtag.scene.backgrounds import water_background
from nestedtag.scene.render import render_pad
from nestedtag.scene.views import look_at


def _errors(spec, r):
    with AprilTagDetector() as det:
        found = {d.id: d for d in det.detect(r.image)}
    return {L.tag_id: float(np.abs(found[L.tag_id].corners - L.corners).max())
            for L in r.layers if L.tag_id in found}


@pytest.mark.parametrize("h, layer", [(0.3, 2), (0.6, 1), (2.0, 0), (30.0, 0)])
def test_truth_matches_libapriltag_across_range(spec, h, layer):
    """3.2 cm at 0.3 m and 80 cm at 30 m: decoded where the truth says, within 0.5 px."""
    cam = Camera.default()
    R, t = look_at((0.05 * h, 0.03 * h, h), (0, 0, 0))
    r = render_pad(spec, cam, R, t, 0.45)
    err = _errors(spec, r)
    assert spec.layers[layer].tag_id in err
    assert max(err.values()) < 0.5, err


def test_in_view_flags(spec):
    cam = Camera.default()
    R, t = look_at((0, 0, 0.3), (0, 0, 0))
    r = render_pad(spec, cam, R, t)
    assert [L.in_view for L in r.layers] == [False, True, True]


def test_plane_behind_camera_is_masked(spec):
    cam = Camera.default()
    # camera just above the pad looking at the horizon: the upper image must be background
    R, t = look_at((0, -0.5, 0.2), (0, 5, 0.15))
    r = render_pad(spec, cam, R, t, 0.5)
    assert abs(float(r.image[:200].mean()) - 0.5 * 255) < 2


def test_distortion_is_rendered(spec):
    cam = Camera.from_intrinsics(900, 900, 640, 360, 1280, 720, dist=np.array([-0.3, 0.1, 0, 0, 0]))
    R, t = look_at((0.8, 0.5, 2.5), (0.6, 0.3, 0))  # off-centre, where distortion bends lines
    r = render_pad(spec, cam, R, t, 0.45)
    err = _errors(spec, r)
    assert err and max(err.values()) < 0.7, err


def test_deterministic(spec):
    cam = Camera.default()
    R, t = look_at((0.5, 0.2, 4.0), (0, 0, 0))
    a = render_pad(spec, cam, R, t, water_background(720, 1280, np.random.default_rng(3))).image
    b = render_pad(spec, cam, R, t, water_background(720, 1280, np.random.default_rng(3))).image
    assert np.array_equal(a, b)


def test_background_size_checked(spec):
    with pytest.raises(ValueError, match="background must be 720x1280"):
        render_pad(spec, Camera.default(), np.eye(3), np.array([0, 0, 3.0]), np.zeros((10, 10)))


@pytest.mark.parametrize("h", [0.6, 0.9])
def test_an_occluder_is_sized_by_the_largest_tag_in_view(spec, h, seed):
    """The severe bench's occluder is up to a third of the outer tag's width: of the outermost
    tag in view. Close up the pad's outer tag runs out of the frame; sized by it, a bar across
    the centre covered every cell of the layers in view (no one could see the pad)."""
    from nestedtag.detect.cells import _sample
    from nestedtag.scene.degrade import adverse

    cam = Camera.default()
    r = render_pad(spec, cam, *look_at((0.02, 0.01, h), (0, 0, 0)), 0.5)
    assert not r.layers[0].in_view and r.layers[1].in_view
    rng = np.random.default_rng(seed)
    covered = []
    for _ in range(40):
        mask = adverse(np.zeros((cam.height, cam.width), np.float32), "occlusion", r.layers, rng) != 0
        cells, _ = _sample(mask.astype(np.float32), r.layers[1].corners, spec.layers[1])
        covered.append(float((cells > 0.5).mean()))
    # a bar a third of the printed tag wide, blurred or not, at any angle: well under all of it
    assert max(covered) < 0.75, max(covered)
    assert max(covered) > 0.1  # the bars do land on the tag


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_motion_blurred_frame_shows_the_scene_where_it_was(seed):
    """cv2.filter2D anchors a kernel at its middle cell: the line kernel must be centred there,
    or every blurred frame moves (even lengths moved it 0.5-0.9 px)."""
    import cv2

    from nestedtag.scene.degrade import motion_blur_kernel

    rng = np.random.default_rng(seed)
    for n in list(range(3, 9)) + [int(rng.integers(15, 46)) for _ in range(4)]:
        angle = rng.uniform(0, 180)
        img = np.zeros((101, 101), np.float32)
        img[50, 50] = 1.0
        out = cv2.filter2D(img, -1, motion_blur_kernel(n, angle))
        ys, xs = np.mgrid[:101, :101]
        centre = np.array([(out * xs).sum(), (out * ys).sum()]) / out.sum()
        assert np.abs(centre - 50).max() < 0.02, (n, angle, centre)
        # and it is a line of length n at that angle: its spread along the line is a box's
        d = np.array([np.cos(np.radians(angle)), -np.sin(np.radians(angle))])
        along = (xs - 50) * d[0] + (ys - 50) * d[1]
        spread = np.sqrt((out * along**2).sum() / out.sum())
        assert abs(spread - n / np.sqrt(12)) < 0.15 * n / np.sqrt(12) + 0.3, (n, angle, spread)
