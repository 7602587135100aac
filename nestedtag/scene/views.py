"""Camera views of the pad: a camera placed and aimed in the pad frame, and seeded random views.

Pose convention as everywhere: ``R_cp, t_cp`` map pad points into the camera frame.
"""

from __future__ import annotations

import numpy as np

from nestedtag.geometry.camera import Camera

__all__ = ["look_at", "random_view", "adverse_view"]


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


def adverse_view(spec, camera: Camera, rng: np.random.Generator, partial: bool):
    """(R, t): a random view; for ``partial`` one where the outer layer runs out of the frame
    while an inner layer is whole in view (rejection sampling on the projected truth)."""
    from .render import layer_truth

    if not partial:
        return random_view(rng, float(np.exp(rng.uniform(np.log(0.5), np.log(12)))), rng.uniform(0, 30), camera)
    while True:
        h = float(rng.uniform(0.8, 6.0))
        R, t = random_view(rng, h, rng.uniform(0, 30), camera)
        # push the pad towards an edge: a wider aim offset than random_view's
        shift = rng.uniform(-0.45, 0.45, 2) * np.array([camera.width, camera.height]) / camera.fx * t[2]
        t = t + np.array([shift[0], shift[1], 0.0])
        truth = layer_truth(spec, camera, R, t)
        corners = truth[0].corners
        cut = not truth[0].in_view and np.any((corners < 0) | (corners > [camera.width - 1, camera.height - 1]))
        if cut and any(L.in_view and L.width_px > 15 for L in truth[1:]):
            return R, t
