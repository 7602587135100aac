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
    ("image_width: 640\n", "no camera_matrix, Camera_Matrix or Kalibr cam0 entry"),
    ("image_width: 640\ncamera_matrix: [500,0,320,0,500,240,0,0,1]\n",
     r"c.yaml \(ROS camera_info\): missing image_height"),
    ("image_width: nan\nimage_height: 480\ncamera_matrix: [500,0,320,0,500,240,0,0,1]\n",
     "image_width must be a positive whole"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: [.inf,0,320,0,500,240,0,0,1]\n", "NaN or inf"),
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


K_REF = np.array([[812.5, 0.0, 640.25], [0.0, 810.75, 359.5], [0.0, 0.0, 1.0]])
D_REF = np.array([-0.21, 0.05, 0.001, -0.0005, 0.0])


def _write_opencv(path, matrix_key, dist_key, width_key="image_width", height_key="image_height"):
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write(width_key, 1280)
    fs.write(height_key, 720)
    fs.write(matrix_key, K_REF)
    fs.write(dist_key, D_REF.reshape(5, 1))
    fs.release()


@pytest.mark.parametrize("name, keys", [
    ("cam.xml", ("camera_matrix", "distortion_coefficients")),
    ("cam.xml", ("Camera_Matrix", "Distortion_Coefficients", "image_Width", "image_Height")),  # the tutorial's
    ("cam.yml", ("Camera_Matrix", "Distortion_Coefficients")),
    ("cam.yml", ("camera_matrix", "distortion_coefficients")),
])
def test_opencv_filestorage_xml_and_yaml_in_both_namings(tmp_path, name, keys):
    _write_opencv(tmp_path / name, *keys)  # written by OpenCV itself
    cam = Camera.load(tmp_path / name)
    np.testing.assert_allclose(cam.K, K_REF)
    np.testing.assert_allclose(cam.dist, D_REF)
    assert (cam.width, cam.height) == (1280, 720)


def test_kalibr_camchain(tmp_path):
    p = tmp_path / "camchain.yaml"
    p.write_text("""cam0:
  camera_model: pinhole
  intrinsics: [812.5, 810.75, 640.25, 359.5]
  distortion_model: radtan
  distortion_coeffs: [-0.21, 0.05, 0.001, -0.0005]
  resolution: [1280, 720]
  rostopic: /cam0/image_raw
cam1:
  camera_model: pinhole
  intrinsics: [300.0, 300.0, 320.0, 240.0]
  distortion_model: equidistant
  distortion_coeffs: [0.1, 0.01, 0.0, 0.0]
  resolution: [640, 480]
""")
    cam = Camera.load(p)
    np.testing.assert_allclose(cam.K, K_REF)
    np.testing.assert_allclose(cam.dist, D_REF[:4])
    fish = Camera.load(p, camera_name="cam1")
    assert fish.distortion_model == "equidistant" and fish.width == 640
    with pytest.raises(CameraError, match=r"Kalibr camchain\): no camera 'cam7'; it has cam0, cam1"):
        Camera.load(p, camera_name="cam7")


def test_nan_in_opencv_file_is_refused_naming_the_format(tmp_path):
    import cv2

    fs = cv2.FileStorage(str(tmp_path / "c.xml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", np.array([[np.inf, 0, 1], [0, 800, 1], [0, 0, 1.0]]))
    fs.release()
    with pytest.raises(CameraError, match=r"c.xml \(OpenCV FileStorage XML\): camera_matrix has NaN or inf"):
        Camera.load(tmp_path / "c.xml")
