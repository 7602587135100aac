"""Camera model: file formats, defaults, rescaling, projection; frames pinned."""

import warnings

import cv2
import numpy as np
import pytest

from nestedtag.geometry.camera import R_BC_DOWNWARD, Camera, CameraError, Mount
from nestedtag.scene.views import look_at


def test_default_is_the_papers_zenmuse_z3():
    c = Camera.default()
    assert (c.width, c.height) == (1280, 720)
    np.testing.assert_allclose([c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]],
                               [1048.9125, 1045.4800, 662.2501, 370.6075])
    assert not c.has_distortion


def test_ros_round_trip_with_distortion_and_mount(tmp_path):
    c = Camera.from_intrinsics(800, 810, 320, 240, 640, 480, dist=np.array([-0.2, 0.05, 1e-3, -1e-3, 0.01]),
                               mount=Mount(np.eye(3), np.array([0.1, 0, 0.05])))
    c.save(tmp_path / "cam.yaml")
    d = Camera.load(tmp_path / "cam.yaml")
    np.testing.assert_allclose(d.K, c.K)
    np.testing.assert_allclose(d.dist, c.dist)
    np.testing.assert_allclose(d.mount.t_bc_m, [0.1, 0, 0.05])


def test_opencv_filestorage(tmp_path):
    p = str(tmp_path / "cv.yaml")
    fs = cv2.FileStorage(p, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[0.1, 0, 0, 0, 0.0]]))
    fs.release()
    c = Camera.load(p)
    assert c.width == 640 and c.K[0, 0] == 500 and c.dist[0] == 0.1


def test_rescale_keeps_rays(rng):
    c = Camera.default()
    s = c.scaled_to(640, 360)
    X = np.array([[0.3, -0.2, 4.0]])
    # the same ray lands on the same spot in normalised image coordinates
    np.testing.assert_allclose((s.project(X) + 0.5) / [640, 360], (c.project(X) + 0.5) / [1280, 720], atol=2e-5)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        c.scaled_to(640, 480)
    assert "another aspect ratio" in str(w[0].message)


def test_undistort_inverts_project(rng):
    c = Camera.from_intrinsics(900, 900, 640, 360, 1280, 720, dist=np.array([-0.25, 0.08, 0.001, -0.0005, -0.01]))
    X = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-0.6, 0.6, 50), np.full(50, 3.0)])
    ideal = (X[:, :2] / X[:, 2:]) * 900 + [640, 360]
    np.testing.assert_allclose(c.undistort_pixels(c.project(X)), ideal, atol=1e-4)


def test_frames_pinned():
    """Pad x right, y up, z toward the camera; camera OpenCV x right, y down; body FRD."""
    c = Camera.default()
    R, t = look_at((0, 0, 5.0), (0, 0, 0), up_p=(0, 1, 0))  # above the pad, image up = pad +y
    centre = c.project((np.zeros(3) @ R.T + t)[None])[0]
    right = c.project((np.array([0.2, 0, 0]) @ R.T + t)[None])[0]
    up = c.project((np.array([0, 0.2, 0]) @ R.T + t)[None])[0]
    assert right[0] > centre[0] + 10 and abs(right[1] - centre[1]) < 1e-6
    assert up[1] < centre[1] - 10  # pad +y is image up
    assert (R @ np.array([0, 0, 1.0]))[2] < 0  # the pad's +z points back at the camera
    # downward mount: image right = body right, image down = body backward, optical axis = body down
    np.testing.assert_allclose(R_BC_DOWNWARD @ [1, 0, 0], [0, 1, 0])
    np.testing.assert_allclose(R_BC_DOWNWARD @ [0, 1, 0], [-1, 0, 0])
    np.testing.assert_allclose(R_BC_DOWNWARD @ [0, 0, 1], [0, 0, 1])


@pytest.mark.parametrize("text, match", [
    ("image_width: 640\n", "missing image_height, camera_matrix"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n",
     "expected a 3x3 matrix, got 2 values"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [0,0,0,0,0,0,0,0,1]}\n",
     "fx, fy > 0"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: {data: [500,0,320,0,500,240,0,0,1]}\n"
     "distortion_model: weird\n", "distortion_model 'weird' is not supported"),
    (": : :", "not valid YAML"),
])
def test_bad_camera_files(tmp_path, text, match):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(CameraError, match=match):
        Camera.load(p)


def test_missing_camera_file(tmp_path):
    with pytest.raises(CameraError, match="can't read camera file .* `nestedtag calibrate`"):
        Camera.load(tmp_path / "none.yaml")
