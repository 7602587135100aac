"""``nestedtag bench``: the detector against its peers on the same seeded frames, same run.

Peers: raw libapriltag (same parameters: decimate 2, one thread) for speed and
detection range; raw libapriltag + ``cv2.solvePnP`` IPPE_SQUARE on the largest
decoded layer for pose accuracy; ``cv2.solvePnP`` ITERATIVE and IPPE_SQUARE on
the same corners for the PnP solver. Every number is measured here; the
ratios are what the targets in the docs are about.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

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
    # 640: the smallest band (< 0.5 m) then holds about 70 frames; at 160 its p95 was its
    # second-worst frame and swung with the seed
    frames: int = 640
    seed: int = 7
    min_height_m: float = 0.3
    max_height_m: float = 30.0
    max_tilt_deg: float = 30.0
    pnp_trials: int = 2000
    # the second pass gives the detector the world's up from the vehicle's attitude (up_c): it
    # is off the pad's normal by the deck's roll/pitch and the attitude's error together, drawn
    # uniformly up to this (a deck in a moderate sea rolls a few degrees)
    up_error_deg: float = 5.0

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
        check_range("BenchConfig", "up_error_deg", self.up_error_deg, 0, 45)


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


def _tilted(n: np.ndarray, max_deg: float, rng) -> np.ndarray:
    """The unit vector n turned by an angle drawn uniformly up to max_deg about a random axis
    perpendicular to it."""
    import cv2

    a = np.cross(n, rng.normal(size=3))
    a /= np.linalg.norm(a)
    return cv2.Rodrigues(a * np.radians(rng.uniform(0, max_deg)))[0] @ n


def _median_ms(ts):
    return float(np.median(ts) * 1e3)


BANDS_M = ((0.0, 0.5), (0.5, 1.5), (1.5, 5.0), (5.0, 15.0), (15.0, float("inf")))
WRONG_RANGE_PCT, WRONG_ROT_DEG = 5.0, 5.0  # a wrong pose: more than 5 % of range or 5 deg off
WORSE_RANGE_PP, WORSE_ROT_DEG = 0.5, 2.0  # a frame where ours is worse than a peer on the same frame
AMBIGUOUS_TWIN_PROB = 0.25  # a pose whose planar twin is at least this likely: the corners do not decide
BOOTSTRAP_DRAWS = 1000


def _errors(R, t, f) -> tuple[float, float]:
    """(range error in % of the true range, rotation error in deg) of a pose against the frame's truth."""
    from nestedtag.geometry.so3 import angle_between

    true = float(np.linalg.norm(f.t_cp))
    return abs(float(np.linalg.norm(t)) - true) / true * 100, float(np.degrees(angle_between(R, f.R_cp)))


def _band_name(lo: float, hi: float) -> str:
    return f"<{hi:g}" if lo == 0 else f">{lo:g}" if hi == float("inf") else f"{lo:g}-{hi:g}"


def _band_stats(rows, key):
    """Per range band and overall: frames with a pose, median / p95 of range and rotation error."""
    out = {}
    for lo, hi in BANDS_M + ((0.0, float("inf")),):
        sel = [r[key] for r in rows if r[key] is not None and lo <= r["range"] < hi]
        name = "all" if (lo, hi) == (0.0, float("inf")) else _band_name(lo, hi)
        e = np.array(sel).reshape(-1, 2)
        out[name] = {"poses": len(sel), "frames": sum(lo <= r["range"] < hi for r in rows),
                     "range_median_pct": float(np.median(e[:, 0])) if len(e) else None,
                     "range_p95_pct": float(np.percentile(e[:, 0], 95)) if len(e) else None,
                     "rot_median_deg": float(np.median(e[:, 1])) if len(e) else None,
                     "rot_p95_deg": float(np.percentile(e[:, 1], 95)) if len(e) else None}
    return out


def _p95_diff_ci(rows, peer, seed) -> dict:
    """Per range band: a 95 % paired bootstrap interval of p95(ours) - p95(peer) range error
    (percentage points) on the frames both solve. A band's p95 is its 3rd-8th worst frame:
    an interval across 0 says the two differ by less than the draw of frames decides."""
    rng = np.random.default_rng([seed, 2])
    out = {}
    for lo, hi in BANDS_M:
        e = np.array([(r["ours"][0], r[peer][0]) for r in rows if lo <= r["range"] < hi]).reshape(-1, 2)
        if len(e) < 10:
            continue
        idx = rng.integers(0, len(e), (BOOTSTRAP_DRAWS, len(e)))
        d = np.percentile(e[idx, 0], 95, axis=1) - np.percentile(e[idx, 1], 95, axis=1)
        out[_band_name(lo, hi)] = [float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))]
    return out


def _timing(spec, camera, cfg, size, n, pyapriltags=None) -> dict:
    """Median ms per frame at one frame size: ours, libapriltag with the detector's settings and
    with its defaults, pyapriltags; on all and on the noisy frames."""
    from nestedtag.detect import Detector, DetectorConfig

    cam = camera if (camera.width, camera.height) == size else camera.scaled_to(*size)
    frames = bench_frames(spec, cam, replace(cfg, frames=n))
    tools = {"detect": Detector(spec, cam).detect,
             "apriltag_tuned": AprilTagDetector(DetectorConfig().apriltag_for(size[0])).detect,
             "apriltag": AprilTagDetector().detect}
    if pyapriltags is not None:
        tools["pyapriltags"] = lambda img: pyapriltags.det.detect(img)
    times = {k: [] for k in tools}
    for f in frames[:2]:
        for fn in tools.values():
            fn(f.image)
    names = list(tools)
    for i, f in enumerate(frames):  # interleaved, each first in turn: a busy machine (or a warm
        # cache) favours none
        for k in names[i % len(names):] + names[:i % len(names)]:
            t0 = time.perf_counter()
            tools[k](f.image)
            times[k].append((time.perf_counter() - t0, f.degraded))
    out = {"frames": n}
    for k, v in times.items():
        out[f"{k}_ms"] = _median_ms([x for x, _ in v])
        out[f"{k}_ms_noisy"] = _median_ms([x for x, d in v if d])
    # and as a flight runs it: one tool alone on frame after frame. Interleaved, each tool runs
    # between others that take 4-5x as long (pyapriltags holds 4.5 GB of tables) and measured
    # slower there (why: a guess, cache). Three passes each, in turn: this VM's speed wanders
    noisy = [f for f in frames if f.degraded]
    alone = {k: [] for k in ("detect", "apriltag_tuned")}
    for _ in range(3):
        for k, ts in alone.items():
            for f in noisy:
                t0 = time.perf_counter()
                tools[k](f.image)
                ts.append(time.perf_counter() - t0)
    for k, ts in alone.items():
        out[f"{k}_ms_noisy_alone"] = _median_ms(ts)
    out["fps_noisy_alone"] = 1e3 / out["detect_ms_noisy_alone"]
    out["ratio_tuned"] = out["detect_ms"] / out["apriltag_tuned_ms"]
    out["fps_noisy"] = 1e3 / out["detect_ms_noisy"]
    p = DetectorConfig().apriltag_for(size[0])
    out["settings"] = f"decimate {p.quad_decimate:g}, {p.nthreads} thread" + ("s" if p.nthreads > 1 else "")
    return out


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
              progress: bool = True, sizes: tuple = ((1920, 1080), (3840, 2160)), size_frames: int = 40,
              pyapriltags: bool | None = None) -> dict:
    """pyapriltags: None runs it when installed (the [bench] extra), False never."""
    from nestedtag.detect import Detector, DetectorConfig

    from .peers import LibapriltagPeer, PyapriltagsPeer

    spec = spec or PadSpec.nested()
    camera = camera or Camera.default()
    frames = bench_frames(spec, camera, cfg)
    peers = [LibapriltagPeer(spec)]
    notes = []
    if pyapriltags is None:
        pyapriltags = PyapriltagsPeer.available()
        if not pyapriltags:
            notes.append("pyapriltags not installed (pip install 'nestedtag[bench]'): its columns are skipped")
    py = PyapriltagsPeer(spec) if pyapriltags else None
    if py is not None:
        peers.append(py)
    det = Detector(spec, camera)
    tuned = AprilTagDetector(DetectorConfig().apriltag)
    for f in frames[:4]:  # warm everything (texture caches, allocator pools)
        det.detect(f.image)
        tuned.detect(f.image)
        for p in peers:
            p(f.image, camera)
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc="bench", unit="frame", leave=False)
    n_layers = len(spec.layers)
    rows = []
    for i, f in enumerate(it):
        det.reset()  # frames are independent views: no prior pose
        if i % 2:  # which of the two runs first alternates: neither gets the warmer cache
            t0 = time.perf_counter()
            tuned.detect(f.image)
            t_tuned = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = det.detect(f.image)
        t_det = time.perf_counter() - t0
        if not i % 2:
            t0 = time.perf_counter()
            tuned.detect(f.image)
            t_tuned = time.perf_counter() - t0
        peer_out = [p(f.image, camera) for p in peers]
        row = {"f": f, "range": float(np.linalg.norm(f.t_cp)), "t_det": t_det, "t_tuned": t_tuned,
               "t_raw": peer_out[0].seconds, "stages": res.timings_ms,
               "raw_layers": [spec.layers[k].tag_id in peer_out[0].ids for k in range(n_layers)],
               "our_layers": [res.layer(k) is not None for k in range(n_layers)],
               "pose_layers": () if res.pose is None else res.pose.layers,
               "ours": None if res.pose is None or not res.pose.good else _errors(res.pose.R_cp, res.pose.t_cp, f),
               "twin_prob": 0.0 if res.pose is None else res.pose.twin_prob}
        for p, o in zip(peers, peer_out):
            row[p.name] = None if o.t_cp is None else _errors(o.R_cp, o.t_cp, f)
            row[f"t_{p.name}"] = o.seconds
        rows.append(row)
    # the same frames again, with the world's up from the vehicle's attitude (untimed)
    rng = np.random.default_rng([cfg.seed, 1])
    for r in rows:
        f = r["f"]
        det.reset()
        res = det.detect(f.image, up_c=_tilted(f.R_cp[:, 2], cfg.up_error_deg, rng))
        r["ours+up"] = None if res.pose is None or not res.pose.good else _errors(res.pose.R_cp, res.pose.t_cp, f)
    det.close()
    tuned.close()
    out = {
        "frames": len(rows), "seed": cfg.seed, "ids": [L.tag_id for L in spec.layers],
        "image": f"{camera.width}x{camera.height}", "notes": notes,
        "detect_ms": _median_ms([r["t_det"] for r in rows]),
        "apriltag_ms": _median_ms([r["t_raw"] for r in rows]),
        "apriltag_tuned_ms": _median_ms([r["t_tuned"] for r in rows]),
        "detect_ms_noisy": _median_ms([r["t_det"] for r in rows if r["f"].degraded]),
        "apriltag_ms_noisy": _median_ms([r["t_raw"] for r in rows if r["f"].degraded]),
        "apriltag_tuned_ms_noisy": _median_ms([r["t_tuned"] for r in rows if r["f"].degraded]),
        "apriltag_tuned_min_white_black_diff": DetectorConfig().apriltag.min_white_black_diff,
        "stage_ms": {k: float(np.median([r["stages"][k] for r in rows if k in r["stages"]]))
                     for k in dict.fromkeys(k for r in rows for k in r["stages"])},
    }
    out["ratio"] = out["detect_ms"] / out["apriltag_ms"]
    out["ratio_tuned"] = out["detect_ms"] / out["apriltag_tuned_ms"]
    out["fps_noisy"] = 1e3 / out["detect_ms_noisy"]
    if py is not None:
        out["pyapriltags_setup_s"] = py.setup_s
        out["pyapriltags_ms"] = _median_ms([r["t_pyapriltags+IPPE"] for r in rows])
    # detection per layer: rate and reach, ours and raw; a regression is raw seeing what we miss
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
    methods = ["ours"] + [p.name for p in peers]
    out["accuracy"] = {m: _band_stats(rows, m) for m in methods}

    def wrong(m):
        return sum(1 for r in rows if r[m] is not None and (r[m][0] > WRONG_RANGE_PCT or r[m][1] > WRONG_ROT_DEG))

    out["wrong_poses"] = {m: wrong(m) for m in methods}
    out["pose_frames"] = {m: sum(r[m] is not None for r in rows) for m in methods}
    # per band, on the frames where both have a pose (a pose only we find is not held against us)
    out["same_frames"] = {}
    for p in peers:
        both = [r for r in rows if r["ours"] is not None and r[p.name] is not None]
        out["same_frames"][p.name] = {"ours": _band_stats(both, "ours"), "peer": _band_stats(both, p.name),
                                      "p95_diff_ci": _p95_diff_ci(both, p.name, cfg.seed)}
    peer = peers[0].name

    def worse(m, than=peer):
        return [i for i, r in enumerate(rows) if r[m] is not None and r[than] is not None
                and (r[m][0] > r[than][0] + WORSE_RANGE_PP or r[m][1] > r[than][1] + WORSE_ROT_DEG)]

    w = worse("ours")
    # the same test the other way round, and how many of our worse frames were a planar twin the
    # corners cannot tell apart (twin_prob >= 0.25): there the pick is a coin flip for both
    out["worse_than_peer"] = {"peer": peer, "frames": len(w), "which": w[:20],
                              "ambiguous": sum(rows[i]["twin_prob"] >= AMBIGUOUS_TWIN_PROB for i in w),
                              "peer_worse": len(worse(peer, "ours"))}
    w = worse("ours+up")
    out["with_up"] = {"up_error_deg": cfg.up_error_deg, "accuracy": _band_stats(rows, "ours+up"),
                      "wrong_poses": wrong("ours+up"),
                      "worse_than_peer": {"peer": peer, "frames": len(w), "which": w[:20]}}
    out["timing"] = {f"{w}x{h}": _timing(spec, camera, cfg, (w, h), size_frames, py) for w, h in sizes}
    out.update(_time_pnp(spec, camera, frames, cfg.pnp_trials))
    return out


_FPS_TARGET = {"1920x1080": 60, "3840x2160": 30}  # issue 13, noisy frames on 2 cores


def format_report(r: dict) -> str:
    L = [f"nestedtag bench: {r['frames']} frames {r['image']}, heights 0.3-30 m, tilts to 30 deg, half blurred + "
         f"noisy (seed {r['seed']}), pad ids {' '.join(map(str, r['ids']))}"]
    L += [f"  note: {n}" for n in r.get("notes", [])]
    L.append(f"  detect        {r['detect_ms']:7.2f} ms/frame   libapriltag with the detector's settings "
             f"(min_white_black_diff {r['apriltag_tuned_min_white_black_diff']}) {r['apriltag_tuned_ms']:.2f} ms   "
             f"ratio {r['ratio_tuned']:.2f}x (target <= 1.5x)")
    L.append(f"                libapriltag's defaults {r['apriltag_ms']:.2f} ms (ratio {r['ratio']:.2f}x)"
             + (f"; pyapriltags {r['pyapriltags_ms']:.2f} ms after {r['pyapriltags_setup_s']:.1f} s of set-up"
                if "pyapriltags_ms" in r else ""))
    L.append(f"  noisy frames  {r['detect_ms_noisy']:7.2f} ms/frame = {r['fps_noisy']:.0f} frames/s (target >= 60)   "
             f"tuned libapriltag {r['apriltag_tuned_ms_noisy']:.2f} ms, defaults {r['apriltag_ms_noisy']:.2f} ms")
    for size, t in r.get("timing", {}).items():
        extra = f", pyapriltags {t['pyapriltags_ms_noisy']:.1f}" if "pyapriltags_ms_noisy" in t else ""
        L.append(f"  {size:>9}     noisy: detect {t['detect_ms_noisy']:.1f} ms = {t['fps_noisy']:.0f} frames/s, tuned "
                 f"libapriltag {t['apriltag_tuned_ms_noisy']:.1f}, defaults {t['apriltag_ms_noisy']:.1f}{extra}; "
                 f"ratio (all) {t['ratio_tuned']:.2f}x ({t['frames']} frames; {t['settings']})")
        if "fps_noisy_alone" in t:
            L.append(f"  {'':>9}     each alone, frame after frame (as in flight): detect {t['detect_ms_noisy_alone']:.1f} "
                     f"ms = {t['fps_noisy_alone']:.0f} frames/s"
                     + (f" (target >= {_FPS_TARGET[size]})" if size in _FPS_TARGET else "") + ", tuned "
                     f"libapriltag {t['apriltag_tuned_ms_noisy_alone']:.1f} ms")
    L.append("  stages (median ms): " + ", ".join(f"{k} {v:.2f}" for k, v in r["stage_ms"].items()))
    L.append("  layer  id   frames ours/raw   reach ours (m)     reach raw (m)    regressions")
    for x in r["layers"]:
        fr = lambda v: "-" if v is None else f"{v[0]:5.2f}-{v[1]:5.2f}"
        L.append(f"  {x['layer']:5d} {x['id']:3d}   {x['our_frames']:4d}/{x['raw_frames']:<4d}     "
                 f"{fr(x['our_range_m']):>14}   {fr(x['raw_range_m']):>14}   {x['regressions']:5d}")
    methods = list(r["accuracy"])
    L.append("  range error % of range (median / p95) and rotation error deg (median / p95), by true range:")
    L.append("    band (m)    " + "".join(f"{m:>34}" for m in methods))
    for band in r["accuracy"]["ours"]:
        cells = []
        for m in methods:
            b = r["accuracy"][m][band]
            cells.append(f"{b['poses']:>4}/{b['frames']:<4}" + (
                f"{b['range_median_pct']:6.3f}/{b['range_p95_pct']:6.3f} {b['rot_median_deg']:5.2f}/{b['rot_p95_deg']:5.1f}"
                if b["poses"] else " " * 25))
        L.append(f"    {band:>10}  " + "".join(f"{c:>34}" for c in cells))
    for peer, sf in r.get("same_frames", {}).items():
        cells = []
        for band, b in sf["ours"].items():
            a, p = b["range_p95_pct"], sf["peer"][band]["range_p95_pct"]
            ci = sf.get("p95_diff_ci", {}).get(band)
            note = "" if a is None or a <= p else " (worse" + (
                f"; difference in [{ci[0]:+.3f}, {ci[1]:+.3f}] pp" if ci else "") + ")"
            cells.append(f"{band} " + ("-" if a is None else f"{a:.3f}/{p:.3f}{note}"))
        L.append(f"  p95 range error %, ours/{peer} on the frames both solve: " + ", ".join(cells))
    L.append("  wrong poses (> 5 % or > 5 deg): " + ", ".join(f"{m} {v}" for m, v in r["wrong_poses"].items()))
    w = r["worse_than_peer"]
    L.append(f"  frames where ours is worse than {w['peer']} (> 0.5 pp of range or > 2 deg): {w['frames']}"
             + (f" {w['which']}" if w["frames"] else "")
             + (f", {w['ambiguous']} of them planar twins the corners cannot tell apart" if w.get("ambiguous") else "")
             + (f"; where it is worse than ours: {w['peer_worse']}" if "peer_worse" in w else ""))
    if "with_up" in r:
        u, w = r["with_up"], r["with_up"]["worse_than_peer"]
        far = lambda acc: acc[">15"]["rot_p95_deg"]
        L.append(f"  with the vehicle's attitude (up_c, the pad up to {u['up_error_deg']:g} deg off level): wrong poses "
                 f"{u['wrong_poses']}, worse than {w['peer']}: {w['frames']}" + (f" {w['which']}" if w["frames"] else "")
                 + (f"; rotation p95 > 15 m {far(u['accuracy']):.1f} deg (without {far(r['accuracy']['ours']):.1f})"
                    if u["accuracy"][">15"]["poses"] and r["accuracy"]["ours"][">15"]["poses"] else ""))
    if "pnp_us" in r:
        L.append(f"  PnP (4 corners, {r['pnp_sets']} sets): neurodynamic {r['pnp_us']:.1f} us, "
                 f"cv2 ITERATIVE {r['cv2_iterative_us']:.1f} us "
                 f"(ratio {r['pnp_us'] / r['cv2_iterative_us']:.2f}), IPPE_SQUARE {r['cv2_ippe_square_us']:.1f} us; "
                 f"RMS above ITERATIVE's at most {r['pnp_rms_minus_iterative_px_max']:.1e} px")
    return "\n".join(L)
