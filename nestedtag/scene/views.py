"""Camera views of the pad: a camera placed and aimed in the pad frame, and seeded random views.

Pose convention as everywhere: ``R_cp, t_cp`` map pad points into the camera frame.
"""

from __future__ import annotations

import numpy as np

from nestedtag.geometry.camera import Camera

__all__ = ["look_at", "random_view"]


def look_at(camera_pos_p: np.ndarray, target_p=(0.0, 0.0, 0.0), up_p=(0.0, 1.0, 0.0)):
    """Pose (R_cp, t_cp) of a camera at ``camera_pos_p`` (pad frame) looking at ``target_p``.

    The image's up direction is as close to ``up_p`` as the view allows.
    """
    c = np.asarray(camera_pos_p, float)
    z = np.asarray(target_p, float) - c
    z /= np.linalg.norm(z)
    up = np.asarray(up_p, float)
    x = np.cross(z, up)  # image y (down) ~ -up, so image x = y cross z = z cross up
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_cp = np.stack([x, y, z])  # rows: camera axes in the pad frame
    return R_cp, -R_cp @ c


def random_view(rng: np.random.Generator, height_m: float, tilt_deg: float, camera: Camera):
    """A camera ``height_m`` above the pad, optical axis tilted ``tilt_deg`` from vertical,
    aimed so the pad centre falls somewhere in the inner half of the frame."""
    az = rng.uniform(0, 2 * np.pi)
    horiz = height_m * np.tan(np.radians(tilt_deg))
    pos = np.array([horiz * np.cos(az), horiz * np.sin(az), height_m])
    # aim point offset: up to a quarter of the field of view around the pad centre
    half_fov = np.arctan(camera.width / 2 / camera.fx)
    dist = np.linalg.norm(pos)
    aim = rng.uniform(-0.25, 0.25, 2) * np.tan(half_fov) * dist
    yaw = rng.uniform(0, 2 * np.pi)
    return look_at(pos, (aim[0], aim[1], 0.0), up_p=(np.cos(yaw), np.sin(yaw), 0.0))
