"""Calibration: render board views with a known camera, calibrate, recover it."""

import cv2
import numpy as np
import pytest

from nestedtag.calib.board import BoardError, BoardSpec, board_cells, write_board_pdf
from nestedtag.calib.calibrate import CalibrationError, calibrate_views, detect_board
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
    ({"type": "chessboard", "cols": 8, "rows": 6}, "symmetric under a half turn"),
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
