"""Pure geometry: rotations (``so3``), frame conversions (``frames``), the camera model
(``camera``), quads and homographies (``quad``), and the neurodynamic PnP (``pnp``)."""

from .camera import R_BC_DOWNWARD, Camera, CameraError, Mount
from .pnp import PnPConfig, PnPResult, camera_position_in_pad, solve_pnp

__all__ = ["R_BC_DOWNWARD", "Camera", "CameraError", "Mount", "PnPConfig", "PnPResult", "camera_position_in_pad",
           "solve_pnp"]
