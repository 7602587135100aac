"""``nestedtag bench --hard``: the verifier's worth on frames plain decoding finds hard.

Seeded 1280x720 frames (0.5-12 m) with one of: strong motion blur, sun glare,
occlusion of up to a third of a tag (the drone's leg or shadow), low contrast;
and background-only frames full of quad-like clutter. Measured in one run:
per-layer detection and pose rate of raw libapriltag, of the detector without
and with the verifier, false poses on the clutter frames, and time per frame.
"""

from __future__ import annotations

import time

import numpy as np

from nestedtag.apriltag import AprilTagDetector
from nestedtag.geometry.camera import Camera
from nestedtag.pad import PadSpec
from nestedtag.scene.backgrounds import clutter_frames
from nestedtag.scene.degrade import motion_blur_kernel
from nestedtag.scene.views import random_view

__all__ = ["hard_frames", "clutter_frames", "count_false_poses", "run_hard_bench", "format_hard"]

KINDS = ("motion_blur", "glare", "occlusion", "low_contrast")


def _degrade_hard(img: np.ndarray, kind: str, truth, rng: np.random.Generator) -> np.ndarray:
    import cv2

    out = img.astype(np.float32)
    visible = [L for L in truth if L.in_view and L.width_px > 12]
    target = max(visible, key=lambda L: L.width_px) if visible else None
    if kind == "motion_blur":
        out = cv2.filter2D(out, -1, motion_blur_kernel(int(rng.integers(9, 18)), rng.uniform(0, 180)))
    elif kind == "glare" and target is not None:
        c = target.corners.mean(0) + rng.uniform(-0.3, 0.3, 2) * target.width_px
        r = rng.uniform(0.25, 0.5) * target.width_px
        yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
        d2 = ((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (r * r)
        out = out + 255 * 1.4 * np.exp(-d2)
    elif kind == "occlusion" and target is not None:
        # a dark bar across up to a third of the tag's area
        c = target.corners
        side = rng.integers(4)
        a, b = c[side], c[(side + 1) % 4]
        inward = c.mean(0) - (a + b) / 2
        depth = rng.uniform(0.15, 0.33) / 0.6  # of the border square -> of the whole tag
        poly = np.array([a - 0.4 * inward, b - 0.4 * inward, b + depth * inward, a + depth * inward])
        cv2.fillPoly(out, [np.round(poly).astype(np.int32)], float(rng.uniform(10, 50)))
    elif kind == "low_contrast":
        out = (out - out.mean()) * rng.uniform(0.15, 0.3) + out.mean()
    out = out + rng.normal(0, 2.5, out.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


def hard_frames(spec: PadSpec, camera: Camera, n: int, seed: int = 11):
    from nestedtag.scene.backgrounds import water_background
    from nestedtag.scene.render import render_pad

    rng = np.random.default_rng(seed)
    bg = water_background(camera.height, camera.width, np.random.default_rng(seed))
    out = []
    for i in range(n):
        h = float(np.exp(rng.uniform(np.log(0.5), np.log(12))))
        R, t = random_view(rng, h, rng.uniform(0, 30), camera)
        r = render_pad(spec, camera, R, t, bg)
        kind = KINDS[i % len(KINDS)]
        out.append((kind, _degrade_hard(r.image, kind, r.layers, rng), r))
    return out


def count_false_poses(det, camera: Camera, n: int, seed: int, progress: bool) -> tuple[int, int, list[float]]:
    """The detector on ``n`` clutter frames: (frames with a pose of any kind, layers reported,
    seconds per frame)."""
    poses = layers = 0
    times = []
    frames = clutter_frames(camera, n, seed)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, total=n, desc="clutter frames", unit="frame", leave=False)
    for img in frames:
        det.reset()
        t0 = time.perf_counter()
        res = det.detect(img)
        times.append(time.perf_counter() - t0)
        poses += int(res.pose is not None)
        layers += len(res.layers)
    return poses, layers, times


def run_hard_bench(n_frames: int = 200, n_clutter: int = 1000, spec: PadSpec | None = None,
                   camera: Camera | None = None, progress: bool = True, config=None, seed: int = 11,
                   model: str | None = None) -> dict:
    """Hard frames drawn with ``seed``, clutter frames with ``seed + 1`` (defaults: 11 and 12);
    ``model``: an ONNX verifier to measure instead of the bundled one."""
    from nestedtag.detect import Detector, DetectorConfig

    config = config or DetectorConfig()
    spec = spec or PadSpec.nested()
    camera = camera or Camera.default()
    frames = hard_frames(spec, camera, n_frames, seed)
    raw = AprilTagDetector()
    plain = Detector(spec, camera, config, verifier=None)
    if model is not None:
        from nestedtag.detect.onnx_verifier import OnnxVerifier

        cnn = Detector(spec, camera, config, verifier=OnnxVerifier(model))
    else:
        cnn = Detector(spec, camera, config)
    if cnn.verifier is None:
        raise RuntimeError("no bundled verifier model in this install (nestedtag/data/verifier.onnx)")
    L = len(spec.layers)
    stats = {k: {"frames": 0, "raw_pose": 0, "plain_pose": 0, "cnn_pose": 0} for k in KINDS}
    layer = {name: np.zeros(L, int) for name in ("visible", "raw", "plain", "cnn")}
    times = {"raw": [], "plain": [], "cnn": []}
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc="hard frames", unit="frame", leave=False)
    for kind, img, r in it:
        s = stats[kind]
        s["frames"] += 1
        t0 = time.perf_counter()
        ids = {d.id for d in raw.detect(img)}
        times["raw"].append(time.perf_counter() - t0)
        plain.reset()
        cnn.reset()
        t0 = time.perf_counter()
        a = plain.detect(img)
        times["plain"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        b = cnn.detect(img)
        times["cnn"].append(time.perf_counter() - t0)
        s["raw_pose"] += int(any(spec.layers[k].tag_id in ids for k in range(L)))
        s["plain_pose"] += int(a.pose is not None)
        ok = b.pose is not None and np.linalg.norm(b.pose.t_cp - r.t_cp) < 0.05 * np.linalg.norm(r.t_cp)
        s["cnn_pose"] += int(ok)
        for k in range(L):
            if r.layers[k].in_view and r.layers[k].width_px > 12:
                layer["visible"][k] += 1
                layer["raw"][k] += spec.layers[k].tag_id in ids
                layer["plain"][k] += a.layer(k) is not None
                layer["cnn"][k] += b.layer(k) is not None
    false_poses, false_layers, clutter_times = count_false_poses(cnn, camera, n_clutter, seed + 1, progress)
    n = len(frames)
    tot = {k: sum(s[k] for s in stats.values()) for k in ("raw_pose", "plain_pose", "cnn_pose")}
    return {
        "frames": n, "seed": seed, "by_kind": stats,
        "raw_pose_rate": tot["raw_pose"] / n, "plain_pose_rate": tot["plain_pose"] / n,
        "cnn_pose_rate": tot["cnn_pose"] / n,
        "gain_pp": 100 * (tot["cnn_pose"] - tot["raw_pose"]) / n,
        "layer_rate": {name: (layer[name] / np.maximum(layer["visible"], 1)).tolist()
                       for name in ("raw", "plain", "cnn")},
        "clutter_frames": n_clutter, "false_poses": false_poses, "false_layers": false_layers,
        "ms": {k: float(np.median(v) * 1e3) for k, v in times.items()},
        "clutter_ms": float(np.median(clutter_times) * 1e3),
    }


def format_hard(r: dict) -> str:
    lines = [f"hard frames: {r['frames']} (motion blur, glare, occlusion up to 1/3, low contrast), 1280x720, "
             f"seed {r['seed']}"]
    lines.append("  pose rate:  raw libapriltag decodes {:.1f} %   detector without CNN {:.1f} %   with CNN {:.1f} %"
                 "   gain {:+.1f} pp (target >= +20)".format(100 * r["raw_pose_rate"], 100 * r["plain_pose_rate"],
                                                             100 * r["cnn_pose_rate"], r["gain_pp"]))
    for kind, s in r["by_kind"].items():
        n = max(s["frames"], 1)
        lines.append(f"    {kind:13s} raw {100 * s['raw_pose'] / n:5.1f} %  plain {100 * s['plain_pose'] / n:5.1f} %"
                     f"  cnn {100 * s['cnn_pose'] / n:5.1f} %   ({s['frames']} frames)")
    for name in ("raw", "plain", "cnn"):
        lines.append(f"  layer detection {name:5s}: " + ", ".join(f"L{k} {100 * v:.1f} %"
                                                                 for k, v in enumerate(r["layer_rate"][name])))
    lines.append(f"  clutter: {r['false_poses']} false poses, {r['false_layers']} false layers in "
                 f"{r['clutter_frames']} background-only frames (target 0 poses)")
    lines.append(f"  median ms/frame: raw {r['ms']['raw']:.1f}, without CNN {r['ms']['plain']:.1f}, with CNN "
                 f"{r['ms']['cnn']:.1f} (clutter frames {r['clutter_ms']:.1f}) = {1e3 / r['ms']['cnn']:.0f} frames/s")
    return "\n".join(lines)
