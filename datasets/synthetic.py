"""Synthetic frames of the pad at seeded random poses, with albumentations effects.

Every frame i draws its parameters from ``np.random.default_rng([seed, i])``
first (pose, background, effects, occluders), then renders deterministically:
same seed, same bytes, whichever shard or order builds it. Each frame is
written atomically as ``images/{i:06d}.png`` plus ``labels/{i:06d}.json``; a
rebuild skips frames already there (resume), ``shard=(k, n)`` builds frames
with i % n == k, and :func:`nestedtag.datasets.format.write_coco` merges the
labels present into ``annotations.json``.

Altitude bands follow the paper (layer 1: 5-15 m, layer 2: 1.2-5 m, layer 3:
up to 1.2 m, and beyond), scaled to the frame width (the bands are for 1280 px).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from nestedtag.errors import ConfigError
from nestedtag.geometry.camera import Camera
from nestedtag.io import atomic_write_bytes, atomic_write_text
from nestedtag.pad import PadSpec

from .format import clean_temp_files, read_label, write_coco

__all__ = ["SynthConfig", "frame_params", "render_frame", "build_synthetic", "backgrounds"]

# the adverse classes a frame may get by default (scene/degrade.py); low contrast is left out: the
# detector sees such frames through its normalised copy (patches.py cuts them from it too), where
# the pad has full contrast again, but noisier; --severe-kinds adds it
TRAIN_ADVERSE = ("motion_blur", "glare", "occlusion")
SEVERE_KINDS = ("low_contrast", "motion_blur", "glare", "occlusion")  # what --severe-kinds may name
BANDS_M = ((5.0, 15.0), (1.2, 5.0), (0.25, 1.2), (15.0, 40.0))  # the paper's three, and beyond
PHOTOS = ("brick.png", "grass.png", "gravel.png", "coins.png", "page.png", "text.png", "chessboard_GRAY.png",
          "rocket.jpg", "coffee.png", "motorcycle_left.png", "camera.png", "moon.png")  # scikit-image ships these


@dataclass(frozen=True)
class SynthConfig:
    count: int = 2000
    seed: int = 0
    width: int = 640
    height: int = 360
    background_only: float = 0.15  # share of frames without the pad (negatives); 1: a false-positive test set
    max_tilt_deg: float = 35.0
    effects: bool = True
    occluders: bool = True
    # every frame its own pad: 2 or 3 layers of random tagCustom48h12 ids (the pad argument sets only
    # the size), so a verifier trained on it knows the family, not one pad's codes (any-pad model)
    random_pads: bool = False
    # share of pad frames with one or two adverse classes at a tester's severity (scene/degrade.py:
    # 15-45 px motion blur, saturating glare, occluding bars) instead of the albumentations effects
    severe: float = 0.0
    severe_kinds: tuple = TRAIN_ADVERSE  # the classes those frames draw from (1-2 of them)

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ConfigError(f"count must be >= 1, got {self.count}")
        if not 0 <= self.severe <= 1:
            raise ConfigError(f"severe (--severe) must be a share in [0, 1], got {self.severe}")
        bad = [k for k in self.severe_kinds if k not in SEVERE_KINDS]
        if bad or len(self.severe_kinds) < 2 or len(set(self.severe_kinds)) != len(self.severe_kinds):
            raise ConfigError(f"severe_kinds (--severe-kinds) must be 2 or more different ones of "
                              f"{', '.join(SEVERE_KINDS)}; got {', '.join(map(str, self.severe_kinds)) or 'none'}")
        if not 0 <= self.background_only <= 1:
            raise ConfigError(f"background_only (--background-only) must be a share in [0, 1], got "
                              f"{self.background_only}")


def backgrounds(width: int, height: int) -> list[np.ndarray]:
    """Photographs that scikit-image ships, gray float32 at the frame size."""
    import os

    import cv2
    import skimage.data as sd

    folder = os.path.dirname(sd.__file__)
    out = []
    for name in PHOTOS:
        img = cv2.imread(os.path.join(folder, name), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise FileNotFoundError(f"scikit-image's sample photo {name} is missing; reinstall scikit-image")
        out.append(cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA).astype(np.float32) / 255)
    return out


def frame_params(cfg: SynthConfig, index: int) -> dict:
    """Everything random about frame ``index``, drawn first (then rendering is deterministic)."""
    rng = np.random.default_rng([cfg.seed, index])
    scale = cfg.width / 1280
    band = int(rng.integers(len(BANDS_M)))
    lo, hi = BANDS_M[band]
    h = float(np.exp(rng.uniform(np.log(lo * scale), np.log(hi * scale))))
    p = {
        "index": index,
        "background_only": bool(rng.random() < cfg.background_only),
        "band": band,
        "height_m": h,
        "tilt_deg": float(rng.uniform(0, cfg.max_tilt_deg)),
        "azimuth": float(rng.uniform(0, 2 * np.pi)),
        "yaw": float(rng.uniform(0, 2 * np.pi)),
        "aim": rng.uniform(-0.45, 0.45, 2).tolist(),  # where in the field of view: partial views too
        "background": int(rng.integers(len(PHOTOS) + 2)),  # photos, or procedural water (2 weights)
        "water_seed": int(rng.integers(2**31)),
        "contrast": float(rng.uniform(0.35, 1.0)),
        "brightness": float(rng.uniform(-0.15, 0.15)),
        "effects_seed": int(rng.integers(2**31)),
        "occluders": int(rng.integers(0, 3)) if cfg.occluders and rng.random() < 0.4 else 0,
        "occluder_seed": int(rng.integers(2**31)),
        "clutter": int(rng.integers(10, 60)) if rng.random() < 0.5 else 0,  # quad-like hard negatives
    }
    if cfg.random_pads:  # drawn last: the draws above stay those of a fixed-pad dataset
        from nestedtag.apriltag import load_family

        n = 2 if rng.random() < 0.5 else 3
        p["ids"] = [int(i) for i in rng.choice(load_family().ncodes, n, replace=False)]
    if cfg.severe and rng.random() < cfg.severe:  # drawn last too
        kinds = rng.choice(tuple(cfg.severe_kinds), int(rng.integers(1, 3)), replace=False)
        p["adverse"] = [str(k) for k in kinds]
        p["adverse_seed"] = int(rng.integers(2**31))
    return p


def _effects(seed: int):
    import albumentations as A

    return A.Compose([
        A.MotionBlur(blur_limit=(3, 11), p=0.35),
        A.Defocus(radius=(1, 3), p=0.1),
        A.RandomSunFlare(flare_roi=(0, 0, 1, 1), src_radius=120, p=0.12),
        A.RandomFog(fog_coef_range=(0.1, 0.4), p=0.1),
        A.RandomRain(p=0.1),
        A.RandomShadow(p=0.15),
        A.RandomBrightnessContrast(brightness_limit=0.25, contrast_limit=0.3, p=0.5),
        A.GaussNoise(std_range=(0.01, 0.06), p=0.5),
        A.ImageCompression(quality_range=(40, 95), p=0.3),
    ], seed=seed)


def render_frame(params: dict, spec: PadSpec, camera: Camera, photos: list[np.ndarray], cfg: SynthConfig):
    """(BGR uint8 image, label dict) for drawn parameters."""
    import cv2

    from nestedtag.scene.backgrounds import draw_clutter, water_background
    from nestedtag.scene.render import render_pad
    from nestedtag.scene.views import look_at, random_view

    H, W = cfg.height, cfg.width
    if params["background"] < len(photos):
        bg = photos[params["background"]].copy()
    else:
        bg = water_background(H, W, np.random.default_rng(params["water_seed"]))
    rng = np.random.default_rng(params["occluder_seed"])
    if params.get("clutter"):
        draw_clutter(bg, rng, params["clutter"])
    # the pose: reuse the benchmark's view sampler, then move the aim point for partial views
    R, t = random_view(np.random.default_rng(params["index"] + 17 * cfg.seed), params["height_m"],
                       params["tilt_deg"], camera)
    cam_pos = -R.T @ t
    dist = float(np.linalg.norm(cam_pos))
    half = np.array([W / 2 / camera.fx, H / 2 / camera.fy]) * dist
    aim = np.array(params["aim"]) * half
    R, t = look_at(cam_pos, (aim[0], aim[1], 0.0), up_p=(np.cos(params["yaw"]), np.sin(params["yaw"]), 0))
    if params["background_only"]:
        img = np.clip(bg * 255, 0, 255).astype(np.uint8)
        layers = []
    else:
        if "ids" in params:  # a random pad (random_pads) of the spec's size
            spec = PadSpec.nested(spec.size_m, params["ids"])
        r = render_pad(spec, camera, R, t, bg)
        img = r.image
        layers = [{"layer": k, "id": L.tag_id, "corners": np.round(L.corners, 3).tolist(),
                   "in_view": L.in_view, "width_px": round(L.width_px, 2)} for k, L in enumerate(r.layers)]
    img = np.clip((img.astype(np.float32) - 128) * params["contrast"] + 128 + 255 * params["brightness"], 0, 255)
    img = img.astype(np.uint8)
    occl = []
    for _ in range(params["occluders"]):  # the drone's legs or shadow: dark bars over the frame
        c = rng.uniform([0, 0], [W, H])
        ln, wd = rng.uniform(0.1, 0.5) * W, rng.uniform(0.01, 0.05) * W
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(ln), float(wd)), float(rng.uniform(0, 180))))
        cv2.fillPoly(img, [np.round(box).astype(np.int32)], int(rng.integers(5, 60)))
        occl.append(box.tolist())
    adverse_kinds = params.get("adverse") if layers else None
    if adverse_kinds:
        from nestedtag.scene.degrade import adverse

        arng = np.random.default_rng(params["adverse_seed"])
        f = img.astype(np.float32)
        for kind in adverse_kinds:
            f = adverse(f, kind, r.layers, arng)
        # sensor noise as the severe bench's: sigma 3-8 grey levels under low contrast, 2.5 otherwise
        sigma = arng.uniform(3, 8) if "low_contrast" in adverse_kinds else 2.5
        img = np.clip(np.round(f + arng.normal(0, sigma, f.shape)), 0, 255).astype(np.uint8)
    bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if cfg.effects and not adverse_kinds:
        bgr = _effects(params["effects_seed"])(image=bgr)["image"]
    label = {"index": params["index"], "file_name": f"images/{params['index']:06d}.png", "width": W, "height": H,
             "layers": layers, "occluders": occl, "pose": {"R": np.round(R, 8).tolist(), "t": np.round(t, 6).tolist()},
             "camera": {"K": camera.K.tolist(), "dist": camera.dist.tolist()}, "params": params, "source": "synthetic"}
    return bgr, label


def _done(out: Path, i: int) -> bool:
    """Frame i is done when its label parses and its image exists (a truncated label is redrawn)."""
    p = out / "labels" / f"{i:06d}.json"
    if not p.exists():
        return False
    lab = read_label(p)
    return lab is not None and (out / lab.get("file_name", "")).is_file()


def _same_settings(out: Path, cfg: SynthConfig, spec: PadSpec) -> None:
    """A resume with other settings would mix two datasets in one folder: refuse it, naming the
    difference. ``count`` may change (frame i depends only on the seed and i)."""
    meta = out / "dataset.json"
    if not meta.exists():
        return
    try:
        old = json.loads(meta.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ConfigError(f"{meta} is damaged; use another --out, or delete the folder to start again") from None
    now = json.loads(json.dumps({"config": asdict(cfg), "pad": spec.to_dict()}))  # as saved: tuples are lists
    # a setting added since the folder was built had its default then
    was = {**json.loads(json.dumps(asdict(SynthConfig()))), **old.get("config", {})}
    diff = [f"{k} {was.get(k)!r} -> {v!r}" for k, v in now["config"].items() if k != "count" and was.get(k) != v]
    if old.get("pad") != now["pad"]:
        diff.append("the pad")
    if diff:
        raise ConfigError(f"{out} was built with other settings ({'; '.join(diff)}): resume with the same ones "
                          "(only --count may change) or use another --out")


def build_synthetic(out_dir: str | Path, cfg: SynthConfig = SynthConfig(), shard: tuple[int, int] = (0, 1),
                    spec: PadSpec | None = None, progress: bool = True) -> int:
    """Write the frames of this shard that are missing; returns how many were written."""
    import cv2


    k, n = shard
    if not (n >= 1 and 0 <= k < n):
        raise ValueError(f"--shard must be i/n with 0 <= i < n, got {k}/{n}")
    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    spec = spec or PadSpec.nested()
    camera = Camera.default().scaled_to(cfg.width, cfg.height) if (cfg.width, cfg.height) != (1280, 720) \
        else Camera.default()
    _same_settings(out, cfg, spec)
    clean_temp_files(out)
    atomic_write_text(out / "dataset.json", json.dumps({"kind": "nestedtag-synthetic", "config": asdict(cfg),
                                                        "pad": spec.to_dict()}, indent=1))
    todo = [i for i in range(k, cfg.count, n) if not _done(out, i)]
    photos = backgrounds(cfg.width, cfg.height)
    it = todo
    if progress:
        from tqdm import tqdm

        it = tqdm(todo, desc=f"synthetic shard {k}/{n}", unit="frame")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the rescaled-K note, once per frame size, is expected here
        for i in it:
            img, label = render_frame(frame_params(cfg, i), spec, camera, photos, cfg)
            ok, buf = cv2.imencode(".png", img)
            atomic_write_bytes(out / label["file_name"], buf.tobytes())
            # the label last: its presence marks the frame done (resume)
            atomic_write_text(out / "labels" / f"{i:06d}.json", json.dumps(label))
    write_coco(out, spec)
    return len(todo)
