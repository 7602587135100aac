"""Scene renderer: the pad (or any planar texture) in a camera image at a 6-DoF pose.

Tests, datasets, the benchmark and the simulator all draw frames with this one
renderer. How it stays anti-aliased from a 3.2 cm layer at 0.3 m to an 80 cm
layer at 30 m:

- the pad texture comes from :func:`nestedtag.pad.texture.pad_image` (exact area
  averages) at a power-of-two resolution picked so one texel is about one
  output sample at the nearest visible point (a mip level, cached);
- the plane is warped at ``supersample`` x the resolution and box-filtered down
  (``cv2.INTER_AREA``), which also handles the moderate minification of the far
  side of a tilted pad;
- coverage is warped alongside, so the pad's outline blends into the background;
- image rows above the plane's horizon are masked (a homography would paint the
  plane behind the camera there);
- lens distortion is applied by resampling the pinhole render through the
  camera's distortion map.

Pose: ``R_cp, t_cp`` map pad points into the camera frame, x_c = R_cp x_p + t_cp.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from nestedtag.geometry.camera import Camera
from nestedtag.geometry.quad import mean_side
from nestedtag.pad import PadSpec
from nestedtag.pad.texture import pad_image

__all__ = ["LayerTruth", "Rendered", "render_pad", "render_plane", "layer_truth", "warm_textures"]

_MAX_TEXELS = 8192
PAPER_BLACK = 0.06  # reflectance of printed black and white, as a camera sees matte paper
PAPER_WHITE = 0.88


@dataclass(frozen=True, eq=False)
class LayerTruth:
    """Ground truth of one layer: detection corners (4, 2) px in libapriltag's order; whether the
    whole tag is in view; the border square's mean side in px."""

    tag_id: int
    corners: np.ndarray
    in_view: bool
    width_px: float


@dataclass(frozen=True, eq=False)
class Rendered:
    image: np.ndarray  # (H, W) uint8
    layers: tuple[LayerTruth, ...]
    R_cp: np.ndarray
    t_cp: np.ndarray


@functools.lru_cache(maxsize=16)
def _pad_texture(spec: PadSpec, npix: int) -> np.ndarray:
    tex = pad_image(spec, npix)
    return (PAPER_BLACK + (PAPER_WHITE - PAPER_BLACK) * tex).astype(np.float32)


def warm_textures(spec: PadSpec) -> None:
    """Build every texture level :func:`render_pad` can ask for now (1.5 s for the finest):
    a real-time user (the SITL camera) must not stall when the camera first comes close."""
    npix = 64
    while npix <= _MAX_TEXELS:
        _pad_texture(spec, npix)
        npix *= 2


@functools.lru_cache(maxsize=4)
def _distortion_map(K_bytes: bytes, dist_bytes: bytes, model: str, width: int, height: int, ss: int):
    """For every (supersampled) distorted output pixel, its pinhole coordinate."""
    import cv2

    K = np.frombuffer(K_bytes).reshape(3, 3)
    dist = np.frombuffer(dist_bytes)
    ys, xs = np.mgrid[0:height * ss, 0:width * ss].astype(np.float64)
    pts = np.stack([(xs + 0.5) / ss - 0.5, (ys + 0.5) / ss - 0.5], axis=-1).reshape(-1, 1, 2)
    if model == "equidistant":
        und = cv2.fisheye.undistortPoints(pts, K, dist, P=K)
    else:
        und = cv2.undistortPoints(pts, K, dist, P=K,
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-6))
    und = und.reshape(height * ss, width * ss, 2)
    mx = ((und[..., 0] + 0.5) * ss - 0.5).astype(np.float32)
    my = ((und[..., 1] + 0.5) * ss - 0.5).astype(np.float32)
    return mx, my


def render_plane(texture: np.ndarray, size_m, camera: Camera, R_cp: np.ndarray, t_cp: np.ndarray,
                 background: np.ndarray, supersample: int = 2) -> np.ndarray:
    """Composite a planar texture (centred in its frame, ``size_m`` wide, or (width, height) m)
    over a background.

    texture : (rows, cols) float32 in [0, 1], row 0 at +y (top as printed).
    background : (H, W) float32 in [0, 1] at the camera's size. Returns (H, W) float32.
    """
    import cv2

    H, W = camera.height, camera.width
    ss = int(supersample)
    w_m, h_m = (size_m, size_m) if np.isscalar(size_m) else size_m
    sx, sy = w_m / texture.shape[1], h_m / texture.shape[0]
    # texel (u, v) -> plane (x, y, 1)
    A = np.array([[sx, 0.0, -w_m / 2 + 0.5 * sx], [0.0, -sy, h_m / 2 - 0.5 * sy], [0.0, 0.0, 1.0]])
    P = camera.K @ np.column_stack([R_cp[:, 0], R_cp[:, 1], t_cp])  # pad plane -> pinhole pixels
    S = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1.0]])  # pixels -> supersampled
    Hm = S @ P @ A
    size = (W * ss, H * ss)
    flags = cv2.INTER_LINEAR
    tex = cv2.warpPerspective(texture, Hm, size, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    alpha = cv2.warpPerspective(np.ones_like(texture), Hm, size, flags=flags,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    mask = _in_front_mask(camera.K, R_cp, t_cp, S, size)
    if mask is not None:
        tex *= mask
        alpha *= mask
    if camera.has_distortion:
        mx, my = _distortion_map(camera.K.tobytes(), camera.dist.tobytes(), camera.distortion_model, W, H, ss)
        tex = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        alpha = cv2.remap(alpha, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if ss > 1:
        tex = cv2.resize(tex, (W, H), interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(alpha, (W, H), interpolation=cv2.INTER_AREA)
    return tex + (1.0 - alpha) * background  # tex is premultiplied by coverage (border 0)


def _in_front_mask(K, R_cp, t_cp, S, size):
    """None if every pixel's ray hits the plane in front of the camera, else a (h, w) float32 mask."""
    n = R_cp[:, 2]  # plane normal in the camera frame
    nt = float(n @ t_cp)
    Kinv = np.linalg.inv(S @ K)
    w, h = size
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float)
    lam_sign = (corners @ Kinv.T @ n) * nt  # ray(p) . n has the sign of the hit distance times n.t
    if np.all(lam_sign > 0):
        return None
    a, b, c = (Kinv.T @ n)
    xs = np.arange(w, dtype=np.float32)
    ys = np.arange(h, dtype=np.float32)
    return ((a * xs[None, :] + b * ys[:, None] + c) * nt > 0).astype(np.float32)


def _texture_resolution(spec: PadSpec, camera: Camera, R_cp, t_cp, ss: int) -> int:
    """Power-of-two texels across the pad: about one texel per output sample where it is nearest."""
    corners = np.array([[x, y, 0.0] for x in (-1, 1) for y in (-1, 1)]) * spec.size_m / 2
    depth = (corners @ R_cp.T + t_cp)[:, 2]
    front = depth[depth > 1e-3]
    z_near = float(front.min()) if front.size == 4 else max(1e-2, float(np.abs(t_cp[2])) * 0.25)
    texels = max(camera.fx, camera.fy) * ss / max(z_near, 1e-2) * spec.size_m
    return int(np.clip(2 ** np.ceil(np.log2(max(texels, 64))), 64, _MAX_TEXELS))


def render_pad(spec: PadSpec, camera: Camera, R_cp: np.ndarray, t_cp: np.ndarray,
               background: np.ndarray | float = 0.4, supersample: int = 2) -> Rendered:
    """Draw the pad at pose (R_cp, t_cp) over ``background`` (gray level or (H, W) float32 image).

    Returns the uint8 image and the ground-truth corners of every layer.
    """
    R_cp = np.asarray(R_cp, float)
    t_cp = np.asarray(t_cp, float).reshape(3)
    H, W = camera.height, camera.width
    if np.isscalar(background):
        bg = np.full((H, W), float(background), np.float32)
    else:
        bg = np.asarray(background, np.float32)
        if bg.shape != (H, W):
            raise ValueError(f"background must be {H}x{W} like the camera, got {bg.shape}")
    npix = _texture_resolution(spec, camera, R_cp, t_cp, supersample)
    img = render_plane(_pad_texture(spec, npix), spec.size_m, camera, R_cp, t_cp, bg, supersample)
    image = np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
    return Rendered(image, layer_truth(spec, camera, R_cp, t_cp), R_cp, t_cp)


def layer_truth(spec: PadSpec, camera: Camera, R_cp: np.ndarray, t_cp: np.ndarray) -> tuple[LayerTruth, ...]:
    """Projected detection corners of every layer, and whether the whole printed tag (all
    10x10 cells, not just the border square) is in front of the camera and inside the frame."""
    out = []
    for layer in spec.layers:
        pc = layer.corners_m @ R_cp.T + t_cp
        px = camera.project(pc)
        outer = layer.corners_m * (layer.total_width_m / layer.tag_size_m)
        oc = outer @ R_cp.T + t_cp
        opx = camera.project(oc)
        inside = bool(np.all(oc[:, 2] > 0) and np.all(opx >= 0) and np.all(opx[:, 0] <= camera.width - 1)
                      and np.all(opx[:, 1] <= camera.height - 1))
        out.append(LayerTruth(layer.tag_id, px, inside, mean_side(px)))
    return tuple(out)
