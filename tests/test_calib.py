"""Calibration: render board views with a known camera, calibrate, recover it."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from nestedtag.calib.board import BoardError, BoardSpec, board_cells, write_board_pdf
from nestedtag.calib.calibrate import CalibrationConfig, CalibrationError, calibrate_source, calibrate_views, detect_board
from nestedtag.cli import main
from nestedtag.geometry.camera import Camera
from nestedtag.scene.render import render_plane
from nestedtag.scene.views import look_at

TRUTH = Camera.from_intrinsics(900, 905, 650, 355, 1280, 720, dist=np.array([-0.28, 0.09, 0.0005, -0.0003, -0.012]))


def _views(board, cam, n, seed=1):
    tex = (0.1 + 0.8 * board_cells(board, 32)).astype(np.float32)
    rng = np.random.default_rng(seed)
    bg = np.full((cam.height, cam.width), 0.5, np.float32)
    imgs = []
    for _ in range(n):
        pos = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.25, 0.25), rng.uniform(0.5, 0.9)])
        tgt = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.25, 0.25), 0])  # the board all over the image
        a = rng.uniform(-0.5, 0.5)
        R, t = look_at(pos, tgt, up_p=(np.sin(a), np.cos(a), 0))
        img = render_plane(tex, (board.width_mm / 1000, board.height_mm / 1000), cam, R, t, bg)
        imgs.append(np.clip(np.round(img * 255), 0, 255).astype(np.uint8))
    return imgs


@pytest.fixture(scope="module")
def charuco_images():
    return _views(BoardSpec("charuco", 9, 6, 40.0), TRUTH, 36)


def test_recovers_intrinsics_and_distortion(charuco_images):
    board = BoardSpec("charuco", 9, 6, 40.0)
    views = [v for v in (detect_board(img, board) for img in charuco_images) if v is not None]
    r = calibrate_views(views, (1280, 720))
    for got, want in zip(np.diag(r.camera.K)[:2].tolist() + r.camera.K[:2, 2].tolist(), [900, 905, 650, 355]):
        assert abs(got - want) / want < 0.005
    # the distortion's effect across the image, out to the frame's corners: the displacement
    # each camera's distortion gives a ray, relative to its own pinhole projection
    xs, ys = np.meshgrid(np.linspace(-0.65, 0.65, 15), np.linspace(-0.38, 0.38, 9))
    rays = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)], axis=1)

    def displacement(cam):
        return cam.project(rays) - (rays @ cam.K.T)[:, :2]

    assert np.abs(displacement(r.camera) - displacement(TRUTH)).max() < 0.2
    assert r.rms_px < 0.2


def test_chessboard_small_images():
    cam = TRUTH.scaled_to(640, 360)
    board = BoardSpec("chessboard", 9, 6, 40.0)
    views = [v for v in (detect_board(img, board) for img in _views(board, cam, 12, seed=3)) if v is not None]
    r = calibrate_views(views, (640, 360))
    assert abs(r.camera.K[0, 0] / cam.K[0, 0] - 1) < 0.01


def test_cli_round_trip(tmp_path, charuco_images, capsys):
    assert main(["calib", "board", "--out", str(tmp_path / "b"), "--squares", "9x6", "--square-mm", "40",
                 "--paper", "a3"]) == 0
    for i, img in enumerate(charuco_images[:16]):
        cv2.imwrite(str(tmp_path / f"v{i:02d}.png"), img)
    out = tmp_path / "cam.yaml"
    assert main(["calibrate", str(tmp_path), "--board", str(tmp_path / "b" / "board.yaml"), "--out", str(out),
                 "--quiet"]) == 0
    cam = Camera.load(out)  # the detector's loader reads it back
    assert abs(cam.K[0, 0] / 900 - 1) < 0.01
    assert "reprojection RMS" in capsys.readouterr().out


def test_too_few_views():
    with pytest.raises(CalibrationError, match="only 3 usable board views .* at least 8"):
        calibrate_views([(np.zeros((10, 2)), np.zeros((10, 3)))] * 3, (640, 480))


@pytest.mark.parametrize("kw, match", [
    ({"type": "dots"}, "board type must be 'charuco' or 'chessboard'"),
    ({"cols": 2}, "at least 3x3 squares"),
    ({"square_mm": 0}, "--square-mm must be > 0"),
    ({"cols": 40, "rows": 30}, "needs 600 markers"),
])
def test_bad_boards(kw, match):
    with pytest.raises(BoardError, match=match):
        BoardSpec(**kw)


def test_board_does_not_fit(tmp_path):
    with pytest.raises(BoardError, match="does not fit on a4"):
        write_board_pdf(BoardSpec("charuco", 9, 6, 60.0), tmp_path / "b.pdf", "a4")


def test_squares_parsing():
    assert BoardSpec.parse_squares("9x6") == (9, 6)
    with pytest.raises(BoardError, match="must look like 9x6"):
        BoardSpec.parse_squares("nine by six")


def test_unreadable_inputs(tmp_path, capsys):
    (tmp_path / "b.yaml").write_text("squares: 9x6\n")
    assert main(["calibrate", str(tmp_path), "--board", str(tmp_path / "b.yaml"), "--out", "x.yaml"]) == 2
    assert "not a board spec" in capsys.readouterr().err
    BoardSpec().save(tmp_path / "ok.yaml")
    assert main(["calibrate", str(tmp_path / "none"), "--board", str(tmp_path / "ok.yaml"), "--out", "x.yaml"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_fisheye_model():
    from nestedtag.calib.calibrate import CalibrationConfig

    cam = Camera.from_intrinsics(600, 600, 640, 360, 1280, 720, dist=np.array([0.05, -0.01, 0.002, -0.0005]),
                                 distortion_model="equidistant")
    board = BoardSpec("charuco", 9, 6, 40.0)
    views = [v for v in (detect_board(img, board) for img in _views(board, cam, 20)) if v is not None]
    r = calibrate_views(views, (1280, 720), CalibrationConfig(fisheye=True))
    assert r.camera.distortion_model == "equidistant"
    assert abs(r.camera.K[0, 0] / 600 - 1) < 0.005 and abs(r.camera.K[1, 2] / 360 - 1) < 0.005


REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata"
OPENCV_DOC = Path("/usr/share/doc/opencv-doc/examples/data")


def _real(folder):
    p = REAL / folder
    if not p.is_dir():
        pytest.skip(f"{p} is absent (the project's real third-party photos live beside the checkout)")
    return p


def test_symmetric_board_calibrates_and_refuses_orientation_uses():
    b = BoardSpec("chessboard", 8, 6)
    assert b.symmetric
    with pytest.raises(BoardError, match="symmetric under a half turn, so its orientation is ambiguous and a board pose"):
        b.require_orientation("a board pose")
    BoardSpec("chessboard", 9, 6).require_orientation("a board pose")  # asymmetric: fine


def test_real_symmetric_8x6_board_calibrates_like_plain_opencv():
    """14 real photos of an 8x6-square board (symmetric): plain OpenCV gives fx 397.3, fy 384.3."""
    r = calibrate_source(str(_real("dreameer_8x6_chessboard")), BoardSpec("chessboard", 8, 6), progress=False)
    assert r.views_seen == 14
    assert r.camera.fx == pytest.approx(397.3, rel=0.01) and r.camera.fy == pytest.approx(384.3, rel=0.01)


def test_real_handheld_fisheye_set_finds_every_view():
    """15 hand-held wide-angle photos (10x7 squares): the sector detector with ACCURACY found 1;
    with the EXHAUSTIVE and classic fall-backs all 15. Plain cv2.fisheye on classic corners: 311.2 / 311.0."""
    r = calibrate_source(str(_real("fisheye_xinningshen")), BoardSpec("chessboard", 10, 7),
                         CalibrationConfig(fisheye=True), progress=False)
    assert r.views_seen == 15 and r.camera.distortion_model == "equidistant"
    assert r.camera.fx == pytest.approx(311.2, rel=0.01) and r.camera.fy == pytest.approx(311.0, rel=0.01)


@pytest.mark.slow
def test_wrong_board_size_is_diagnosed():
    with pytest.raises(CalibrationError, match="these photos look like a 10x7-square board"):
        calibrate_source(str(_real("fisheye_xinningshen")), BoardSpec("chessboard", 9, 7),
                         CalibrationConfig(fisheye=True), progress=False)


def test_opencv_sample_photos_match_opencv_published_intrinsics():
    """OpenCV's own left01..14.jpg (Debian opencv-doc) against its published left_intrinsics.yml
    (which fixed the aspect ratio; we do not): within 1 %, centre within 3 px."""
    if not (OPENCV_DOC / "left_intrinsics.yml").is_file():
        pytest.skip("Debian's opencv-doc is not installed (apt-get install opencv-doc)")
    ref = Camera.load(OPENCV_DOC / "left_intrinsics.yml")
    r = calibrate_source(str(OPENCV_DOC / "left[01]*.jpg"), BoardSpec("chessboard", 10, 7), progress=False)
    assert r.views_seen == 13
    np.testing.assert_allclose([r.camera.fx, r.camera.fy], [ref.fx, ref.fy], rtol=0.01)
    np.testing.assert_allclose(r.camera.K[:2, 2], ref.K[:2, 2], atol=3.0)
