"""Camera files users have, read into a :class:`~nestedtag.geometry.camera.Camera`:

- ROS ``camera_info`` YAML (``camera_calibration``, ours): ``camera_matrix``, ``distortion_model``,
  ``distortion_coefficients``, ``image_width``, ``image_height``, plus our optional ``mount``;
- OpenCV FileStorage, YAML or XML, in both namings in use: ``camera_matrix`` /
  ``distortion_coefficients`` (OpenCV's calibration sample) and ``Camera_Matrix`` /
  ``Distortion_Coefficients`` (the calibration tutorial), image size as ``image_width`` or
  ``image_Width`` (any case);
- Kalibr camchain YAML: ``cam0: {camera_model: pinhole, intrinsics: [fu, fv, pu, pv],
  distortion_model: radtan | equidistant, distortion_coeffs, resolution: [w, h]}``, the first
  camera or the one named with ``camera_name``.

Every value is validated (finite, positive focal lengths and size) by ``Camera`` itself;
errors name the file and the format it was read as.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from nestedtag.io import load_yaml, read_text

__all__ = ["load_camera_file", "FORMATS"]

FORMATS = "ROS camera_info YAML, OpenCV FileStorage YAML/XML, or a Kalibr camchain YAML"
HINT = "calibrate one with `nestedtag calibrate` or omit --camera for the built-in Zenmuse Z3"


def load_camera_file(path: str | os.PathLike, camera_name: str | None = None):
    from .camera import CameraError

    path = Path(path)
    text = read_text(path, CameraError, "camera file", HINT)
    head = text.lstrip()
    if head.startswith("<?xml") or head.startswith("<opencv_storage"):
        return _with_format(path, "OpenCV FileStorage XML", lambda: _opencv(path))
    if head.startswith("%YAML") or "!!opencv-matrix" in text:
        return _with_format(path, "OpenCV FileStorage YAML", lambda: _opencv(path))
    d = load_yaml(path, CameraError, "camera file", HINT, text=text)
    if not isinstance(d, dict):
        raise CameraError(f"{path}: expected a mapping ({FORMATS}), got {type(d).__name__}")
    kalibr = {k: v for k, v in d.items() if isinstance(v, dict) and "intrinsics" in v and "camera_model" in v}
    if kalibr:
        return _with_format(path, "Kalibr camchain", lambda: _kalibr(path, kalibr, camera_name))
    if "camera_matrix" in d:
        return _with_format(path, "ROS camera_info", lambda: _camera_info(path, d))
    raise CameraError(f"{path}: not a camera file this reads ({FORMATS}): no camera_matrix, Camera_Matrix or "
                      "Kalibr cam0 entry")


def _with_format(path: Path, fmt: str, read):
    from .camera import CameraError

    try:
        return read()
    except CameraError as exc:
        msg = str(exc)
        raise CameraError(msg if msg.startswith(str(path)) else f"{path} ({fmt}): {msg}") from None
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise CameraError(f"{path} ({fmt}): malformed field ({exc})") from None


def _matrix(node, rows: int, cols: int) -> np.ndarray:
    from .camera import CameraError

    data = node["data"] if isinstance(node, dict) else node
    a = np.asarray(data, float)
    if a.size != rows * cols:
        raise CameraError(f"expected a {rows}x{cols} matrix, got {a.size} values")
    return a.reshape(rows, cols)


def _size(value, name: str) -> int:
    from .camera import CameraError

    v = float(value)
    if not np.isfinite(v) or v <= 0 or v != int(v):
        raise CameraError(f"{name} must be a positive whole number of pixels, got {value!r}")
    return int(v)


def _camera_info(path: Path, d: dict):
    from dataclasses import replace

    from .camera import Camera, CameraError, Mount

    missing = [k for k in ("image_width", "image_height") if k not in d]
    if missing:
        raise CameraError(f"missing {', '.join(missing)}")
    dist = np.asarray(d["distortion_coefficients"]["data"], float) if "distortion_coefficients" in d \
        else np.zeros(5)
    cam = Camera(_matrix(d["camera_matrix"], 3, 3), _size(d["image_width"], "image_width"),
                 _size(d["image_height"], "image_height"), dist, d.get("distortion_model", "plumb_bob"),
                 str(d.get("camera_name", path.stem)))
    if "mount" in d:
        m = d["mount"]
        if not isinstance(m, dict) or "R_bc" not in m or "t_bc_m" not in m:
            raise CameraError("malformed mount: need R_bc (3x3) and t_bc_m (3 values)")
        cam = replace(cam, mount=Mount(_matrix(m["R_bc"], 3, 3), np.asarray(m["t_bc_m"], float)))
    return cam


def _opencv(path: Path):
    import cv2

    from .camera import Camera, CameraError

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise CameraError("OpenCV can't parse it")
        keys = {k.lower(): k for k in fs.root().keys()}

        def node(*names):
            for n in names:
                if n.lower() in keys:
                    return fs.getNode(keys[n.lower()])
            return None

        kn = node("camera_matrix")
        K = None if kn is None else kn.mat()
        if K is None:
            raise CameraError("no camera_matrix or Camera_Matrix matrix")
        dn = node("distortion_coefficients")
        D = None if dn is None else dn.mat()
        wn, hn = node("image_width"), node("image_height")
        if wn is None or hn is None:
            raise CameraError("image_width and image_height are required (the size the camera was calibrated at)")
        fisheye = node("fisheye_model", "fisheye")
        dist = np.zeros(5) if D is None else D.reshape(-1)
        model = "equidistant" if fisheye is not None and fisheye.real() and dist.size == 4 else "plumb_bob"
        return Camera(K, _size(wn.real(), "image_width"), _size(hn.real(), "image_height"), dist, model,
                      name=path.stem)
    finally:
        fs.release()


def _kalibr(path: Path, cams: dict, camera_name: str | None):
    from .camera import Camera, CameraError

    if camera_name is None:
        name = sorted(cams)[0]
    elif camera_name in cams:
        name = camera_name
    else:
        raise CameraError(f"no camera {camera_name!r}; it has {', '.join(sorted(cams))}")
    c = cams[name]
    if c.get("camera_model") != "pinhole":
        raise CameraError(f"{name}: camera_model {c.get('camera_model')!r} is not supported (pinhole only)")
    fu, fv, pu, pv = (float(v) for v in c["intrinsics"])
    model = {"radtan": "plumb_bob", "equidistant": "equidistant", "none": "plumb_bob"}.get(c.get("distortion_model"))
    if model is None:
        raise CameraError(f"{name}: distortion_model {c.get('distortion_model')!r} is not supported "
                          "(radtan or equidistant)")
    dist = np.asarray(c.get("distortion_coeffs", [0, 0, 0, 0]), float)
    w, h = c["resolution"]
    return Camera.from_intrinsics(fu, fv, pu, pv, _size(w, "resolution[0]"), _size(h, "resolution[1]"),
                                  dist=dist, distortion_model=model, name=name)
