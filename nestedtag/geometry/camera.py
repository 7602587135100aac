"""Camera model: intrinsics K (28), distortion, image size, and the camera-to-body mount.

Files: ROS ``camera_info`` YAML, OpenCV FileStorage YAML/XML and Kalibr camchains are read
(:mod:`.camera_files`); ROS ``camera_info`` is written.

Frames: camera C is OpenCV's (x right, y down, z along the optical axis). Body
B is FRD. The default mount looks straight down with the image top toward the
nose: x_c = right = +y_b, y_c = image down = backward = -x_b, z_c = down = +z_b.
"""

from __future__ import annotations

import functools
import os
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from nestedtag.errors import ConfigError
from nestedtag.io import DATA_DIR, atomic_write_text

__all__ = ["Camera", "CameraError", "Mount", "R_BC_DOWNWARD"]

R_BC_DOWNWARD = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Rotation camera -> body (x_b = R_bc x_c) of a camera looking straight down, image top forward."""


class CameraError(ConfigError):
    """A camera file or camera parameter that can't be used."""


@dataclass(frozen=True, eq=False)
class Mount:
    """Where the camera sits on the drone: x_b = R_bc x_c + t_bc_m."""

    R_bc: np.ndarray = field(default_factory=lambda: R_BC_DOWNWARD.copy())
    t_bc_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        R = np.asarray(self.R_bc, float)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) \
                or np.linalg.det(R) < 0:
            raise CameraError(f"mount R_bc must be a 3x3 rotation matrix, got {R.tolist()}")
        t = np.asarray(self.t_bc_m, float).reshape(-1)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise CameraError(f"mount t_bc_m must be 3 finite values (metres, FRD), got {t.tolist()}")
        object.__setattr__(self, "R_bc", R)
        object.__setattr__(self, "t_bc_m", t)


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera with OpenCV distortion.

    K : (3, 3) intrinsics, eq. (28). dist : (n,) OpenCV coefficients
    (k1, k2, p1, p2[, k3...]) for ``plumb_bob``/``rational_polynomial``,
    (k1..k4) for ``equidistant`` (fisheye). width, height : pixels.
    """

    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"
    name: str = "camera"
    mount: Mount = field(default_factory=Mount)

    def __post_init__(self) -> None:
        K = np.asarray(self.K, float)
        if K.shape != (3, 3):
            raise CameraError(f"camera_matrix must be 3x3, got shape {K.shape}")
        if not np.all(np.isfinite(K)):
            raise CameraError(f"camera_matrix has NaN or inf: {K.tolist()}; the calibration file is damaged")
        if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1 and K[1, 0] == K[2, 0] == K[2, 1] == 0):
            raise CameraError(
                f"camera_matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                f"got {K.tolist()}"
            )
        for name, v in (("width", self.width), ("height", self.height)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v) \
                    or v < 1 or v != int(v):
                raise CameraError(f"image {name} must be a positive whole number of pixels, got {v!r}")
        models = ("plumb_bob", "rational_polynomial", "equidistant")
        if self.distortion_model not in models:
            raise CameraError(
                f"distortion_model {self.distortion_model!r} is not supported; use one of {', '.join(models)}"
            )
        dist = np.asarray(self.dist, float).reshape(-1)
        if not np.all(np.isfinite(dist)):
            raise CameraError(f"distortion coefficients have NaN or inf: {dist.tolist()}")
        if self.distortion_model == "equidistant" and dist.size != 4:
            raise CameraError(f"equidistant (fisheye) distortion needs 4 coefficients, got {dist.size}")
        if self.distortion_model != "equidistant" and dist.size not in (4, 5, 8, 12, 14):
            raise CameraError(f"distortion needs 4, 5, 8, 12 or 14 coefficients, got {dist.size}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # -- construction

    @classmethod
    def default(cls) -> Camera:
        """The paper's DJI Zenmuse Z3 at 1280x720 (section IV-B), no distortion."""
        return cls.load(DATA_DIR / "zenmuse_z3_1280x720.yaml")

    @classmethod
    def from_intrinsics(cls, fx, fy, cx, cy, width, height, **kw) -> Camera:
        return cls(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), width, height, **kw)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @functools.cached_property
    def has_distortion(self) -> bool:  # asked for every quad: computed once
        return bool(np.any(self.dist != 0))

    def scaled_to(self, width: int, height: int) -> Camera:
        """The same camera for frames of another size (K rescaled; distortion is scale-free)."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        if abs(sx - sy) > 0.01:
            warnings.warn(
                f"{self.name}: frames are {width}x{height} but the calibration is "
                f"{self.width}x{self.height} with another aspect ratio; the frames are probably "
                "cropped and the rescaled K is wrong: calibrate at this size",
                stacklevel=2,
            )
        K = self.K.copy()
        # pixel centres at integers: x' = (x + 0.5) * s - 0.5
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 1] *= sy
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return replace(self, K=K, width=width, height=height)

    # -- geometry

    def project(self, points_c: np.ndarray) -> np.ndarray:
        """(N, 3) points in the camera frame -> (N, 2) pixels, eq. (27), with distortion."""
        import cv2

        pts = np.asarray(points_c, float).reshape(-1, 1, 3)
        if self.distortion_model == "equidistant":
            px, _ = cv2.fisheye.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        else:
            px, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        return px.reshape(-1, 2)

    def undistort_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixels -> (N, 2) pixels of the ideal pinhole camera with the same K."""
        import cv2

        px = np.asarray(pixels, float).reshape(-1, 1, 2)
        if not self.has_distortion:
            return px.reshape(-1, 2).copy()
        if self.distortion_model == "equidistant":
            out = cv2.fisheye.undistortPoints(px, self.K, self.dist, P=self.K)
        else:
            out = cv2.undistortPoints(px, self.K, self.dist, P=self.K,
                                      criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
        return out.reshape(-1, 2)

    # -- files

    @classmethod
    def load(cls, path: str | os.PathLike, camera_name: str | None = None) -> Camera:
        """Read a ROS ``camera_info`` YAML, an OpenCV FileStorage YAML or XML (either naming), or a
        Kalibr camchain (its first camera, or ``camera_name``): see :mod:`.camera_files`."""
        from .camera_files import load_camera_file

        return load_camera_file(path, camera_name)

    def to_camera_info(self) -> dict:
        P = np.hstack([self.K, np.zeros((3, 1))])
        return {
            "image_width": self.width,
            "image_height": self.height,
            "camera_name": self.name,
            "camera_matrix": {"rows": 3, "cols": 3, "data": self.K.reshape(-1).tolist()},
            "distortion_model": self.distortion_model,
            "distortion_coefficients": {"rows": 1, "cols": int(self.dist.size), "data": self.dist.tolist()},
            "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).reshape(-1).tolist()},
            "projection_matrix": {"rows": 3, "cols": 4, "data": P.reshape(-1).tolist()},
            "mount": {"R_bc": self.mount.R_bc.tolist(), "t_bc_m": self.mount.t_bc_m.tolist()},
        }

    def save(self, path: str | os.PathLike) -> None:
        import yaml

        atomic_write_text(path, yaml.safe_dump(self.to_camera_info(), sort_keys=False))
