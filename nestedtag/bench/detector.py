"""``nestedtag bench``: the detector against its peers on the same seeded frames, same run.

Peers: raw libapriltag (same parameters: decimate 2, one thread) for speed and
detection range; raw libapriltag + ``cv2.solvePnP`` IPPE_SQUARE on the largest
decoded layer for pose accuracy; ``cv2.solvePnP`` ITERATIVE and IPPE_SQUARE on
the same corners for the PnP solver. Every number is measured here; the
ratios are what the targets in the docs are about.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from nestedtag.apriltag import AprilTagDetector
from nestedtag.errors import ConfigError, check_positive, check_range
from nestedtag.geometry.camera import Camera
from nestedtag.geometry.pnp import ippe_square_inputs
from nestedtag.pad import PadSpec
from nestedtag.scene.degrade import degrade
from nestedtag.scene.views import random_view

__all__ = ["BenchConfig", "BenchFrame", "bench_frames", "run_bench", "format_report"]


@dataclass(frozen=True)
class BenchConfig:
    frames: int = 160
    seed: int = 7
    min_height_m: float = 0.3
    max_height_m: float = 30.0
    max_tilt_deg: float = 30.0
    pnp_trials: int = 2000

    def __post_init__(self) -> None:
        if not (isinstance(self.frames, int) and self.frames >= 1):
            raise ConfigError(f"--frames must be an integer >= 1, got {self.frames!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ConfigError(f"--seed must be an integer >= 0, got {self.seed!r}")
        check_positive("BenchConfig", min_height_m=self.min_height_m, max_height_m=self.max_height_m,
                       pnp_trials=self.pnp_trials)
        if not self.min_height_m < self.max_height_m:
            raise ConfigError(f"BenchConfig: min_height_m {self.min_height_m} must be below max_height_m "
                              f"{self.max_height_m}")
        check_range("BenchConfig", "max_tilt_deg", self.max_tilt_deg, 0, 80)


@dataclass(frozen=True, eq=False)
class BenchFrame:
    image: np.ndarray
    R_cp: np.ndarray
    t_cp: np.ndarray
    height_m: float
    tilt_deg: float
    degraded: bool
    truth: tuple  # LayerTruth per layer


def bench_frames(spec: PadSpec, camera: Camera, cfg: BenchConfig):
    """Seeded frames: log-uniform heights, uniform tilts, every other frame degraded."""
    from nestedtag.scene.backgrounds import water_background
    from nestedtag.scene.render import render_pad

    rng = np.random.default_rng(cfg.seed)
    bgs = [water_background(camera.height, camera.width, np.random.default_rng(cfg.seed + k)) for k in range(4)]
    out = []
    for i in range(cfg.frames):
        h = float(np.exp(rng.uniform(np.log(cfg.min_height_m), np.log(cfg.max_height_m))))
        tilt = float(rng.uniform(0, cfg.max_tilt_deg))
        R, t = random_view(rng, h, tilt, camera)
        r = render_pad(spec, camera, R, t, bgs[i % len(bgs)])
        img = r.image
        degraded = i % 2 == 1
        if degraded:
            img = degrade(img, rng)
        out.append(BenchFrame(img, R, t, h, tilt, degraded, r.layers))
    return out


def _median_ms(ts):
    return float(np.median(ts) * 1e3)


def _peer_pose(spec, camera, dets):
    """Raw libapriltag + cv2.solvePnP IPPE_SQUARE on the largest decoded layer."""
    import cv2

    by_layer = {spec.layer_index(d.id): d for d in dets if spec.layer_index(d.id) is not None}
    if not by_layer:
        return None
    k = min(by_layer)
    obj, img = ippe_square_inputs(by_layer[k].corners, spec.layers[k].tag_size_m)
    ok, rv, tv = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    return tv.reshape(3) if ok else None


def _time_pnp(spec, camera, frames, trials):
    """Our solver vs cv2 ITERATIVE and IPPE_SQUARE on the same 4-corner sets."""
    import cv2

    from nestedtag.geometry.pnp import reprojection_rms, solve_pnp

    obj = spec.layers[0].corners_m
    sets = []
    for f in frames:
        tr = f.truth[0]
        if tr.in_view and tr.width_px > 15:
            sets.append(camera.undistort_pixels(tr.corners))
    rng = np.random.default_rng(0)
    sets = [s + rng.normal(0, 0.3, s.shape) for s in sets]
    if not sets:
        return {}
    reps = max(1, trials // len(sets))

    fns = {
        "pnp_us": lambda s: solve_pnp(obj, s, camera.K),
        "cv2_iterative_us": lambda s: cv2.solvePnP(obj, s, camera.K, None, flags=cv2.SOLVEPNP_ITERATIVE),
        "cv2_ippe_square_us": lambda s: cv2.solvePnP(*ippe_square_inputs(s, spec.layers[0].tag_size_m), camera.K, None,
                                                     flags=cv2.SOLVEPNP_IPPE_SQUARE),
    }
    # interleaved rounds, median per solver: a busy machine slows all three alike
    rounds = 7
    per_round = max(1, reps // rounds)
    times = {k: [] for k in fns}
    for fn in fns.values():
        for s in sets[:3]:
            fn(s)
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(per_round):
                for s in sets:
                    fn(s)
            times[k].append((time.perf_counter() - t0) / (per_round * len(sets)) * 1e6)
    res = {k: float(np.median(v)) for k, v in times.items()}
    gaps = []
    for s in sets:
        ours = solve_pnp(obj, s, camera.K)
        _, rv, tv = cv2.solvePnP(obj, s, camera.K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        # both measured by the same function at the returned poses
        gaps.append(reprojection_rms(obj, s, camera.K, ours.R_cp, ours.t_cp)
                    - reprojection_rms(obj, s, camera.K, cv2.Rodrigues(rv)[0], tv))
    res["pnp_rms_minus_iterative_px_max"] = float(np.max(gaps))
    res["pnp_sets"] = len(sets)
    return res


def run_bench(cfg: BenchConfig = BenchConfig(), spec: PadSpec | None = None, camera: Camera | None = None,
              progress: bool = True) -> dict:
    from nestedtag.detect import Detector

    spec = spec or PadSpec.nested()
    camera = camera or Camera.default()
    frames = bench_frames(spec, camera, cfg)
    raw = AprilTagDetector()
    det = Detector(spec, camera)
    # warm both (texture caches, allocator pools)
    for f in frames[:4]:
        raw.detect(f.image)
        det.detect(f.image)
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc="bench", unit="frame", leave=False)
    n_layers = len(spec.layers)
    rows = []
    for f in it:
        t0 = time.perf_counter()
        raw_dets = raw.detect(f.image)
        t_raw = time.perf_counter() - t0
        det.reset()  # frames are independent views: no prior pose
        t0 = time.perf_counter()
        res = det.detect(f.image)
        t_det = time.perf_counter() - t0
        raw_ids = {d.id for d in raw_dets}
        rows.append({
            "f": f, "t_raw": t_raw, "t_det": t_det, "stages": res.timings_ms,
            "raw_layers": [spec.layers[k].tag_id in raw_ids for k in range(n_layers)],
            "our_layers": [res.layer(k) is not None for k in range(n_layers)],
            "pose_t": None if res.pose is None else res.pose.t_cp,
            "pose_layers": () if res.pose is None else res.pose.layers,
            "peer_t": _peer_pose(spec, camera, raw_dets),
        })
    raw.close()
    det.close()
    # libapriltag alone with the detector's settings, on the same frames: how much of the
    # difference to the raw peer is the decoder's contrast floor and how much the rest
    from nestedtag.detect import DetectorConfig

    tuned = AprilTagDetector(DetectorConfig().apriltag)
    for r in rows:
        t0 = time.perf_counter()
        tuned.detect(r["f"].image)
        r["t_tuned"] = time.perf_counter() - t0
    tuned.close()

    def range_err(t_est, f):
        return float(np.linalg.norm(t_est) - np.linalg.norm(f.t_cp)) / float(np.linalg.norm(f.t_cp)) * 100

    def pos_err(t_est, f):
        return float(np.linalg.norm(t_est - f.t_cp)) / float(np.linalg.norm(f.t_cp)) * 100

    both = [r for r in rows if r["pose_t"] is not None and r["peer_t"] is not None]
    multi = [r for r in both if len(r["pose_layers"]) >= 2]

    def stats(sel, key, fn):
        v = np.abs([fn(r[key], r["f"]) for r in sel])
        return (float(np.median(v)), float(np.percentile(v, 95))) if len(v) else (float("nan"),) * 2

    out = {
        "frames": len(rows), "seed": cfg.seed, "image": f"{camera.width}x{camera.height}",
        "detect_ms": _median_ms([r["t_det"] for r in rows]),
        "apriltag_ms": _median_ms([r["t_raw"] for r in rows]),
        "detect_ms_noisy": _median_ms([r["t_det"] for r in rows if r["f"].degraded]),
        "apriltag_ms_noisy": _median_ms([r["t_raw"] for r in rows if r["f"].degraded]),
        "stage_ms": {k: float(np.median([r["stages"][k] for r in rows])) for k in rows[0]["stages"]},
    }
    out["ratio"] = out["detect_ms"] / out["apriltag_ms"]
    out["fps_noisy"] = 1e3 / out["detect_ms_noisy"]
    out["apriltag_tuned_min_white_black_diff"] = DetectorConfig().apriltag.min_white_black_diff
    out["apriltag_tuned_ms"] = _median_ms([r["t_tuned"] for r in rows])
    out["apriltag_tuned_ms_noisy"] = _median_ms([r["t_tuned"] for r in rows if r["f"].degraded])
    # detection per layer: rate and range, ours and raw; a regression is raw seeing what we miss
    per_layer = []
    for k in range(n_layers):
        hs_raw = [r["f"].height_m for r in rows if r["raw_layers"][k]]
        hs_our = [r["f"].height_m for r in rows if r["our_layers"][k]]
        per_layer.append({
            "layer": k, "id": spec.layers[k].tag_id,
            "raw_frames": len(hs_raw), "our_frames": len(hs_our),
            "raw_range_m": [min(hs_raw), max(hs_raw)] if hs_raw else None,
            "our_range_m": [min(hs_our), max(hs_our)] if hs_our else None,
            "regressions": sum(1 for r in rows if r["raw_layers"][k] and not r["our_layers"][k]),
        })
    out["layers"] = per_layer
    out["pose_frames"] = sum(r["pose_t"] is not None for r in rows)
    out["peer_pose_frames"] = sum(r["peer_t"] is not None for r in rows)
    for name, sel in (("", both), ("_multi", multi)):
        m, p = stats(sel, "pose_t", range_err)
        pm, pp = stats(sel, "peer_t", range_err)
        out[f"range_err_median_pct{name}"], out[f"range_err_p95_pct{name}"] = m, p
        out[f"peer_range_err_median_pct{name}"], out[f"peer_range_err_p95_pct{name}"] = pm, pp
        m, p = stats(sel, "pose_t", pos_err)
        pm, pp = stats(sel, "peer_t", pos_err)
        out[f"pos_err_median_pct{name}"], out[f"pos_err_p95_pct{name}"] = m, p
        out[f"peer_pos_err_median_pct{name}"], out[f"peer_pos_err_p95_pct{name}"] = pm, pp
    out["compared_frames"], out["compared_frames_multi"] = len(both), len(multi)
    out.update(_time_pnp(spec, camera, frames, cfg.pnp_trials))
    return out


def format_report(r: dict) -> str:
    L = []
    L.append(f"nestedtag bench: {r['frames']} frames {r['image']}, heights 0.3-30 m, tilts to 30 deg, "
             f"half blurred + noisy (seed {r['seed']})")
    L.append(f"  detect        {r['detect_ms']:7.2f} ms/frame   raw libapriltag {r['apriltag_ms']:7.2f} ms   "
             f"ratio {r['ratio']:.2f}x (target <= 1.5x)")
    L.append(f"  noisy frames  {r['detect_ms_noisy']:7.2f} ms/frame = {r['fps_noisy']:.0f} frames/s (target >= 60)   "
             f"raw {r['apriltag_ms_noisy']:.2f} ms")
    L.append(f"  libapriltag with the detector's settings (min_white_black_diff "
             f"{r['apriltag_tuned_min_white_black_diff']}): "
             f"{r['apriltag_tuned_ms']:.2f} ms all, {r['apriltag_tuned_ms_noisy']:.2f} ms noisy")
    L.append("  stages (median ms): " + ", ".join(f"{k} {v:.2f}" for k, v in r["stage_ms"].items()))
    L.append("  layer  id   frames ours/raw   range ours (m)     range raw (m)    regressions")
    for x in r["layers"]:
        fr = lambda v: "-" if v is None else f"{v[0]:5.2f}-{v[1]:5.2f}"
        L.append(f"  {x['layer']:5d} {x['id']:3d}   {x['our_frames']:4d}/{x['raw_frames']:<4d}     "
                 f"{fr(x['our_range_m']):>14}   {fr(x['raw_range_m']):>14}   {x['regressions']:5d}")
    L.append(f"  pose on {r['pose_frames']} frames (peer {r['peer_pose_frames']}); compared on "
             f"{r['compared_frames']} ({r['compared_frames_multi']} with >= 2 layers)")
    L.append("                         ours median / p95      peer median / p95   (% of range)")
    for name, label in (("", "all"), ("_multi", ">=2 layers")):
        L.append(f"  range error {label:>10}  {r['range_err_median_pct' + name]:7.3f} / {r['range_err_p95_pct' + name]:7.3f}"
                 f"      {r['peer_range_err_median_pct' + name]:7.3f} / {r['peer_range_err_p95_pct' + name]:7.3f}")
        L.append(f"  position err {label:>9}  {r['pos_err_median_pct' + name]:7.3f} / {r['pos_err_p95_pct' + name]:7.3f}"
                 f"      {r['peer_pos_err_median_pct' + name]:7.3f} / {r['peer_pos_err_p95_pct' + name]:7.3f}")
    if "pnp_us" in r:
        L.append(f"  PnP (4 corners, {r['pnp_sets']} sets): neurodynamic {r['pnp_us']:.1f} us, "
                 f"cv2 ITERATIVE {r['cv2_iterative_us']:.1f} us "
                 f"(ratio {r['pnp_us'] / r['cv2_iterative_us']:.2f}), IPPE_SQUARE {r['cv2_ippe_square_us']:.1f} us; "
                 f"RMS above ITERATIVE's at most {r['pnp_rms_minus_iterative_px_max']:.1e} px")
    return "\n".join(L)

