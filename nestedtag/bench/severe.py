"""``nestedtag bench --hard --severe``: adverse classes at the severities a tester would use.

Each frame is a seeded 1280x720 view (0.5-12 m, tilts to 30 deg) with one class, or a pair
of classes, applied:

- ``low_contrast``: the pad's black-white step is 3-10 % of full scale, sensor noise sigma
  3-8 grey levels (fog, haze, dusk);
- ``motion_blur``: a 15-45 px line kernel at any angle;
- ``glare``: a saturating specular blob (clipped at 255) over up to a third of the largest
  visible tag's area;
- ``occlusion``: a bar up to a third of the outer tag's width, dark or bright, solid or
  blurred, across the centre or along the border, at any angle;
- ``partial``: the outer layer cut by the frame edge (an inner layer whole in view).

Every class and pair is reported separately with a 95 % Wilson interval; a pose counts when
its range is within 5 % of the truth; a clutter frame with a pose
of any kind (good or flagged) is a false pose. Raw libapriltag (its defaults) runs on the
same frames.
These are harder than the classic ``bench --hard`` set; docs/detector.md has the figures.
"""

from __future__ import annotations

import time

import numpy as np

from nestedtag.apriltag import AprilTagDetector
from nestedtag.geometry.camera import Camera
from nestedtag.pad import PadSpec
from nestedtag.scene.degrade import ADVERSE_CLASSES, adverse
from nestedtag.scene.views import adverse_view as _view

__all__ = ["CLASSES", "parse_classes", "severe_frames", "run_severe_bench", "format_severe", "wilson", "severe_sequences",
           "run_severe_video", "format_severe_video"]

CLASSES = ADVERSE_CLASSES


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a rate k / n (as fractions)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return float(max(0.0, c - h)), float(min(1.0, c + h))


def _judged(pose, r) -> bool | None:
    """None without a good pose, else whether it is right: its range within 5 % of the truth's."""
    if pose is None or not pose.good:
        return None
    return bool(np.linalg.norm(pose.t_cp - r.t_cp) < 0.05 * np.linalg.norm(r.t_cp))


# why a frame without a right pose has none (wrong poses are counted apart): no layer found at
# all; layers found (kept or refused) but no pose from them; a pose flagged implausible
MISSES = ("nothing found", "found but refused", "pose flagged")
SMALL_PX = 60.0  # an outer tag under this many px wide: 6 px a cell, about where a person stops reading one


def _miss(res) -> str:
    """Which of MISSES a frame result without a good pose is."""
    if res.pose is not None:
        return MISSES[2]
    return MISSES[1] if res.layers or res.rejected else MISSES[0]


def parse_classes(names) -> tuple:
    """The classes named ``a`` or ``a+b`` (as the bench reports them), as tuples of CLASSES (None:
    all of them); ConfigError naming the valid ones for a name that is not one."""
    from nestedtag.errors import ConfigError

    if names is None:
        return CLASSES
    known = {"+".join(c): c for c in CLASSES}
    bad = [n for n in names if n not in known]
    if bad:
        raise ConfigError(f"no severe class {', '.join(map(repr, bad))}: the classes are {' '.join(known)}")
    return tuple(dict.fromkeys(known[n] for n in names))


def severe_frames(spec: PadSpec, camera: Camera, per_class: int, seed: int = 21, classes: tuple = CLASSES):
    """[(class, image uint8, Rendered)] with ``per_class`` frames of every class and pair
    (or of ``classes``, tuples of class names)."""
    from nestedtag.scene.backgrounds import water_background
    from nestedtag.scene.render import render_pad

    rng = np.random.default_rng(seed)
    bgs = [water_background(camera.height, camera.width, np.random.default_rng(seed + k)) for k in range(3)]
    out = []
    for i in range(per_class):
        for cls in classes:
            R, t = _view(spec, camera, rng, "partial" in cls)
            r = render_pad(spec, camera, R, t, bgs[i % len(bgs)])
            img = r.image.astype(np.float32)
            for kind in cls:
                img = adverse(img, kind, r.layers, rng)
            sigma = rng.uniform(3, 8) if "low_contrast" in cls else 2.5
            img = img + rng.normal(0, sigma, img.shape)
            out.append(("+".join(cls), np.clip(np.round(img), 0, 255).astype(np.uint8), r))
    return out


def run_severe_bench(per_class: int = 20, n_clutter: int = 2000, spec: PadSpec | None = None,
                     camera: Camera | None = None, progress: bool = True, config=None, seed: int = 21,
                     model: str | None = None, classes: tuple = CLASSES) -> dict:
    """Per class (of ``classes``, tuples of class names): pose rate of raw libapriltag and of the
    detector with its CNN, with intervals; false poses on clutter frames drawn with seed + 1; time
    per frame."""
    from nestedtag.detect import Detector, DetectorConfig

    from .hard import count_false_poses

    config = config or DetectorConfig()
    spec = spec or PadSpec.nested()
    camera = camera or Camera.default()
    frames = severe_frames(spec, camera, per_class, seed, classes)
    raw = AprilTagDetector()
    if model is not None:
        from nestedtag.detect.onnx_verifier import OnnxVerifier

        det = Detector(spec, camera, config, verifier=OnnxVerifier(model))
    else:
        import warnings

        with warnings.catch_warnings():  # a missing model: the report says none ran
            warnings.simplefilter("ignore")
            det = Detector(spec, camera, config)
    stats: dict[str, dict] = {}
    times = []
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc="severe frames", unit="frame", leave=False)
    for cls, img, r in it:
        s = stats.setdefault(cls, {"frames": 0, "raw_pose": 0, "pose": 0, "wrong_pose": 0,
                                   "misses": dict.fromkeys(MISSES, 0), "small_misses": 0})
        s["frames"] += 1
        ids = {d.id for d in raw.detect(img)}
        s["raw_pose"] += int(any(L.tag_id in ids for L in spec.layers))
        det.reset()
        t0 = time.perf_counter()
        res = det.detect(img)
        times.append(time.perf_counter() - t0)
        ok = _judged(res.pose, r)
        if ok is not None:
            s["pose"] += int(ok)
            s["wrong_pose"] += int(not ok)
        else:
            s["misses"][_miss(res)] += 1
            s["small_misses"] += int(r.layers[0].width_px < SMALL_PX)
    for s in stats.values():
        s["pose_ci"] = wilson(s["pose"], s["frames"])
        s["raw_ci"] = wilson(s["raw_pose"], s["frames"])
    false_poses = count_false_poses(det, camera, n_clutter, seed + 1, progress)[0]
    n = len(frames)
    pose = sum(s["pose"] for s in stats.values())
    raw_pose = sum(s["raw_pose"] for s in stats.values())
    return {"frames": n, "per_class": per_class, "seed": seed, "ids": [L.tag_id for L in spec.layers],
            "verifier": _which_verifier(det.verifier, model), "by_class": stats,
            "pose_rate": pose / n, "pose_ci": wilson(pose, n), "raw_pose_rate": raw_pose / n,
            "raw_ci": wilson(raw_pose, n), "wrong_poses": sum(s["wrong_pose"] for s in stats.values()),
            "clutter_frames": n_clutter, "false_poses": false_poses, "ms": float(np.median(times) * 1e3)}


def _which_verifier(verifier, model: str | None) -> str | None:
    """What the report says ran: None, the --model path, or which bundled model."""
    if verifier is None:
        return None
    if model:
        return model
    return "bundled, for any pad" if getattr(verifier, "any_ids", False) else "bundled, for this pad"


def format_severe(r: dict) -> str:
    pct = lambda ci: f"[{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"
    L = [f"severe frames: {r['frames']} ({r['per_class']} per class and pair), 1280x720, seed {r['seed']}, pad ids "
         f"{' '.join(map(str, r['ids']))}, verifier CNN: "
         + (r["verifier"] or "none (this install has no model for this pad)"),
         f"  pose rate: ours {100 * r['pose_rate']:.1f} % {pct(r['pose_ci'])}   raw libapriltag "
         f"{100 * r['raw_pose_rate']:.1f} % {pct(r['raw_ci'])}   (95 % intervals; target >= 85 % overall, "
         ">= 70 % per class)"]
    for cls, s in r["by_class"].items():
        n = s["frames"]
        L.append(f"    {cls:26s} ours {100 * s['pose'] / n:5.1f} % {pct(s['pose_ci']):>10}   raw "
                 f"{100 * s['raw_pose'] / n:5.1f} % {pct(s['raw_ci']):>10}" + (
                     f"   wrong poses {s['wrong_pose']}" if s["wrong_pose"] else ""))
    misses = {k: sum(s["misses"][k] for s in r["by_class"].values()) for k in MISSES}
    small = sum(s["small_misses"] for s in r["by_class"].values())
    if sum(misses.values()):
        L.append(f"  frames without a pose: {sum(misses.values())} ("
                 + ", ".join(f"{k} {v}" for k, v in misses.items())
                 + f"); of them {small} with the outer tag under {SMALL_PX:.0f} px (--json: per class)")
    L.append(f"  wrong poses (range off by > 5 %): {r['wrong_poses']}; clutter: {r['false_poses']} false poses in "
             f"{r['clutter_frames']} background-only frames")
    L.append(f"  median {r['ms']:.1f} ms/frame {'with' if r.get('verifier') else 'without'} the CNN = "
             f"{1e3 / r['ms']:.0f} frames/s")
    return "\n".join(L)


def severe_sequences(spec: PadSpec, camera: Camera, per_class: int, seed: int = 21, classes: tuple = CLASSES,
                     clean: int = 3, bad: int = 6, fps: float = 30.0):
    """[(class, [(t, image uint8, Rendered, adverse?)])]: ``per_class`` short videos of every class
    and pair. Each flies a steady motion (up to 1 m/s across, 0.3 m/s down, turning up to
    15 deg/s) over ``clean`` frames with sensor noise only, then ``bad`` frames with the class
    applied; the class's draw (blob, bar, blur) is the same on every frame of a video, placed
    against the pad as it moves, as a sun glint or a landing leg would be."""
    from nestedtag.geometry.so3 import rotation_from_rotvec
    from nestedtag.scene.backgrounds import water_background
    from nestedtag.scene.render import render_pad

    rng = np.random.default_rng([seed, 2])
    bgs = [water_background(camera.height, camera.width, np.random.default_rng(seed + k)) for k in range(3)]
    out = []
    for i in range(per_class):
        for cls in classes:
            R0, t0 = _view(spec, camera, rng, "partial" in cls)
            c0 = -R0.T @ t0  # camera centre, pad frame
            v = np.append(rng.uniform(-1, 1, 2) / np.sqrt(2), -rng.uniform(0, 0.3))
            w = rng.normal(0, 1, 3)
            w *= np.radians(rng.uniform(0, 15)) / np.linalg.norm(w)
            effect = int(rng.integers(2**31))
            sigma = rng.uniform(3, 8) if "low_contrast" in cls else 2.5
            frames = []
            for k in range(clean + bad):
                dt = (k - clean) / fps  # the view at the first adverse frame is _view's
                c = c0 + v * dt
                R = rotation_from_rotvec(-w * dt) @ R0
                r = render_pad(spec, camera, R, -R @ c, bgs[i % len(bgs)])
                img = r.image.astype(np.float32)
                if k >= clean:
                    erng = np.random.default_rng(effect)
                    for kind in cls:
                        img = adverse(img, kind, r.layers, erng)
                img = img + rng.normal(0, sigma if k >= clean else 2.5, img.shape)
                frames.append((k / fps, np.clip(np.round(img), 0, 255).astype(np.uint8), r, k >= clean))
            out.append(("+".join(cls), frames))
    return out


def run_severe_video(per_class: int = 6, spec: PadSpec | None = None, camera: Camera | None = None,
                     progress: bool = True, seed: int = 21, configs: dict | None = None,
                     classes: tuple = CLASSES) -> dict:
    """Pose rate on the adverse frames of ``severe_sequences`` per class (of ``classes``): raw libapriltag, the
    detector on each frame alone (no capture times) and as video (capture times: the previous
    pose, region of interest and tracking apply), for each of ``configs`` (name -> DetectorConfig)."""
    from nestedtag.detect import Detector, DetectorConfig

    spec = spec or PadSpec.nested()
    camera = camera or Camera.default()
    seqs = severe_sequences(spec, camera, per_class, seed, classes)
    configs = configs or {"video": DetectorConfig()}
    raw = AprilTagDetector()
    dets = {"frames alone": Detector(spec, camera)} | {k: Detector(spec, camera, c) for k, c in configs.items()}
    stats: dict[str, dict] = {}
    it = seqs
    if progress:
        from tqdm import tqdm

        it = tqdm(seqs, desc="severe videos", unit="video", leave=False)
    for cls, frames in it:
        s = stats.setdefault(cls, {"frames": 0, "raw": 0} | {k: 0 for k in dets} | {f"{k} wrong": 0 for k in dets})
        for d in dets.values():
            d.reset()
        for t, img, r, bad in frames:
            results = {k: d.detect(img, None if k == "frames alone" else t) for k, d in dets.items()}
            if not bad:
                continue
            s["frames"] += 1
            ids = {d.id for d in raw.detect(img)}
            s["raw"] += int(any(L.tag_id in ids for L in spec.layers))
            for k, res in results.items():
                ok = _judged(res.pose, r)
                if ok is not None:
                    s[k] += int(ok)
                    s[f"{k} wrong"] += int(not ok)
    for d in dets.values():
        d.close()
    n = sum(s["frames"] for s in stats.values())
    total = {k: sum(s[k] for s in stats.values()) for k in ["raw", *dets]}
    return {"videos": len(seqs), "per_class": per_class, "seed": seed, "adverse_frames": n, "by_class": stats,
            "rate": {k: v / n for k, v in total.items()}, "ci": {k: wilson(v, n) for k, v in total.items()},
            "wrong": {k: sum(s[f"{k} wrong"] for s in stats.values()) for k in dets}}


def format_severe_video(r: dict) -> str:
    names = list(r["rate"])
    L = [f"severe videos: {r['videos']} ({r['per_class']} per class and pair), 3 clean frames then 6 adverse at "
         f"30 frames/s, seed {r['seed']}; pose rate on the {r['adverse_frames']} adverse frames (95 % intervals):"]
    L.append("  " + "   ".join(f"{k} {100 * r['rate'][k]:.1f} % [{100 * r['ci'][k][0]:.0f}, {100 * r['ci'][k][1]:.0f}]"
                               + (f" ({r['wrong'][k]} wrong)" if k in r["wrong"] else "") for k in names))
    L.append("    " + " " * 26 + "".join(f"{k[:14]:>16}" for k in names))
    for cls, s in r["by_class"].items():
        L.append(f"    {cls:26s}" + "".join(f"{100 * s[k] / s['frames']:15.0f}%" for k in names))
    return "\n".join(L)
