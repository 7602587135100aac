"""Camera calibration from board views: pick sharp, well-spread views, run OpenCV, report.

Writes ROS ``camera_info`` YAML that :meth:`nestedtag.geometry.camera.Camera.load` reads.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nestedtag.errors import ConfigError, check_non_negative
from nestedtag.geometry.camera import Camera

from .board import BoardSpec

__all__ = ["CalibrationConfig", "CalibrationResult", "CalibrationError", "detect_board", "calibrate_views",
           "calibrate_source"]


class CalibrationError(ConfigError):
    """Too few usable views, or views that can't constrain the camera."""


@dataclass(frozen=True)
class CalibrationConfig:
    fisheye: bool = False
    max_views: int = 40
    min_views: int = 8
    min_sharpness: float = 30.0  # variance of the Laplacian over the board; below: blurred, rejected
    grid: int = 6  # coverage is counted on a grid x grid of image cells

    def __post_init__(self) -> None:
        for name in ("max_views", "min_views", "grid"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise CalibrationError(f"CalibrationConfig.{name} must be an integer >= 1, got {v!r}")
        if self.min_views > self.max_views:
            raise CalibrationError(f"CalibrationConfig.min_views ({self.min_views}) exceeds max_views "
                                   f"({self.max_views})")
        check_non_negative("CalibrationConfig", min_sharpness=self.min_sharpness)


@dataclass
class CalibrationResult:
    camera: Camera
    rms_px: float
    per_view_rms_px: list[float]
    coverage: float  # share of image grid cells that saw a corner
    views_used: int
    views_seen: int
    rejected_blurred: int
    warnings: list[str] = field(default_factory=list)


def _sharpness(gray: np.ndarray, corners: np.ndarray) -> float:
    import cv2

    x0, y0 = np.floor(corners.min(axis=0)).astype(int)
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int)
    roi = gray[max(y0, 0):y1 + 1, max(x0, 0):x1 + 1]
    if roi.size < 100:
        return 0.0
    return float(cv2.Laplacian(roi, cv2.CV_64F).var())


def find_chessboard(gray: np.ndarray, inner_corners: tuple[int, int]) -> np.ndarray | None:
    """(N, 2) inner corners in OpenCV's order, or None. Tried in turn, each only when the one before
    finds nothing: the sector-based detector with sub-pixel accuracy, the same exhaustively (a
    hand-held fisheye set: ACCURACY found 1 of 15 views, EXHAUSTIVE 15), and the classic
    detector refined with cornerSubPix."""
    import cv2

    for flags in (cv2.CALIB_CB_ACCURACY, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY):
        ok, corners = cv2.findChessboardCornersSB(gray, inner_corners, flags=flags)
        if ok:
            return corners.reshape(-1, 2).astype(np.float64)
    ok, corners = cv2.findChessboardCorners(gray, inner_corners,
                                            flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3))
    return corners.reshape(-1, 2).astype(np.float64)


def guess_chessboard(gray: np.ndarray, max_squares: int = 16) -> tuple[int, int] | None:
    """The squares (cols, rows) of a chessboard in this view, trying every size up to max_squares;
    None if no size fits. For the error message when the given size finds nothing."""
    import cv2

    found = []
    for c in range(3, max_squares):
        for r in range(3, c + 1):
            ok, _ = cv2.findChessboardCorners(gray, (c, r), flags=cv2.CALIB_CB_FAST_CHECK | cv2.CALIB_CB_ADAPTIVE_THRESH)
            if ok:
                found.append((c * r, c, r))
    if not found:
        return None
    _, c, r = max(found)  # the largest grid that fits is the board; smaller ones fit inside it
    return c + 1, r + 1


def detect_board(gray: np.ndarray, board: BoardSpec):
    """(image points (N, 2), object points (N, 3)) of the board's inner corners, or None."""
    import cv2

    if board.type == "chessboard":
        corners = find_chessboard(gray, board.inner_corners)
        if corners is None:
            return None
        return corners, board.object_points()
    det = cv2.aruco.CharucoDetector(board.charuco_board())
    ch_corners, ch_ids, _, _ = det.detectBoard(gray)
    if ch_ids is None or len(ch_ids) < 6:
        return None
    obj = board.charuco_board().getChessboardCorners()[ch_ids.ravel()]
    # OpenCV's ChArUco frame has y down from the top-left; ours has y up from the centre
    obj = np.column_stack([obj[:, 0] - board.width_mm / 2000, board.height_mm / 2000 - obj[:, 1],
                           np.zeros(len(obj))])
    return ch_corners.reshape(-1, 2).astype(np.float64), obj


def _pick_views(views, size, cfg: CalibrationConfig):
    """Greedy: each next view adds the most not-yet-covered grid cells (then the most corners)."""
    w, h = size
    chosen, covered = [], np.zeros((cfg.grid, cfg.grid), bool)
    cells = []
    for img_pts, _ in views:
        gx = np.clip((img_pts[:, 0] / w * cfg.grid).astype(int), 0, cfg.grid - 1)
        gy = np.clip((img_pts[:, 1] / h * cfg.grid).astype(int), 0, cfg.grid - 1)
        m = np.zeros_like(covered)
        m[gy, gx] = True
        cells.append(m)
    remaining = list(range(len(views)))
    while remaining and len(chosen) < cfg.max_views:
        best = max(remaining, key=lambda i: (int((cells[i] & ~covered).sum()), len(views[i][0])))
        chosen.append(best)
        covered |= cells[best]
        remaining.remove(best)
    return chosen, float(covered.mean())


def calibrate_views(views, image_size, cfg: CalibrationConfig = CalibrationConfig(), name: str = "camera",
                    views_seen: int | None = None, rejected_blurred: int = 0) -> CalibrationResult:
    """views: list of (image points (N, 2), object points (N, 3)); image_size: (w, h)."""
    import cv2

    if len(views) < cfg.min_views:
        raise CalibrationError(
            f"only {len(views)} usable board views (need at least {cfg.min_views}); record more views, "
            "tilted and moved over the whole image, and keep the board sharp"
        )
    chosen, coverage = _pick_views(views, image_size, cfg)
    obj = [views[i][1].astype(np.float32).reshape(-1, 1, 3) for i in chosen]
    img = [views[i][0].astype(np.float32).reshape(-1, 1, 2) for i in chosen]
    w, h = image_size
    if cfg.fisheye:
        K = np.eye(3)
        D = np.zeros(4)
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        rms, K, D, rvecs, tvecs = cv2.fisheye.calibrate(obj, img, (w, h), K, D, flags=flags)
        model = "equidistant"
    else:
        rms, K, D, rvecs, tvecs = cv2.calibrateCamera(obj, img, (w, h), None, None)
        model = "plumb_bob"
    per_view = []
    for o, i, rv, tv in zip(obj, img, rvecs, tvecs):
        if cfg.fisheye:
            p, _ = cv2.fisheye.projectPoints(o, rv, tv, K, D)
        else:
            p, _ = cv2.projectPoints(o, rv, tv, K, D)
        per_view.append(float(np.sqrt(np.mean(np.sum((p.reshape(-1, 2) - i.reshape(-1, 2)) ** 2, axis=1)))))
    cam = Camera(K, w, h, np.asarray(D, float).reshape(-1), model, name)
    warns = []
    if coverage < 0.6:
        warns.append(f"the board covered only {100 * coverage:.0f} % of the image: distortion at the edges is "
                     "extrapolated; add views with the board near the corners")
    if len(chosen) < 15:
        warns.append(f"{len(chosen)} views is few; 20-40 varied views give a trustworthy calibration")
    if rms > 1.0:
        warns.append(f"RMS {rms:.2f} px is high: blurred views, a bent board, or a wrong --square-mm")
    return CalibrationResult(cam, float(rms), per_view, coverage, len(chosen),
                             views_seen if views_seen is not None else len(views), rejected_blurred, warns)


def calibrate_source(source: str, board: BoardSpec, cfg: CalibrationConfig = CalibrationConfig(),
                     max_frames: int | None = None, stride: int | None = None, progress: bool = True,
                     topic: str | None = None):
    """Calibrate from an image folder, a video or a live camera (SOURCE as for `nestedtag detect`)."""
    from nestedtag.apriltag import as_gray_u8
    from nestedtag.sources import open_source

    src = open_source(source, topic=topic)
    views, size, seen, blurred, frames, missed = [], None, 0, 0, 0, []
    step = stride or (1 if not len(src) else max(1, len(src) // 200))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(src) or None, desc="calibration views", unit="frame")
    with src:
        for i, _, frame in src:
            if bar:
                bar.update(1)
            if max_frames is not None and i >= max_frames:
                break
            if i % step:
                continue
            gray = as_gray_u8(frame)
            if size is None:
                size = (gray.shape[1], gray.shape[0])
            elif size != (gray.shape[1], gray.shape[0]):
                raise CalibrationError(f"frame {i} is {gray.shape[1]}x{gray.shape[0]} but earlier frames are "
                                       f"{size[0]}x{size[1]}; calibrate one resolution at a time")
            frames += 1
            found = detect_board(gray, board)
            if found is None:
                if len(missed) < 3:
                    missed.append(gray)  # kept to say what board the photos show, if too few views
                continue
            seen += 1
            if _sharpness(gray, found[0]) < cfg.min_sharpness:
                blurred += 1
                continue
            views.append(found)
    if bar:
        bar.close()
    if size is None:
        raise CalibrationError(f"{source} gave no frames")
    if len(views) < cfg.min_views and missed and board.type == "chessboard":
        guess = next((g for g in map(guess_chessboard, missed) if g is not None), None)
        if guess is not None and guess != (board.cols, board.rows):
            raise CalibrationError(
                f"the {board.cols}x{board.rows}-square board was found in {seen} of {frames} views; these photos "
                f"look like a {guess[0]}x{guess[1]}-square board ({guess[0] - 1}x{guess[1] - 1} inner corners): "
                f"make the board file with `nestedtag calib board --type chessboard --squares {guess[0]}x{guess[1]}`")
    if not views and seen == 0:
        raise CalibrationError(f"the board was not found in any frame of {source}; check --board (squares, "
                               "type) matches the printed board")
    return calibrate_views(views, size, cfg, views_seen=seen, rejected_blurred=blurred)


def format_result(r: CalibrationResult) -> str:
    K = r.camera.K
    lines = [f"{r.views_used} views used of {r.views_seen} with the board ({r.rejected_blurred} rejected as blurred)",
             f"fx {K[0, 0]:.2f}  fy {K[1, 1]:.2f}  cx {K[0, 2]:.2f}  cy {K[1, 2]:.2f}  "
             f"distortion {r.camera.distortion_model} {np.round(r.camera.dist, 5).tolist()}",
             f"reprojection RMS {r.rms_px:.3f} px overall; per view: "
             + ", ".join(f"{v:.2f}" for v in r.per_view_rms_px),
             f"coverage of the image: {100 * r.coverage:.0f} %"]
    lines += [f"warning: {w}" for w in r.warnings]
    return "\n".join(lines)
