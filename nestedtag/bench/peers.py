"""The peers ``nestedtag bench`` measures against, each a pose from a frame:

- libapriltag as Debian ships it (our binding, its default settings) + ``cv2.solvePnP``
  IPPE_SQUARE on the largest decoded layer: what a careful user builds by hand;
- pyapriltags (the ``[bench]`` extra) + IPPE_SQUARE: what a user installs instead. It forces 2
  corrected bits, so setting it up takes about 10 s and 4.5 GB for tagCustom48h12 (once per run);
  absent, it is skipped with a note.
"""

from __future__ import annotations

import time

import numpy as np

from nestedtag.apriltag import AprilTagDetector, DetectorParams
from nestedtag.geometry.camera import Camera
from nestedtag.geometry.pnp import ippe_square_inputs
from nestedtag.pad import PadSpec

__all__ = ["PeerPose", "LibapriltagPeer", "PyapriltagsPeer", "ippe_pose"]


class PeerPose:
    """(R_cp, t_cp) or None, and the decoder's time in seconds."""

    def __init__(self, R, t, seconds: float, ids: set[int]) -> None:
        self.R_cp, self.t_cp, self.seconds, self.ids = R, t, seconds, ids


def ippe_pose(spec: PadSpec, camera: Camera, corners_by_layer: dict[int, np.ndarray]):
    """IPPE_SQUARE on the largest layer found: (R_cp, t_cp) or (None, None)."""
    import cv2

    if not corners_by_layer:
        return None, None
    k = min(corners_by_layer)
    obj, img = ippe_square_inputs(corners_by_layer[k], spec.layers[k].tag_size_m)
    ok, rv, tv = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    return (cv2.Rodrigues(rv)[0], tv.reshape(3)) if ok else (None, None)


class LibapriltagPeer:
    name = "libapriltag+IPPE"

    def __init__(self, spec: PadSpec, params: DetectorParams = DetectorParams()) -> None:
        self.spec = spec
        self.det = AprilTagDetector(params)

    def __call__(self, image: np.ndarray, camera: Camera) -> PeerPose:
        t0 = time.perf_counter()
        dets = self.det.detect(image)
        dt = time.perf_counter() - t0
        found = {self.spec.layer_index(d.id): d.corners for d in dets if self.spec.layer_index(d.id) is not None}
        return PeerPose(*ippe_pose(self.spec, camera, found), dt, {d.id for d in dets})

    def close(self) -> None:
        self.det.close()


class PyapriltagsPeer:
    name = "pyapriltags+IPPE"

    def __init__(self, spec: PadSpec) -> None:
        from pyapriltags import Detector  # the [bench] extra

        self.spec = spec
        t0 = time.perf_counter()
        self.det = Detector(families="tagCustom48h12", nthreads=1, quad_decimate=2.0)
        self.setup_s = time.perf_counter() - t0

    def __call__(self, image: np.ndarray, camera: Camera) -> PeerPose:
        gray = image if image.ndim == 2 else image[..., 0]
        t0 = time.perf_counter()
        dets = self.det.detect(np.ascontiguousarray(gray))
        dt = time.perf_counter() - t0
        found = {}
        for d in dets:
            k = self.spec.layer_index(d.tag_id)
            if k is not None:
                found[k] = np.asarray(d.corners, float) - 0.5  # libapriltag's pixel centres are at +0.5
        return PeerPose(*ippe_pose(self.spec, camera, found), dt, {d.tag_id for d in dets})

    def close(self) -> None:
        pass

    @staticmethod
    def available() -> bool:
        try:
            import pyapriltags  # noqa: F401
        except ImportError:
            return False
        return True
