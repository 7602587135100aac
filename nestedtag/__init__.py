"""nestedtag: land a multirotor on a moving boat with a printed nested AprilTag pad.

The flight side (this package, without ``nestedtag.datasets`` and
``nestedtag.training``) needs only numpy, OpenCV and PyYAML; torch is never
imported here.
"""

from __future__ import annotations

__version__ = "0.1.0"

from nestedtag.geometry.camera import Camera, CameraError, Mount

from .detect import Detector, DetectorConfig, FrameResult, Pose
from .errors import ConfigError, NestedtagError, SourceError
from .pad import Layer, PadSpec, PadSpecError

__all__ = [
    "Camera",
    "CameraError",
    "ConfigError",
    "Detector",
    "DetectorConfig",
    "FrameResult",
    "Mount",
    "Pose",
    "Layer",
    "NestedtagError",
    "PadSpec",
    "PadSpecError",
    "SourceError",
    "__version__",
]
