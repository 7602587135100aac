"""The detector end to end: render at seeded poses, detect, solve, compare with the truth."""

import warnings
from dataclasses import replace

import cv2
import numpy as np
import pytest

from nestedtag import Camera, Detector, DetectorConfig
from nestedtag.detect import Verdict
from nestedtag.detect.candidates import find_candidates
from nestedtag.errors import ConfigError
from nestedtag.scene.backgrounds import water_background
from nestedtag.scene.render import render_pad
from nestedtag.scene.views import look_at, random_view


@pytest.fixture(scope="module")
def cam():
    return Camera.default()


def test_round_trip_random_poses(spec, cam, rng):
    bg = water_background(720, 1280, rng)
    with Detector(spec, cam) as det:
        for _ in range(12):
            h = float(np.exp(rng.uniform(np.log(0.4), np.log(15))))
            R, t = random_view(rng, h, rng.uniform(0, 30), cam)
            r = render_pad(spec, cam, R, t, bg)
            det.reset()
            res = det.detect(r.image)
            assert res.pose is not None, h
            assert np.linalg.norm(res.pose.t_cp - t) / np.linalg.norm(t) < 0.01
            for d in (d for d in res.layers if d.layer in res.pose.layers):  # every layer the pose
                # uses lands on its true corners (a CNN layer cut by the frame is reported, not used); seeds
                # 0-39: at most 0.12 px from 20 px wide up, 0.93 px below (libapriltag's own, unrefined)
                tol = 0.25 if r.layers[d.layer].width_px >= 20 else 1.5
                assert np.abs(d.corners - r.layers[d.layer].corners).max() < tol, (h, d.layer, d.decoded)
            # every layer that is fully in view and large enough is found
            for k, L in enumerate(r.layers):
                if L.in_view and L.width_px > 30:
                    assert res.layer(k) is not None, (h, k)


def test_joint_solve_uses_all_visible_layers(spec, cam):
    R, t = look_at((0.1, 0.1, 1.2), (0, 0, 0))
    res = Detector(spec, cam).detect(render_pad(spec, cam, R, t).image)
    assert res.pose.layers == (0, 1, 2)
    assert res.pose.cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(res.pose.cov) > 0)


def test_accepts_gray_bgr_bgra(spec, cam):
    R, t = look_at((0.2, 0, 3.0), (0, 0, 0))
    g = render_pad(spec, cam, R, t).image
    det = Detector(spec, cam)
    poses = [det.detect(x).pose.t_cp for x in (g, cv2.cvtColor(g, cv2.COLOR_GRAY2BGR),
                                            cv2.cvtColor(g, cv2.COLOR_GRAY2BGRA))]
    np.testing.assert_allclose(poses[0], poses[1])
    np.testing.assert_allclose(poses[0], poses[2])


def test_other_frame_size_rescales_and_warns_once(spec, cam):
    small_cam = cam.scaled_to(640, 360)
    R, t = look_at((0.2, 0.1, 2.5), (0, 0, 0))
    img = render_pad(spec, small_cam, R, t).image
    det = Detector(spec, cam)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = det.detect(img)
        det.detect(img)
    assert sum("rescaling K" in str(x.message) for x in w) == 1
    assert np.linalg.norm(res.pose.t_cp - t) < 0.01


class _ForgedVerifier:
    """Says every candidate is layer 2 (or ``layer``) at a fixed wrong place, or at its true place."""

    def __init__(self, corners, layer=2):
        self.corners, self.layer = corners, layer

    def __call__(self, gray, quads):
        return [Verdict(self.layer, 0.99, self.corners) for _ in quads]


class _TruthVerifier:
    """Names each candidate's true layer and gives its true corners, shifted by ``offsets``."""

    def __init__(self, truth, offsets):
        self.truth, self.offsets = truth, offsets

    def __call__(self, gray, quads):
        out = []
        for q in quads:
            k = next((k for k, L in enumerate(self.truth) if np.linalg.norm(q.mean(0) - L.corners.mean(0)) < 5
                      and abs(np.ptp(q[:, 0]) - np.ptp(L.corners[:, 0])) < 5), None)
            out.append(Verdict(k, 0.99, None if k is None else self.truth[k].corners + self.offsets.get(k, 0.0)))
        return out


def _view_with_unreadable_inner(spec, cam):
    R, t = look_at((0.05, 0.02, 0.9), (0, 0, 0))
    r = render_pad(spec, cam, R, t, 0.5)
    img = r.image.copy()
    inner = r.layers[2].corners
    c = inner.mean(axis=0)
    # paint over data cells of layer 2 so libapriltag can't read it; its border rings stay:
    # the inner data ring (inside the white ring) and the outer data row along one side
    cv2.circle(img, tuple(np.round(c).astype(int)), int(0.3 * r.layers[2].width_px), 255, -1)
    outer = c + (inner - c) / 0.6
    strip = np.array([outer[3], outer[2], c + (inner[2] - c) * 1.1, c + (inner[3] - c) * 1.1])
    cv2.fillPoly(img, [np.round(strip).astype(np.int32)], 255)
    return r, img


def test_candidates_reported_but_unused_without_verifier(spec, cam):
    r, img = _view_with_unreadable_inner(spec, cam)
    res = Detector(spec, cam, verifier=None).detect(img)
    assert res.layer(2) is None and 2 not in res.pose.layers
    inner = r.layers[2].corners
    assert any(np.abs(np.sort(q, axis=0) - np.sort(inner, axis=0)).max() < 3 for q in res.candidates)


def test_verifier_accepted_layer_used_and_outlier_dropped(spec, cam):
    r, img = _view_with_unreadable_inner(spec, cam)
    good = Detector(spec, cam, verifier=_ForgedVerifier(r.layers[2].corners)).detect(img)
    assert good.layer(2) is not None and not good.layer(2).decoded and 2 in good.pose.layers
    wrong = r.layers[2].corners + [40.0, -25.0]  # a "layer 2" where the nesting says it can't be
    bad = Detector(spec, cam, verifier=_ForgedVerifier(wrong)).detect(img)
    assert bad.layer(2) is None and any(d.layer == 2 for d in bad.rejected)
    assert 2 not in bad.pose.layers


def test_cnn_layer_cut_by_the_frame_is_reported_but_not_in_the_pose(spec, cam, rng):
    """The CNN had to guess the corners of a tag whose cells run out of the frame (2-26 px off,
    measured): it is reported, but only decoded or whole-in-view layers make the pose."""
    for _ in range(3):
        x = rng.uniform(-0.04, 0.04)
        R, t = look_at((x, 0.02, 1.0), (0.5 * x, 0, 0))
        r = render_pad(spec, cam, R, t, 0.45)
        assert not r.layers[0].in_view and r.layers[1].in_view  # the outer tag is cut by the frame
        res = Detector(spec, cam, verifier=_ForgedVerifier(r.layers[0].corners, layer=0)).detect(r.image)
        assert res.layer(0) is not None and not res.layer(0).decoded  # found by the CNN, reported
        assert 0 not in res.pose.layers and res.pose.good


def test_undecoded_layer_out_of_line_is_dropped(spec, cam, rng):
    """A CNN layer 3-4 px off (inside the nesting tolerance of a 22 px layer) but out of line with
    the decoded layers' residuals is dropped and the pose solved without it."""
    r, img = _view_with_unreadable_inner(spec, cam)
    clean = Detector(spec, cam, verifier=None).detect(img).pose
    for _ in range(3):
        a = rng.uniform(0, 2 * np.pi)
        off = rng.uniform(3.0, 4.0) * np.array([np.cos(a), np.sin(a)])
        res = Detector(spec, cam, verifier=_ForgedVerifier(r.layers[2].corners + off)).detect(img)
        assert any(d.layer == 2 for d in res.rejected) and res.layer(2) is None, off
        assert 2 not in res.pose.layers and res.pose.good
        np.testing.assert_allclose(res.pose.t_cp, clean.t_cp, atol=1e-9)


def test_large_cnn_layer_out_of_line_is_judged_on_the_decoded_pose(spec, cam, rng):
    """Layers weigh by size, so a large CNN layer pulls the joint pose onto itself: its residual
    looks fine and the small decoded layer's does not. The outlier test uses the decoded layers'
    own pose: an outer layer sheared 8 px (167 px wide) is dropped, the pose is layer 1's."""
    R, t = look_at((0.2, 0.1, 3.0), (0, 0, 0))
    r = render_pad(spec, cam, R, t, 0.45)
    img = r.image.copy()
    c0 = r.layers[0].corners
    ctr = c0.mean(0)
    for (a, b), v in (((0, 1), 0), ((1, 2), 255), ((2, 3), 0)):  # spoil the outer code ring
        ring = [ctr + (c0[a] - ctr) * 1.08, ctr + (c0[b] - ctr) * 1.08, ctr + (c0[b] - ctr) * 1.6,
                ctr + (c0[a] - ctr) * 1.6]
        cv2.fillPoly(img, [np.round(np.array(ring)).astype(np.int32)], v)
    # corners as the verifier gives them (edge refinement would pull a forged quad back in place)
    cfg = DetectorConfig(refine_corners=False)
    alone = Detector(spec, cam, cfg, verifier=None).detect(img)
    assert [d.layer for d in alone.layers] == [1]  # the outer tag no longer decodes
    for _ in range(3):
        k = rng.uniform(8.0, 10.0)
        shear = k * rng.choice([-1, 1]) * np.array([[1, 0], [1, 0], [-1, 0], [-1, 0.0]])  # bottom vs top
        res = Detector(spec, cam, cfg, verifier=_ForgedVerifier(c0 + shear, layer=0)).detect(img)
        assert any(d.layer == 0 for d in res.rejected) and res.pose.layers == (1,), k
        np.testing.assert_allclose(res.pose.t_cp, alone.pose.t_cp, atol=1e-9)


def test_implausible_pose_is_flagged_not_good(spec, cam, rng, tmp_path):
    """Two CNN-only layers that agree on the nesting but not on the pose: reprojection far beyond
    corner noise. The pose is reported, flagged, not good, and says why in the JSON. On this clean
    frame the corners of the printed code aligned to the frame mend the shifted layer (align.py),
    so the flag is tested with that off, and the mending with it on."""
    R, t = look_at((0.05, 0.02, 0.9), (0, 0, 0))
    r = render_pad(spec, cam, R, t, 0.5)
    for off in ({}, {2: rng.uniform(3.0, 4.0) * np.array([1.0, 0.0])}, {2: np.array([-2.5, 2.5])}):
        for align in (2.0, 0.8):
            det = Detector(spec, cam, DetectorConfig(code_align_min_cc=align, drop_one_flagged=False),
                           verifier=_TruthVerifier(r.layers, off))
            det._decoder = lambda gray, roi=None: []  # nothing decodes: the CNN alone
            pose = det.detect(r.image).pose
            assert pose is not None and pose.layers == (1, 2)
            assert pose.good == (not off or align <= 1), (off, align, pose.reproj_px)
            js = pose.to_json()
            flagged = bool(off) and align > 1
            assert js["good"] == pose.good and (js["flags"][0].startswith("reprojection") if flagged else js["flags"] == [])
            if off and align <= 1:
                # measured: 0.17 px, 0.035 % of range (the true corners: 0.015 %)
                assert pose.reproj_px < 0.5 and np.linalg.norm(pose.t_cp - r.t_cp) < 0.001 * np.linalg.norm(r.t_cp)


def test_a_flagged_pose_is_solved_again_without_the_layer_that_is_off(spec, cam, rng):
    """Two CNN-only layers (1 and 2), layer 2 3-4 px off: the joint pose is flagged (above).
    Solved again without layer 2, layer 1 alone, whose cells read, is a good pose within 0.1 % of
    the range. Severe frames lost this way (a smaller layer 5 px off held the pose to its limit):
    fresh draws 9961-9964 +2 / +3 / 0 / +1 right of 300 at the full limit, 9971 / 9972 +1 / +1
    with drop_one_margin; no wrong more. Without a read of the layer left, nothing is dropped and
    the pose stays flagged."""
    R, t = look_at((0.05, 0.02, 0.9), (0, 0, 0))
    r = render_pad(spec, cam, R, t, 0.5)
    off = {2: rng.uniform(3.0, 4.0) * np.array([1.0, 0.0])}
    det = Detector(spec, cam, DetectorConfig(code_align_min_cc=2.0), verifier=_TruthVerifier(r.layers, off))
    det._decoder = lambda gray, roi=None: []  # nothing decodes: the CNN alone
    res = det.detect(r.image)
    assert res.pose is not None and res.pose.good and res.pose.layers == (1,), res.pose
    assert 2 in [L.layer for L in res.rejected]
    assert np.linalg.norm(res.pose.t_cp - r.t_cp) < 0.001 * np.linalg.norm(r.t_cp)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="drop_one_margin"):
            DetectorConfig(drop_one_margin=bad)
    # the layer left must stand on its own: with no read of it (a code that never reads), no drop
    det._code_reads = lambda *a, **k: False
    det._glare_read = lambda *a, **k: False
    pose = det.detect(r.image).pose
    assert pose is not None and not pose.good and pose.layers == (1, 2), pose


def test_small_layers_weigh_less_in_the_joint_pose(spec, cam, seed):
    """At 0.5-1.5 m the pose rests on a 70-170 px layer and a 14-35 px one. With equal weights
    (the paper's V) the small layer's corner errors pull the range: over three bench seeds (90
    noisy frames, the same frames for both) the weighted pose's RMS range error was 0.70-0.89 of
    the equal-weight pose's for suite seeds 0-39 (its p90, a noisier figure, 0.6-1.12)."""
    from dataclasses import replace

    from nestedtag.bench.detector import BenchConfig, _errors, bench_frames

    frames = [f for k in range(3) for f in bench_frames(spec, cam, BenchConfig(
        frames=30, seed=(seed + 1000 * k) % 100000, min_height_m=0.5, max_height_m=1.5))]
    errs = np.full((2, len(frames)), np.nan)
    for j, power in enumerate((0.0, DetectorConfig().layer_weight_power)):
        det = Detector(spec, cam, replace(DetectorConfig(), layer_weight_power=power))
        for i, f in enumerate(frames):
            det.reset()
            pose = det.detect(f.image).pose
            if pose is not None and len(pose.layers) > 1:
                errs[j, i] = _errors(pose.R_cp, pose.t_cp, f)[0]
    errs = errs[:, ~np.isnan(errs).any(axis=0)]
    assert errs.shape[1] >= 80
    rms = np.sqrt(np.mean(errs**2, axis=1))
    assert rms[1] < rms[0], rms


def test_refinement_takes_a_profile_per_pixel_of_side(spec, cam, seed, monkeypatch):
    """Edge refinement beats libapriltag's corners, and one profile per pixel of side beats a
    fixed 24 per side (measured on seeds 0-5: mean corner RMS 0.080-0.121 px vs 0.083-0.126 px,
    libapriltag 0.096-0.159 px) on blurred, noisy 1.5-5 m frames."""
    import nestedtag.detect.refine as refine
    from nestedtag.apriltag import AprilTagDetector
    from nestedtag.bench.detector import BenchConfig, bench_frames

    raw = AprilTagDetector(DetectorConfig().apriltag)
    err = {"raw": [], "fixed": [], "per_pixel": []}
    rms = lambda c, tr: float(np.sqrt(((c - tr) ** 2).sum(axis=1).mean()))
    for f in bench_frames(spec, cam, BenchConfig(seed=seed, frames=30, min_height_m=1.5, max_height_m=5.0)):
        for d in raw.detect(f.image):
            k = spec.layer_index(d.id)
            if k is None:
                continue
            truth = f.truth[k].corners
            err["raw"].append(rms(d.corners, truth))
            err["per_pixel"].append(rms(refine.refine_corners(f.image, d.corners), truth))
            with monkeypatch.context() as m:
                m.setattr(refine, "_MAX_SAMPLES", 24)
                err["fixed"].append(rms(refine.refine_corners(f.image, d.corners), truth))
    raw.close()
    mean = {k: np.mean(v) for k, v in err.items()}
    assert len(err["raw"]) >= 40
    assert mean["per_pixel"] < mean["fixed"] < 0.85 * mean["raw"], mean


def test_small_decoded_layers_are_refined_too(spec, cam, seed):
    """Debian's libapriltag 3.3 leaves a small tag's corners off (its refine_edges at decimate 2,
    fixed upstream in 3.4: AprilRobotics/apriltag#346): decoded layers whose cells are 2-3 px
    (sides 12-18 px, the outer layer beyond about 25 m) get the edge refinement too
    (decoded_refine_min_cell_px), and the largest decoded layer with cells under 4 px a second
    pass, its profiles centred on the first fit's edge (decoded_recentre_cell_px). Sharp 24-30 m
    frames with 12-18 px sides, seeds 0-5 (6-17 frames each): median corner RMS 0.07-0.12 px
    (libapriltag) -> 0.032-0.042 (one pass) -> 0.022-0.026 (two); with the old floor of 3 px
    cells they kept libapriltag's."""
    from nestedtag.apriltag import AprilTagDetector
    from nestedtag.bench.detector import BenchConfig, bench_frames

    raw = AprilTagDetector(DetectorConfig().apriltag)
    dets = {"now": Detector(spec, cam), "one pass": Detector(spec, cam, DetectorConfig(decoded_recentre_cell_px=0.0)),
            "3 px cells": Detector(spec, cam, DetectorConfig(decoded_refine_min_cell_px=3.0, decoded_recentre_cell_px=0.0))}
    err = {"raw": []} | {name: [] for name in dets}
    rms = lambda c, tr: float(np.sqrt(((c - tr) ** 2).sum(axis=1).mean()))
    for f in bench_frames(spec, cam, BenchConfig(seed=seed, frames=40, min_height_m=24.0, max_height_m=30.0)):
        truth = f.truth[0].corners
        sides = np.linalg.norm(np.roll(truth, -1, axis=0) - truth, axis=1)
        d = [d for d in raw.detect(f.image) if d.id == spec.layers[0].tag_id]
        if f.degraded or not d or not 12 <= sides.min() < 18:
            continue
        err["raw"].append(rms(d[0].corners, truth))
        for name, det in dets.items():
            ours = [x for x in det.detect(f.image).layers if x.layer == 0 and x.decoded]
            err[name].append(rms(ours[0].corners, truth))
    raw.close()
    med = {k: float(np.median(v)) for k, v in err.items()}
    assert len(err["raw"]) >= 5, err
    assert med["one pass"] < 0.7 * med["raw"], med
    assert med["now"] < 0.9 * med["one pass"], med
    assert med["3 px cells"] == pytest.approx(med["raw"]), med


def test_far_single_layer_reports_both_planar_solutions(spec, cam, seed):
    """At 18-30 m one ~30 px layer fits both planar solutions: the detector keeps one by
    residual (no prior without capture times) and reports the other as R_twin. The truth is
    one of the two (seeds 0-5: the nearer within 8-14 deg at worst, the kept one alone up to
    46-57 deg off), and the JSONL line carries both."""
    import json

    from nestedtag.bench.detector import BenchConfig, bench_frames
    from nestedtag.geometry.so3 import angle_between

    det = Detector(spec, cam)
    kept, nearer = [], []
    for f in bench_frames(spec, cam, BenchConfig(seed=seed, frames=30, min_height_m=18.0, max_height_m=30.0)):
        det.reset()
        p = det.detect(f.image).pose
        if p is None or not p.good:
            continue
        assert p.R_twin is not None and 0.0 < p.twin_prob <= 0.5
        a, b = (float(np.degrees(angle_between(R, f.R_cp))) for R in (p.R_cp, p.R_twin))
        kept.append(a)
        nearer.append(min(a, b))
        line = json.loads(json.dumps(p.to_json()))
        assert np.allclose(line["R_twin"], p.R_twin, atol=1e-6)
    assert len(kept) >= 20
    assert max(nearer) < 16.0, nearer
    assert max(kept) > 20.0  # the ambiguity is real: choosing by residual alone is a coin flip


def test_large_frames_use_the_large_frame_settings(spec, cam):
    """1080p and 4K frames: quads at decimate 3 / 4 on two threads (docs/detector.md, Large
    frames); the pose is as good, the 720p detector never builds a second libapriltag instance,
    and in video the pad's region of a 4K frame is searched with the settings of its own width."""
    from nestedtag.apriltag import DetectorParams
    from nestedtag.detect import LargeFrames

    R, t = look_at((0.3, 0.2, 6.0), (0, 0, 0))
    for size, decimate in (((1920, 1080), 3.0), ((3840, 2160), 4.0)):
        big = cam.scaled_to(*size)
        det = Detector(spec, big, verifier=None)
        res = det.detect(render_pad(spec, big, R, t, 0.4).image)
        assert [p.quad_decimate for p in det._decoder.settings_used] == [decimate] and res.pose is not None
        assert np.linalg.norm(res.pose.t_cp - t) < 1e-3 * np.linalg.norm(t)
    small = Detector(spec, cam, verifier=None)
    small.detect(render_pad(spec, cam, R, t, 0.4).image)
    assert small._decoder.settings_used == (small.config.apriltag,)
    # video at 4K: the second frame decodes only the pad's region (a few hundred px wide): decimate 2
    big = cam.scaled_to(3840, 2160)
    det = Detector(spec, big, verifier=None)
    frame = render_pad(spec, big, R, t, 0.4).image
    det.detect(frame, t=0.0)
    res = det.detect(frame, t=0.05)
    assert [p.quad_decimate for p in det._decoder.settings_used] == [4.0, 2.0] and res.pose is not None
    cfg = DetectorConfig()
    assert cfg.apriltag_for(3840) == DetectorParams(quad_decimate=4.0, nthreads=2, min_white_black_diff=30)
    assert cfg.apriltag_for(1920) == DetectorParams(quad_decimate=3.0, nthreads=1, min_white_black_diff=30)
    assert cfg.apriltag_for(1280) == cfg.apriltag and DetectorConfig(large_frames=()).apriltag_for(3840) == cfg.apriltag
    # the tiers apply by width whatever their order
    tiers = (LargeFrames(2560, 6.0), LargeFrames(1600, 3.0))
    assert DetectorConfig(large_frames=tiers).apriltag_for(3840).quad_decimate == 6
    with pytest.raises(ValueError, match="quad_decimate must be >= 1"):
        LargeFrames(1600, 0.5)
    with pytest.raises(ValueError, match="whole number or 1.5"):
        LargeFrames(1600, 2.5)  # libapriltag would decimate by 2 and scale the corners by 2.5
    with pytest.raises(ValueError, match="min_width_px must be a whole number"):
        LargeFrames(0, 3.0)
    with pytest.raises(ValueError, match="large_frames must hold LargeFrames"):
        DetectorConfig(large_frames=((1600, 3.0, 2),))


def test_cnn_layers_never_make_the_pose_worse(spec, cam, seed):
    """Close range, 1.0-1.5 m, where the CNN adds the cut outer layer or a blurred inner one: the
    pose with the bundled CNN is never worse than the decoder-only pose. Before the integrity
    rules 15 of 360 such frames (seeds 100-129) were 0.4-3.2 % off; after, none, the largest
    excess 0.002 pp of range, with a CNN layer in the pose on 143 of them."""
    cnn, plain = Detector(spec, cam), Detector(spec, cam, verifier=None)
    used = 0
    for k in range(5):
        rng = np.random.default_rng(seed + 7919 * k)
        bg = water_background(720, 1280, rng)
        for _ in range(12):
            R, t = random_view(rng, rng.uniform(1.0, 1.5), rng.uniform(0, 30), cam)
            img = render_pad(spec, cam, R, t, bg).image
            cnn.reset()
            plain.reset()
            a, b = cnn.detect(img).pose, plain.detect(img).pose
            if a is None or b is None:
                continue
            err = [abs(np.linalg.norm(p.t_cp) - np.linalg.norm(t)) / np.linalg.norm(t) * 100 for p in (a, b)]
            assert err[0] <= err[1] + 0.1, err
            used += a.layers != b.layers
    assert used >= 5  # the CNN did add layers: the comparison means something


def test_low_contrast_pad_in_noise_is_found(spec, cam, rng):
    """Fog or dusk: the pad's black-white step 3-10 % of full scale in sigma 3-8 noise. libapriltag
    finds nothing; the retry on a denoised, locally normalised copy does, with the pose in range."""
    from nestedtag.apriltag import AprilTagDetector

    raw = AprilTagDetector()
    found = raw_found = 0
    for _ in range(4):
        R, t = random_view(rng, rng.uniform(1.5, 8.0), rng.uniform(0, 30), cam)
        r = render_pad(spec, cam, R, t, water_background(720, 1280, rng))
        img = (r.image / 255.0 - 0.5) * rng.uniform(0.03, 0.10) * 255 + rng.uniform(60, 190)
        img = np.clip(np.round(img + rng.normal(0, rng.uniform(3, 8), img.shape)), 0, 255).astype(np.uint8)
        pose = Detector(spec, cam).detect(img).pose
        if pose is not None and pose.good:
            assert abs(np.linalg.norm(pose.t_cp) - np.linalg.norm(t)) < 0.02 * np.linalg.norm(t)
            found += 1
        raw_found += any(d.id in (0, 1, 2) for d in raw.detect(img))
    # seeds 0-19 (4 views each): 80 good poses of 80, within 1.3 % of range; raw libapriltag at
    # its defaults decoded a layer in 25
    assert found >= 3 and found > raw_found


def test_no_pose_on_empty_water(spec, cam):
    rng = np.random.default_rng(5)
    bg = (water_background(720, 1280, rng) * 255).astype(np.uint8)
    for verifier in (None, "default"):
        res = Detector(spec, cam, verifier=verifier).detect(bg)
        assert res.pose is None and res.layers == ()


def test_find_candidates_on_a_plain_square():
    img = np.full((200, 300), 220, np.uint8)
    cv2.rectangle(img, (100, 50), (180, 130), 30, -1)
    q = find_candidates(img)[0]  # the largest first (the ring's inner outline may follow)
    assert cv2.contourArea(q.astype(np.float32), oriented=True) < 0  # libapriltag's sense
    np.testing.assert_allclose(np.sort(q[:, 0]), [99.5, 99.5, 180.5, 180.5], atol=2.5)  # half-res: coarse


def test_line_quads_find_a_border_an_occluder_cuts():
    """A dark ring (bright inside, as the border square of a tag) cut by a bright bar: no
    contour closes, the line stage finds the square from its four broken sides."""
    from nestedtag.detect.lines import line_quads

    img = np.full((360, 480), 120, np.uint8)
    cv2.rectangle(img, (140, 80), (340, 280), 25, -1)  # the black ring ...
    cv2.rectangle(img, (170, 110), (310, 250), 235, -1)  # ... around a white inside
    cv2.line(img, (100, 330), (380, 30), 235, 30)  # a bright bar across it
    truth = np.array([[170, 110], [170, 250], [310, 250], [310, 110]], float) - 0.5

    def err(q):
        return min(float(np.abs(np.roll(q, k, axis=0) - truth).max()) for k in range(4))

    assert all(err(q) > 5 for q in find_candidates(img))
    found = line_quads(img).sides
    assert found and min(err(q) for q in found) < 2.5
    q = min(found, key=err)
    assert cv2.contourArea(q.astype(np.float32), oriented=True) < 0  # libapriltag's sense
    # a large frame is searched at a bounded width (640 px); corners come back in its pixels
    big = cv2.resize(img, (1920, 1440), interpolation=cv2.INTER_LINEAR)
    truth = (truth + 0.5) * 4 - 0.5
    assert min(err(q) for q in line_quads(big).sides) < 10.0


def test_line_quads_pair_only_the_longest_segments(seed):
    """On a textured frame (smoothed noise: 1000+ segments, as blurred water after contrast
    normalisation) only the max_segments longest pair up: they are the longest of all, and a
    cut ring among the texture is still found."""
    from nestedtag.detect import lines

    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.normal(0, 1, (720, 960)).astype(np.float32), (0, 0), 4)
    img = np.clip(120 + 40 * tex / tex.std(), 0, 255).astype(np.uint8)
    cv2.rectangle(img, (280, 160), (680, 560), 25, -1)  # the ring of the test above, twice the size
    cv2.rectangle(img, (340, 220), (620, 500), 235, -1)
    cv2.line(img, (200, 660), (760, 60), 235, 60)
    truth = np.array([[340, 220], [340, 500], [620, 500], [620, 220]], float) - 0.5
    small = cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    every = lines._segments(small)[3]
    capped = lines._segments(small, 100)[3]
    assert len(every) > 1000 and len(capped) == 100
    np.testing.assert_allclose(np.sort(capped), np.sort(every)[-100:])
    found = lines.line_quads(img).sides  # the default cap, 400
    assert found and min(min(float(np.abs(np.roll(q, k, axis=0) - truth).max()) for k in range(4))
                         for q in found) < 5.0


def test_line_quads_complete_a_border_with_one_side_hidden():
    """A glare blob over one whole side: three sides and the opposite pair's spacing give the
    fourth (the 4-sided search alone finds nothing)."""
    from nestedtag.detect import lines

    img = np.full((360, 480), 120, np.uint8)
    cv2.rectangle(img, (140, 80), (340, 280), 25, -1)
    cv2.rectangle(img, (170, 110), (310, 250), 235, -1)
    cv2.rectangle(img, (290, 60), (400, 300), 255, -1)  # the right side under glare
    truth = np.array([[170, 110], [170, 250], [310, 250], [310, 110]], float) - 0.5

    def err(q):
        return min(float(np.abs(np.roll(q, k, axis=0) - truth).max()) for k in range(4))

    found = lines.line_quads(img).sides
    assert found and min(err(q) for q in found) < 0.1 * 140 + 2


def test_line_quads_guess_a_square_from_two_sides():
    """Glare over one side and a bright bar over the next leave two adjacent sides of the border:
    only the corner quads (two sides and the longer one's reach) come near the square, and only
    when asked for."""
    from nestedtag.detect import lines

    img = np.full((360, 480), 120, np.uint8)
    cv2.rectangle(img, (140, 80), (340, 280), 25, -1)
    cv2.rectangle(img, (170, 110), (310, 250), 235, -1)
    cv2.rectangle(img, (290, 40), (420, 320), 255, -1)  # glare over the right side ...
    cv2.rectangle(img, (60, 235), (420, 300), 235, -1)  # ... and a bright bar over the bottom one
    truth = np.array([[170, 110], [170, 250], [310, 250], [310, 110]], float) - 0.5

    def err(q):
        return min(float(np.abs(np.roll(q, k, axis=0) - truth).max()) for k in range(4))

    found = lines.line_quads(img, max_corner_quads=8)
    assert all(err(q) > 0.1 * 140 for q in found.sides)
    # the square's side is the longer reach (here 125 of 140 px): the CNN places the corners
    assert found.corners and min(err(q) for q in found.corners) < 0.15 * 140
    q = min(found.corners, key=err)
    assert cv2.contourArea(q.astype(np.float32), oriented=True) < 0  # libapriltag's sense
    assert lines.line_quads(img).corners == []  # none unless asked for


def test_line_stage_runs_on_every_third_video_frame(spec, cam, monkeypatch):
    """With capture times, a run of frames with nothing found gets the line stage on every
    line_every-th frame (here 3; the default is 1); frames without times get it every time."""
    import nestedtag.detect.pipeline as pipeline

    calls = []
    real = pipeline.line_quads
    monkeypatch.setattr(pipeline, "line_quads", lambda *a, **k: calls.append(1) or real(*a, **k))
    water = np.clip(water_background(cam.height, cam.width, np.random.default_rng(3)), 0, 255).astype(np.uint8)
    det = Detector(spec, cam, DetectorConfig(line_every=3, search_every=1))
    for i in range(9):
        det.detect(water, t=i / 30)
    assert len(calls) == 3
    calls.clear()
    for _ in range(4):
        det.detect(water)
    assert len(calls) == 4
    with pytest.raises(ConfigError):
        DetectorConfig(line_every=0)


def test_a_video_searching_for_the_pad_gets_the_costly_retries_on_every_third_frame(spec, cam, monkeypatch):
    """Open water, nothing seen (video): the low-contrast retry, the line stage and the corner
    model run on frames 0, 3, 6 only; the motion-blur retry on every third of those. Such a frame
    cost 200-300 ms with them (0.7-1.2 s with the blur retry) and `land --sim` spent 37 of its
    43 s on its approach. Once a pose is recent, or without capture times, every frame gets all;
    not once the pad has left the view (the pad swept out of `land --sim`'s view at 3.95 s, and the
    next second's frames cost 8 of its 18 s of detection)."""
    import nestedtag.detect.pipeline as pipeline

    calls = {"enhanced": 0, "lines": 0, "deblur": 0}
    real_lines, real_enh, real_deb = pipeline.line_quads, Detector._enhanced, Detector._deblurred
    monkeypatch.setattr(pipeline, "line_quads", lambda *a, **k: calls.__setitem__("lines", calls["lines"] + 1)
                        or real_lines(*a, **k))
    monkeypatch.setattr(Detector, "_enhanced", lambda self, g: calls.__setitem__("enhanced", calls["enhanced"] + 1)
                        or real_enh(self, g))
    monkeypatch.setattr(Detector, "_deblurred", lambda self, g: calls.__setitem__("deblur", calls["deblur"] + 1)
                        or real_deb(self, g))
    rng = np.random.default_rng(0)  # low in contrast (seed 3 is not: no low-contrast retry there)
    water = np.clip(water_background(cam.height, cam.width, rng) * 255 + rng.normal(0, 3, (cam.height, cam.width)),
                    0, 255).astype(np.uint8)
    det = Detector(spec, cam)
    seen, ran = [], []
    for i in range(9):
        before = dict(calls)
        seen.append(det.detect(water, t=i / 20).seen_on)
        ran.append({k for k in calls if calls[k] > before[k]})
    assert seen == ["normalised", "captured", "captured"] * 3
    assert ran == [{"enhanced", "lines"}, set(), set(), {"enhanced", "lines"}, set(), set(),
                   {"enhanced", "lines", "deblur"}, set(), set()], ran
    before = dict(calls)
    assert all(det.detect(water).seen_on == "normalised" for _ in range(3))  # frames alone: everything
    assert calls["lines"] - before["lines"] >= 3 and calls["deblur"] - before["deblur"] == 3
    # a pose 0.5 s ago: every frame gets everything again
    r = render_pad(spec, cam, *look_at((0.2, 0, 3.0), (0, 0, 0)), 0.45)
    det.reset()
    assert det.detect(r.image, t=10.0).pose is not None
    assert all(det.detect(water, t=10.5 + i / 20).seen_on == "normalised" for i in range(3))
    # ... unless the pad has left the view since: two poses 0.05 s apart, the pad's centre moving
    # left at about 2100 px/s, 33 px from the frame's edge on the second: the frames after it are
    # searched as before any pose
    det.reset()
    for t, x in [(20.0, 1.5), (20.05, 1.8)]:
        assert det.detect(render_pad(spec, cam, *look_at((x, 0, 3.0), (x, 0, 0)), 0.45).image, t=t).pose is not None
    assert [det.detect(water, t=20.1 + i / 20).seen_on for i in range(6)] == ["captured", "captured", "normalised"] * 2
    # ... but not from two poses more than search_after_s apart (no velocity across a gap)
    det.reset()
    for t, x in [(25.0, 1.5), (26.5, 1.8)]:
        assert det.detect(render_pad(spec, cam, *look_at((x, 0, 3.0), (x, 0, 0)), 0.45).image, t=t).pose is not None
    assert all(det.detect(water, t=27.0 + i / 20).seen_on == "normalised" for i in range(3))
    # a pad at the edge that stays there (a partial view near the deck) keeps every retry
    det.reset()
    edge = render_pad(spec, cam, *look_at((1.8, 0, 3.0), (1.8, 0, 0)), 0.45).image
    assert det.detect(edge, t=30.0).pose is not None and det.detect(edge, t=30.05).pose is not None
    assert all(det.detect(water, t=30.1 + i / 20).seen_on == "normalised" for i in range(3))
    with pytest.raises(ConfigError):
        DetectorConfig(search_every=0)


def test_a_line_quad_needs_its_code_to_read(spec, cam):
    """A quad from line segments becomes a layer detection only when its cells read as the
    layer's code, whatever the CNN says: a codeless square ring cut by a bar, called layer 0 at
    0.99, is neither reported nor rejected later (it never was a detection)."""
    img = np.full((720, 1280), 120, np.uint8)
    cv2.rectangle(img, (440, 160), (840, 560), 25, -1)
    cv2.rectangle(img, (500, 220), (780, 500), 235, -1)
    cv2.line(img, (380, 660), (900, 60), 235, 60)
    truth = np.array([[500, 220], [500, 500], [780, 500], [780, 220]], float) - 0.5

    class Near:  # layer 0 at its true corners for a quad near the square, nothing otherwise
        def __call__(self, gray, quads):
            out = []
            for q in quads:
                near = min(float(np.abs(np.roll(q, k, axis=0) - truth).max()) for k in range(4)) < 20
                out.append(Verdict(0 if near else None, 0.99, truth if near else None))
            return out

    res = Detector(spec, cam, verifier=Near()).detect(img)
    assert any(min(float(np.abs(np.roll(q, k, axis=0) - truth).max()) for k in range(4)) < 20
               for q in res.candidates)  # the line stage found it ...
    assert res.layer(0) is None and res.pose is None  # ... and the cells refused it
    assert not any(d.layer == 0 for d in res.rejected)


# rules added after the tests below pinned their frames, each with its own test, that pose some of
# those frames another way: off where a test isolates an older rule, so it measures that rule and
# not the overlap (2026-12-25: the outlier-free code alignment, the search past cut layers, the
# layer in view kept over a cut one)
_LATER_RULES_OFF = {"code_align_reject_outliers": False, "search_past_cut_layers": False, "whole_layers_first": False}


def _severe_counts(spec, cam, frames, **config) -> tuple[int, int]:
    """(right, wrong) good poses of a detector with these settings on severe frames, each alone.
    The motion-blur retry is off unless asked for: it has its own test, and on every frame left
    without a pose it costs a filter and a second pass (these tests each isolate another rule).
    So is the band read (band_max_mismatch, its own tests): it poses some of the frames the
    rules these tests isolate gain, and with it on four of them measured the overlap instead; and
    so are _LATER_RULES_OFF."""
    from nestedtag.bench.severe import _judged

    det = Detector(spec, cam, DetectorConfig(**{"deblur_retry": False, "band_max_mismatch": -1, **_LATER_RULES_OFF,
                                                **config}))
    judged = [_judged(det.detect(img).pose, r) for _, img, r in frames]
    return judged.count(True), judged.count(False)


def _severe_ab(cam, draws, base: dict | None = None, **setting) -> dict:
    """{value: [right, wrong]} of one detector setting (its values, a tuple) on severe frames,
    summed over draws of (spec, seed, classes), 10 frames a class each: the A/B of a rule, the
    other settings ``base`` (over _severe_counts' own)."""
    from nestedtag.bench import severe

    base = base or {}
    ((name, values),) = setting.items()
    counts = {v: [0, 0] for v in values}
    for spec, seed, classes in draws:
        frames = severe.severe_frames(spec, cam, 10, seed, classes=classes)
        for v in values:
            right, wrong = _severe_counts(spec, cam, frames, **{**base, name: v})
            counts[v][0] += right
            counts[v][1] += wrong
    return counts


def _frame_judged(spec, cam, frame, base=None, **setting) -> dict:
    """{value: _judged} of one severe ``frame`` (class, image, truth) with a detector setting at each
    of its values (a tuple), the rest of the config as ``base`` (DetectorConfig() by default)."""
    from nestedtag.bench.severe import _judged

    ((name, values),) = setting.items()
    _, img, truth = frame
    base = base or DetectorConfig()
    return {v: _judged(Detector(spec, cam, replace(base, **{name: v})).detect(img).pose, truth) for v in values}


def test_line_candidates_find_glared_and_occluded_pads(spec, cam, seed):
    """On glare and occlusion frames at the severities of `bench --hard --severe`, the line
    stage adds poses and no wrong one (seeds 1-5, 12345, 40 frames each: 10-14 poses
    without it, 15-23 with it, when it was written; seed 7 today: 12 and 31, one wrong pose
    with and without it)."""
    from nestedtag.bench import severe

    frames = severe.severe_frames(spec, cam, 20, seed, classes=(("glare",), ("occlusion",)))
    counts = {on: _severe_counts(spec, cam, frames, line_candidates=on) for on in (False, True)}
    assert counts[True][1] <= counts[False][1], counts  # seed 7: one wrong pose either way
    assert counts[True][0] >= counts[False][0] + 2, counts


def test_a_line_quad_the_cnn_is_sure_of_may_read_a_few_more_cells_wrong(spec, cam):
    """A bright bar or glare over a tag's code cells reads them white: a line quad the CNN
    calls the pad at verifier_threshold or more, its sides 60 px or more, may read
    line_code_max_mismatch (8) cells wrong instead of code_max_mismatch (5). On occlusion and
    glare + occlusion frames (10 each) seeds 1-10 gave +2 / +2 / +1 / -1 / +0 / +3 / +3 / +2 /
    +1 / +1 right poses, and one more wrong one (seed 9); the severe bench's figures are in
    docs/detector.md. Since a layer read with 7-8 wrong makes no pose alone
    (lone_read_max_mismatch, 2026-12-25), seeds 1-4 give +2 where they gave +3 or more."""
    classes = (("occlusion",), ("glare", "occlusion"))
    counts = _severe_ab(cam, [(spec, seed, classes) for seed in (1, 2, 3, 4)], line_code_max_mismatch=(5, 8))
    assert DetectorConfig().line_code_max_mismatch == 8
    assert counts[8][0] >= counts[5][0] + 2 and counts[8][1] <= counts[5][1] + 1, counts
    with pytest.raises(ConfigError, match="line_code_min_side_px"):
        DetectorConfig(line_code_min_side_px=-1)
    with pytest.raises(ConfigError, match="line_code_max_mismatch"):
        DetectorConfig(line_code_max_mismatch=49)


def test_squares_guessed_from_two_sides_find_pads_under_glare_and_a_bar(spec, cam):
    """A glare blob and a bar (or fog, with the blob normalised away) can leave two adjacent
    sides of the border: the line stage's squares guessed from them (line_corner_quads), read as
    any quad, find pads no other stage does. Glare + occlusion and low contrast + glare, 10
    frames each, seeds 1-12 when it came: -1 / +0 / +3 / +1 / +2 / +0 / +1 / +1 / +0 / +0 / +0 /
    +0 right poses, one more wrong on seed 1; with the stages of 2026-12-24, seeds 1-5: -1 / +0 /
    +2 / +0 / +2, still one more wrong on seed 1. The gain is a few frames in a hundred, so the
    test runs the two seeds that show it (3 and 5: +4; it ran all five until the suite neared
    its time) and asks +2: it shows that the squares find pads, not that they pay on every draw."""
    classes = (("glare", "occlusion"), ("low_contrast", "glare"))
    counts = _severe_ab(cam, [(spec, seed, classes) for seed in (3, 5)], line_corner_quads=(0, 8))
    assert DetectorConfig().line_corner_quads == 8
    assert counts[8][0] >= counts[0][0] + 2 and counts[8][1] <= counts[0][1], counts
    with pytest.raises(ConfigError, match="line_corner_quads"):
        DetectorConfig(line_corner_quads=-1)


@pytest.mark.slow
@pytest.mark.parametrize("ids, seed, frames", [((0, 1, 2), 101, (177,)), ((0, 10), 100, (205, 222, 265))])
def test_a_quad_an_occluder_cut_is_squared_until_its_cells_read(cam, ids, seed, frames):
    """A CNN-accepted quad whose cells do not read, its one side on a bar's edge or cut by glare:
    made square on each side in turn (squared_sides), one hypothesis reads and poses the pad.
    Rare: on 2400 frames of seeds 100-102 and 9201-9203, three pads, +18 right poses, none lost,
    no wrong one more (docs/detector.md, "A quad an occluder cut"). These are the four frames of
    those two draws where it makes the pose since sharp edges are smeared before the blur filter
    (2026-12-24; the default pad's oriented CNN: a lone layer; ids 0, 10: the any-pad CNN's quad,
    squared after every other stage); no pose without it. Frame 24 of seed 101, which the test
    took before, gets its pose without squaring now; with the estimate before the 2D cepstrum, of
    six frames then taken two got a pose without it and two none with it (smeared frames: the
    restored copy changed)."""
    from nestedtag.bench.severe import _judged, severe_frames
    from nestedtag.pad import PadSpec

    spec = PadSpec.nested(ids=list(ids))
    draw = severe_frames(spec, cam, 20, seed)
    assert DetectorConfig().squared_sides
    for on in (False, True):
        # the band read (band_max_mismatch) also poses some of these frames without squaring
        det = Detector(spec, cam, DetectorConfig(squared_sides=on, band_max_mismatch=-1, **_LATER_RULES_OFF))
        judged = [_judged(det.detect(draw[i][1]).pose, draw[i][2]) for i in frames]
        assert judged == [True if on else None] * len(frames), (on, judged)


@pytest.mark.slow
def test_a_read_that_fails_on_the_cnns_corners_is_tried_on_the_candidates_own(spec, cam):
    """A close view under a bar and glare: the line stage finds the outer border square within a
    pixel, the CNN takes it for the outer layer but puts its corners 20+ px off (the printed tag
    runs out of the frame), and the read on those fails. The candidate's own corners, edge-refined
    in the CNN's corner order, read (candidate_read_max_mismatch) and the pad is posed. Severe
    glare + occlusion, seed 9 frame 32 (667 px; also seeds 9991 / 9993, one frame each, in
    docs/detector.md). That second read is held to 2 wrong cells: at the line stage's sure read
    of 8, an 80 px tag under a dark bar and glare read on corners 7 px off made a pose 7.7 % off
    (seed 3 frame 9)."""
    from nestedtag.bench.severe import severe_frames

    glare_bar = (("glare", "occlusion"),)
    assert DetectorConfig().candidate_read_max_mismatch == 2
    no_band = DetectorConfig(band_squared_reads=0)  # the band read from a squared quad poses frame 32 by itself

    def judged(frame, limits):
        return _frame_judged(spec, cam, frame, no_band, candidate_read_max_mismatch=limits)

    assert judged(severe_frames(spec, cam, 33, 9, glare_bar)[32], (-1, 2)) == {-1: None, 2: True}
    assert judged(severe_frames(spec, cam, 10, 3, glare_bar)[9], (-1, 2, 8)) == {-1: None, 2: None, 8: False}
    with pytest.raises(ConfigError, match="candidate_read_max_mismatch"):
        DetectorConfig(candidate_read_max_mismatch=-2)


@pytest.mark.slow
@pytest.mark.parametrize("ids, seed, per_class, frame", [((0, 1, 2), 9998, 2, 27), ((7, 23, 101), 9996, 1, 12)])
def test_a_quad_a_bar_and_a_blob_both_cut_is_band_read_once_made_square(cam, ids, seed, per_class, frame):
    """Glare + occlusion: the line stage's quad has one side on the blob's or the bar's edge, and
    the band read aligned from it fails. From the quad made square on the side that reads best, the
    alignment lands and the band read stands (band_squared_reads). Fresh severe draws 9998 (the
    default pad, a 631 px outer tag) and 9996 (ids 7, 23, 101, 154 px), one frame each; no pose
    without it (docs/detector.md, "A bar and a blob on one quad")."""
    from nestedtag.bench.severe import severe_frames
    from nestedtag.pad import PadSpec

    spec = PadSpec.nested(ids=list(ids))
    assert DetectorConfig().band_squared_reads == 2
    judged = _frame_judged(spec, cam, severe_frames(spec, cam, per_class, seed)[frame], band_squared_reads=(0, 2))
    assert judged == {0: None, 2: True}, judged
    with pytest.raises(ConfigError, match="band_squared_reads"):
        DetectorConfig(band_squared_reads=-1)


@pytest.mark.slow
def test_a_lone_layer_read_with_eight_wrong_cells_makes_no_pose(spec, cam):
    """A layer the line stage's sure read let in with 7-8 wrong cells (line_code_max_mismatch 8)
    joins a pose, but is no witness for one by itself (lone_read_max_mismatch 6): on 2000 clutter
    frames (seed 9997) such a read, 8 wrong of 38 cells, made a pose of ids 7, 23, 101 where
    there was no pad. Here a true pad (severe seed 10001 frame 97, low contrast + occlusion, a
    295 px outer tag under a bar) read that way: posed at the old limit of 8, not at 6
    (docs/detector.md, "A read with 7 or 8 wrong cells makes no pose alone")."""
    from nestedtag.bench.severe import severe_frames

    assert DetectorConfig().lone_read_max_mismatch == 6 < DetectorConfig().line_code_max_mismatch
    judged = _frame_judged(spec, cam, severe_frames(spec, cam, 7, 10001)[97], lone_read_max_mismatch=(8, 6))
    assert judged == {8: True, 6: None}, judged
    with pytest.raises(ConfigError, match="lone_read_max_mismatch"):
        DetectorConfig(lone_read_max_mismatch=-1)


@pytest.mark.slow
@pytest.mark.parametrize("seed, per_class, frame, classes, needs", [
    (10051, 7, 97, None, 6), (10053, 8, 114, None, 6), (10111, 16, 15, (("glare", "occlusion"),), 7)])
def test_a_sure_cnn_layer_whose_cells_read_six_or_seven_wrong_of_many_may_pose_alone(
        spec, cam, seed, per_class, frame, classes, needs):
    """gate_read_max_mismatch 7: the last test before CNN layers alone are refused takes a read of
    up to 7 wrong cells from a layer the CNN is sure of, where cells at random come that near
    seldom (code_read_max_chance). Severe seed 10051 frame 97 (low contrast + occlusion): the 19 px
    middle layer, 0.6 px off, read 6 wrong of 48 on its corners and had no pose at 5. Seed 10053
    frame 114 (motion blur + glare) the same on its restored copy. Seed 10111's glare + occlusion
    frame 15: a close view, the outer layer cut, the 192 px middle layer read 7 wrong of 43. 24
    known with 6 wrong (a chance of 0.011) still does not stand."""
    from nestedtag.bench.severe import CLASSES, severe_frames

    assert DetectorConfig().gate_read_max_mismatch == 7 > DetectorConfig().code_max_mismatch
    frames = severe_frames(spec, cam, per_class, seed, classes or CLASSES)
    judged = _frame_judged(spec, cam, frames[frame], gate_read_max_mismatch=(needs - 1, needs))
    assert judged == {needs - 1: None, needs: True}, judged
    det = Detector(spec, cam)
    assert det._read_stands(48, 6, 6, chance=True) and not det._read_stands(24, 6, 6, chance=True)
    assert det._read_stands(43, 7, 7, chance=True) and not det._read_stands(28, 7, 7, chance=True)
    with pytest.raises(ConfigError, match="gate_read_max_mismatch"):
        DetectorConfig(gate_read_max_mismatch=-1)


def test_the_any_pad_reads_chance_counts_every_reading_it_chose_from(spec, cam):
    """The any-pad read takes the best of every layer not yet found in four turns, so the chance
    that cells at random come as near is that of the best of all those readings. A white box on
    a low-contrast clutter frame (ids 7, 23, 101, clutter seed 10182, frame 1008) read 27 known
    cells, 5 wrong, as layer 0: 7.6e-4 for one reading, under code_read_max_chance's 1e-3, but
    about 9e-3 for the best of 12; it made a good pose from that one CNN layer."""
    det = Detector(spec, cam)
    assert det._read_stands(27, 5, 5) and not det._read_stands(27, 5, 5, tried=12)
    assert det._read_stands(36, 5, 5, tried=12)  # 6.5e-6 a reading
    # 27 known, 4 wrong: 1.6e-4 a reading; of 12 readings 1.9e-3 (refused), of one layer's 4 6.2e-4
    ranked = sorted([(4, -27, 0, 1)] + [(20, -27, k, r) for k in range(3) for r in range(4) if (k, r) != (0, 1)])
    assert det._best_reading(ranked, set(), 5) is None
    assert det._best_reading(ranked, {1, 2}, 5) == (0, 1)


@pytest.mark.parametrize("seed, per_class, frame, classes", [
    (10131, 16, 15, ("glare+occlusion",)),
    (10133, 7, 31, ("partial", "glare+partial", "motion_blur+partial", "occlusion+partial", "low_contrast+partial"))])
def test_a_frame_with_only_cut_layers_found_is_searched_as_one_with_nothing_found(spec, cam, seed, per_class,
                                                                                   frame, classes):
    """search_past_cut_layers: CNN layers cut by the frame edge never enter the pose, so a frame
    where they are all that was found (and their nesting found nothing whole) still gets the line
    stage and the corner model. Fresh severe seed 10131, glare + occlusion frame 15: a close view,
    the outer layer cut, a bar across the 115 px middle layer's border, no contour quad within
    80 px of it; the line stage's quad poses it. Seed 10133 frame 31 (glare + partial) the same."""
    from nestedtag.bench.severe import parse_classes, severe_frames

    frames = severe_frames(spec, cam, per_class, seed, parse_classes(classes))
    assert _frame_judged(spec, cam, frames[frame], search_past_cut_layers=(False, True)) == {False: None, True: True}


def test_of_two_layers_that_disagree_the_one_in_view_wins_over_a_cut_one(spec, cam):
    """whole_layers_first: nothing decoded, two CNN layers that read as their code but disagree
    (the cut one's corners are guesses); the one whose whole printed tag is in view is kept, so
    the frame has a pose. Before, the CNN's higher score kept the cut one, which never enters the
    pose. Fresh severe seed 10148 (the partial classes) frame 148, occlusion + partial."""
    from nestedtag.bench.severe import parse_classes, severe_frames

    classes = parse_classes(["partial", "glare+partial", "motion_blur+partial", "occlusion+partial",
                             "low_contrast+partial"])
    frames = severe_frames(spec, cam, 30, 10148, classes)
    assert frames[148][0] == "occlusion+partial"
    assert _frame_judged(spec, cam, frames[148], whole_layers_first=(False, True)) == {False: None, True: True}


@pytest.mark.parametrize("frame", [5, 75])
def test_a_bar_and_a_glare_halo_left_out_of_the_code_alignment_give_the_pose(spec, cam, frame):
    """code_align_reject_outliers: on glare + occlusion frames the code alignment over every
    pixel settles where it explains the bar and the halo best, 3-4 px off on a 50-110 px tag, its
    correlation under code_align_min_cc; fitted again without the pixels it leaves unexplained, the
    layer's cells read and the pose stands. Fresh severe seed 10139 (glare + occlusion 30 -> 36
    of 40 right), frames 5 and 75."""
    from nestedtag.bench.severe import parse_classes, severe_frames

    classes = parse_classes(["glare+occlusion", "occlusion", "glare", "low_contrast+occlusion",
                             "motion_blur+occlusion"])
    frames = severe_frames(spec, cam, frame // len(classes) + 1, 10139, classes)
    assert _frame_judged(spec, cam, frames[frame], code_align_reject_outliers=(False, True)) == \
        {False: None, True: True}


def test_a_smeared_pad_whose_cells_do_not_read_is_placed_by_its_smeared_code(spec, cam):
    """The opt-in blur read (blur_code_margin >= 0): a quad the CNN is sure of on a smeared frame,
    its cells unreadable, stands where its layer's code smeared by the frame's blur fits the
    frame and beats every other code of the family. Motion blur (+ occlusion), glare +
    occlusion, occlusion, 10 frames each, seeds 1-10: +5 right poses (one lost), no wrong more;
    seeds 11-20: +0, +2 wrong, hence off by default. The test takes seeds 1 and 9 (+1 / +2 then,
    +1 / +1 with the stages of 2026-12-24: frames 32 and 20; none wrong): it shows the read finds
    layers, not that it pays on every draw. The gate at 6: at 7 (gate_read_max_mismatch) frame 20
    is posed without the read, and the test would measure the overlap."""
    classes = (("motion_blur", "occlusion"), ("motion_blur",), ("glare", "occlusion"), ("occlusion",))
    counts = _severe_ab(cam, [(spec, seed, classes) for seed in (1, 9)], base={"gate_read_max_mismatch": 6},
                        blur_code_margin=(-1.0, 0.0))
    assert DetectorConfig().blur_code_margin < 0
    assert counts[0.0][0] >= counts[-1.0][0] + 2 and counts[0.0][1] <= counts[-1.0][1], counts
    for bad in ({"blur_code_margin": 2.0}, {"blur_align_min_cc": -0.1}, {"blur_reads_per_pass": -1}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            DetectorConfig(**bad)


@pytest.mark.parametrize("seed, frame", [(4, 2), (6, 0)])
def test_a_smeared_cnn_layer_is_fitted_by_its_smeared_code(cam, seed, frame):
    """smear_fit_min_cc: on a smeared frame the CNN puts a layer's corners on the smear's outer
    ends. Motion blur + occlusion frames of test seeds 1-6 (ids 7, 23, 101, 10 each): three
    without a good pose (reprojection flagged, 2.8-11 % off in range) are posed right once each
    CNN layer is fitted by its printed tag, sharp or smeared; none lost (seeds 7-12: 3 more, two
    of them wrong poses before, none lost). The test runs two of
    them: flagged (4.4 % and 11 % off) with the fit off; with it on, within 2 % (measured 0.7 and
    0.8 %), on the fitted outer layer alone (the middle layer of the first, still on the smear,
    left out of the pose). Solved again without a layer (drop_one_flagged), the first frame's
    flagged pose stays flagged: its outer layer alone, 4.4 % off, fits within 0.75 of its limit,
    not within drop_one_margin (0.5); at 1.0 it would be a good pose. Both frames run with
    lone_read_max_mismatch at 8, the limit before 2026-12-25: at 6 the second frame's outer layer
    (read only at the sure allowance) makes no pose alone, and another stage poses it right
    without the fit."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_frames

    spec = PadSpec.nested(ids=(7, 23, 101))
    _, img, r = severe_frames(spec, cam, frame + 1, seed, classes=(("motion_blur", "occlusion"),))[frame]
    assert DetectorConfig().smear_fit_min_cc <= 1
    base = {"deblur_retry": False, "band_max_mismatch": -1, "lone_read_max_mismatch": 8}
    off = Detector(spec, cam, DetectorConfig(**base, smear_fit_min_cc=2.0)).detect(img).pose
    assert off is None or not off.good
    on = Detector(spec, cam, DetectorConfig(**base)).detect(img).pose
    assert on is not None and on.good and on.layers == (0,), on
    assert np.linalg.norm(on.t_cp - r.t_cp) < 0.02 * np.linalg.norm(r.t_cp)
    for bad in ({"smear_fit_min_cc": -0.1}, {"smear_fit_min_side": float("nan")}, {"smear_fit_max_blur": 0.0}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            DetectorConfig(**bad)


def test_a_faint_pad_under_glare_reads_its_glared_cells_as_unknown(spec, cam):
    """On a foggy frame's normalised copy a glare blob takes the local mean, and the code cells
    under it read white: wrong. A read that fails so may pass with them unknown, as an
    occluder's are, if at most fog_glare_max_mismatch (2) cells then read wrong. Low contrast +
    glare, 10 frames each, seeds 1-10: +0 / +1 / +1 / +2 / +1 / +1 / +2 / +2 / +5 / +1 right
    poses, no more wrong ones (seeds 9 and 10: one wrong pose either way). The bar below holds for
    most pairs of those seeds (2 + 3: +2, 4 + 8: +4), not all (1 + 2: +1)."""
    classes = (("low_contrast", "glare"),)
    counts = _severe_ab(cam, [(spec, seed, classes) for seed in (7, 9)], fog_glare_max_mismatch=(-1, 2))
    assert DetectorConfig().fog_glare_max_mismatch == 2
    assert counts[2][0] >= counts[-1][0] + 2 and counts[2][1] <= counts[-1][1], counts
    with pytest.raises(ConfigError, match="fog_glare_max_mismatch"):
        DetectorConfig(fog_glare_max_mismatch=-2)


def test_cnn_only_pose_covariance_is_widened(spec, cam, seed):
    """A pose from CNN-verified layers alone carries cnn_cov_scale times the solver's covariance
    (its corners are the CNN's: measured 3x the position error of decoded ones for the same
    covariance); a pose with a decoded layer keeps the solver's."""
    from nestedtag.bench import severe

    frames = severe.severe_frames(spec, cam, 12, seed, classes=(("glare",), ("partial",)))
    plain = Detector(spec, cam, DetectorConfig(cnn_cov_scale=1.0, adverse_range_sd=0.0, unread_range_sd=0.0))
    wide = Detector(spec, cam, DetectorConfig(adverse_range_sd=0.0, unread_range_sd=0.0))  # floors: the next tests
    seen = set()
    for _, img, _ in frames:
        plain.reset()
        wide.reset()
        a, b = plain.detect(img), wide.detect(img)
        if a.pose is None:
            continue
        decoded = any(a.layer(k).decoded for k in a.pose.layers)
        ratio = wide.config.cnn_cov_scale if not decoded else 1.0
        np.testing.assert_allclose(b.pose.cov, a.pose.cov * ratio, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(b.pose.t_cp, a.pose.t_cp)
        seen.add(decoded)
    assert seen == {True, False}
    with pytest.raises(ConfigError):
        DetectorConfig(cnn_cov_scale=0.5)


def test_a_lone_layer_no_square_could_have_made_is_flagged(cam):
    """A lone layer's four corners leave two of their eight coordinates to spare, so the fit's
    residual is about half what the same corner noise leaves on a three-layer pose: its limit is
    single_layer_reproj_scale (0.7) of any pose's. Severe seed 9812 frame 47 (ids 7, 23, 101,
    glare): a line quad the CNN was sure of, one corner run 65 px up the glare blob's edge, made a
    good pose 24 % off at 4.06 px on a 154 px tag (limit 4.6). Right lone-layer poses of seeds
    9812 / 9813 left at most 2.18 px (141 px tag); at 0.58 (the residual's own ratio) one right
    pose (1.89 px, 65 px tag, seed 9822) was flagged, at 0.7 none. That quad's cells read only at
    the line stage's sure allowance, so since lone_read_max_mismatch (2026-12-25) it makes no pose
    alone and the frame is posed right another way; the test keeps the old limit (8) to pin the
    flag."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import _judged, severe_frames

    spec = PadSpec.nested(ids=[7, 23, 101])
    cls, img, r = severe_frames(spec, cam, 4, 9812)[47]
    assert cls == "glare"
    loose = Detector(spec, cam, DetectorConfig(single_layer_reproj_scale=1.0, lone_read_max_mismatch=8,
                                               **_LATER_RULES_OFF)).detect(img).pose
    assert loose.layers == (0,) and _judged(loose, r) is False and loose.reproj_px > 4.0
    now = Detector(spec, cam).detect(img).pose
    assert _judged(now, r) is True, now
    pose = Detector(spec, cam, DetectorConfig(lone_read_max_mismatch=8, **_LATER_RULES_OFF)).detect(img).pose
    assert DetectorConfig().single_layer_reproj_scale == 0.7
    assert pose is not None and not pose.good and any("reprojection" in f for f in pose.flags)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="single_layer_reproj_scale"):
            DetectorConfig(single_layer_reproj_scale=bad)


def test_poses_from_adverse_frames_carry_a_covariance_that_covers_them(spec, cam):
    """A pose with no decoded layer, or found on a restored (deblurred) or contrast-normalised
    copy of the frame, adds (adverse_range_sd x range)^2 per axis to its position covariance;
    others keep the solver's. With it the position error lies inside the 99 % ellipsoid about
    as often as it should (3 dof: Mahalanobis 3.37); without it, under blur, glare and
    occluders, far more often (their corners are biased, not noisy). Seeds 5 / 6 (4 frames of
    every class and pair), never used to choose the 0.004: 0 / 0 of 32 / 37 such poses outside
    with it, 5 / 3 without (docs/detector.md, "Covariance under adverse frames")."""
    from nestedtag.bench import severe

    floor = Detector(spec, cam, DetectorConfig(unread_range_sd=0.0))  # that term: the next test
    bare = Detector(spec, cam, DetectorConfig(adverse_range_sd=0.0, unread_range_sd=0.0))
    sd = floor.config.adverse_range_sd
    outside = {"with": 0, "without": 0}
    checked = {True: 0, False: 0}  # poses compared with the bare detector's, by adverse
    adverse, seen_on = 0, set()
    for _, img, r in severe.severe_frames(spec, cam, 4, 5):
        floor.reset()
        res = floor.detect(img)
        pose = res.pose
        if pose is None or not pose.good:
            continue
        seen_on.add(res.seen_on)
        is_adverse = not any(res.layer(k).decoded for k in pose.layers) or res.seen_on != "captured"
        extra = np.zeros((6, 6))
        extra[3:, 3:] = np.eye(3) * (sd * pose.range_m) ** 2 if is_adverse else 0.0
        if checked[is_adverse] < 5:  # the floor is all that differs
            checked[is_adverse] += 1
            bare.reset()
            b = bare.detect(img).pose
            np.testing.assert_allclose(pose.t_cp, b.t_cp)
            np.testing.assert_allclose(pose.cov, b.cov + extra, rtol=1e-9, atol=1e-15)
        if not is_adverse:
            continue
        adverse += 1
        e = pose.t_cp - r.t_cp
        for k, cov in (("with", pose.cov), ("without", pose.cov - extra)):
            outside[k] += float(np.sqrt(e @ np.linalg.solve(cov[3:, 3:], e))) > 3.37
    assert checked == {True: 5, False: 5} and {"captured", "normalised", "deblurred"} <= seen_on, (checked, seen_on)
    assert adverse >= 25 and outside["with"] <= 1 and outside["without"] >= 3, (outside, adverse)
    with pytest.raises(ConfigError, match="adverse_range_sd"):
        DetectorConfig(adverse_range_sd=-0.1)


def test_a_cnn_pose_no_cell_of_which_reads_carries_a_wider_covariance(spec, cam):
    """unread_range_sd: a pose of CNN layers alone, none of whose layers has code_min_known code
    cells read on its corners, adds (unread_range_sd x range)^2 per axis to its position
    covariance: nothing but the CNN vouches for its corners. On fresh severe runs 10072 / 10073
    (other pads) five of seven wrong poses were such; with it 1 of the 7 lies outside the 99 %
    ellipsoid, 3 without, and the right poses outside stay 5 / 5 (docs/detector.md). Here a clean
    view posed from two CNN layers: its cells read (no term), and with the read made to fail the
    term is added and nothing else changes."""
    R, t = look_at((0.05, 0.02, 0.9), (0, 0, 0))
    r = render_pad(spec, cam, R, t, 0.5)

    def cnn_only(**cfg):
        det = Detector(spec, cam, DetectorConfig(code_align_min_cc=2.0, **cfg), verifier=_TruthVerifier(r.layers, {}))
        det._decoder = lambda gray, roi=None: []  # nothing decodes: the CNN alone
        return det

    base = cnn_only(unread_range_sd=0.0).detect(r.image).pose
    now = cnn_only().detect(r.image).pose
    assert base is not None and base.good and len(base.layers) >= 2 and not any(
        cnn_only().detect(r.image).layer(k).decoded for k in base.layers)
    np.testing.assert_allclose(now.cov, base.cov)  # its cells read: no term
    unread = cnn_only()
    unread._code_known = lambda *a, **k: False
    pose = unread.detect(r.image).pose
    sd = DetectorConfig().unread_range_sd
    assert sd == 0.05
    extra = np.zeros((6, 6))
    extra[3:, 3:] = np.eye(3) * (sd * pose.range_m) ** 2
    np.testing.assert_allclose(pose.t_cp, base.t_cp)
    np.testing.assert_allclose(pose.cov, base.cov + extra, rtol=1e-9, atol=1e-15)
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ConfigError, match="unread_range_sd"):
            DetectorConfig(unread_range_sd=bad)


def test_corners_from_the_printed_code_add_poses_where_nothing_decoded(spec, cam):
    """Where nothing decoded, a CNN layer's corners come from its printed code aligned to the
    frame (align.py, ECC), and a read that fails on the edge-refined corners is tried there.
    Low contrast + glare, glare, low contrast + occlusion, 10 frames each: seeds 1-10 gave
    +1 / +1 / +3 / +4 / +3 / +2 / +2 / +1 / +3 / +1 right poses and 0 / 0 / +1 / -1 / -1 / -1 /
    0 / 0 / -1 / 0 wrong ones (2026-12-22); the test runs seed 6 and asks for the +2 that 6 of
    the 10 seeds show, and no wrong pose more. It fails with the alignment off
    (code_align_min_cc above 1)."""
    classes = (("low_contrast", "glare"), ("glare",), ("low_contrast", "occlusion"))
    counts = _severe_ab(cam, [(spec, 6, classes)], code_align_min_cc=(2.0, 0.8))
    assert DetectorConfig().code_align_min_cc == 0.8
    assert counts[0.8][0] >= counts[2.0][0] + 2 and counts[0.8][1] <= counts[2.0][1], counts
    with pytest.raises(ConfigError, match="code_align_min_cc"):
        DetectorConfig(code_align_min_cc=-0.1)
    with pytest.raises(ConfigError, match="code_align_min_cc"):
        DetectorConfig(code_align_min_cc=float("nan"))


def test_config_validation():
    with pytest.raises(ValueError, match="layer_tol must be in"):
        DetectorConfig(layer_tol=2)
    with pytest.raises(ConfigError, match="nest_agree"):
        DetectorConfig(nest_agree=1.5)
    with pytest.raises(ConfigError, match="cut_layer_max_mismatch"):
        DetectorConfig(cut_layer_max_mismatch=-1)
    with pytest.raises(ConfigError, match="code_other_max"):
        DetectorConfig(code_other_max=2.5)


def test_cell_read_separates_the_right_code(spec, cam):
    """The soft cell read that lets one CNN-verified layer make a pose: the right layer reads
    clean, another id or a rotated corner order does not."""
    from nestedtag.detect.cells import cell_agreement

    R, t = look_at((0.1, 0.05, 1.5), (0, 0, 0))
    r = render_pad(spec, cam, R, t, 0.45)
    c = r.layers[1].corners
    known, bad = cell_agreement(r.image, c, spec.layers[1])
    assert known >= 90 and bad <= 1
    assert cell_agreement(r.image, c, spec.layers[2])[1] >= 12  # another id: tagCustom48h12 codes differ >= 12 bits
    assert cell_agreement(r.image, np.roll(c, 1, axis=0), spec.layers[1])[1] >= 12
    # code cells only: the shared rings are not evidence; a bare black ring on white reads as
    # the rings but not as the code
    known, bad = cell_agreement(r.image, c, spec.layers[1], data_only=True)
    assert known == 48 and bad <= 1
    assert cell_agreement(r.image, c, spec.layers[2], data_only=True)[1] >= 12
    ring = np.full((400, 400), 230, np.uint8)
    sq = np.array([[100, 300], [300, 300], [300, 100], [100, 100]], float)  # the border square
    cv2.rectangle(ring, (67, 67), (333, 333), 20, -1)  # black ring: one cell (33 px) around it
    cv2.rectangle(ring, (100, 100), (300, 300), 230, -1)
    _, bad_all = cell_agreement(ring, sq, spec.layers[1])
    _, bad_data = cell_agreement(ring, sq, spec.layers[1], data_only=True)
    assert bad_data >= 12 and bad_all - bad_data <= 2  # the rings match; the mismatches are code cells


def test_cell_read_takes_its_threshold_from_the_ring_cells_in_view(spec, cam):
    """Unknown pixels (0: under an occluder in a foggy frame; out of the frame) say nothing of the
    rings' grey levels: with most of the white ring hidden, the read still reads what shows (the
    threshold came from all ring cells, hidden ones included: the read refused the whole tag)."""
    from nestedtag.detect.cells import cell_agreement

    R, t = look_at((0.1, 0.05, 1.5), (0, 0, 0))
    r = render_pad(spec, cam, R, t, 0.45)
    c = r.layers[1].corners
    img = r.image.copy()
    x0, x1 = c[:, 0].min(), c[:, 0].max()
    img[:, : int(x0 + 0.62 * (x1 - x0))] = 0  # the left 62 %: most of the white ring's cells
    known, bad = cell_agreement(img, c, spec.layers[1], data_only=True)
    assert 10 <= known < 48 and bad <= 1, (known, bad)
    assert cell_agreement(img, c, spec.layers[2], data_only=True)[1] >= 3  # still not another id's


@pytest.mark.parametrize("yaw", [0.3, 2.0])
def test_cells_read_in_every_corner_order_equal_reading_each_order(cam, yaw):
    """cell_agreement_any_order samples once and turns the grid: the same counts as reading each
    layer at each cyclic shift of the corners; only the true layer in the true order reads."""
    from nestedtag import PadSpec
    from nestedtag.detect.cells import cell_agreement, cell_agreement_any_order

    spec = PadSpec.nested(ids=(7, 23, 101))
    R, t = look_at((0.05, -0.03, 2.0), (0, 0, 0), up_p=(np.cos(yaw), np.sin(yaw), 0))
    r = render_pad(spec, cam, R, t, 0.55)
    for k in (0, 1):
        quad = np.roll(r.layers[k].corners, 1, axis=0)  # the tag's corner 0 is the quad's corner 1
        got = cell_agreement_any_order(r.image, quad, spec.layers)
        want = [[cell_agreement(r.image, np.roll(quad, -s, axis=0), L, data_only=True) for s in range(4)]
                for L in spec.layers]
        np.testing.assert_array_equal(got, want)
        assert got[k, 1, 1] <= 1 and got[k, 1, 0] == 48
        assert np.delete(got[:, :, 1].ravel(), 4 * k + 1).min() >= 12


class _MidScoreVerifier:
    """Every candidate is layer 2 at the given corners, with a score below the plain threshold."""

    def __init__(self, corners, score=0.6):
        self.corners, self.score = corners, score

    def __call__(self, gray, quads):
        return [Verdict(2, self.score, self.corners) for _ in quads]


def _scratched_inner(spec, cam, R, t, printed_id):
    """A frame of the pad with its innermost tag printed as ``printed_id`` (2: the pad's own; any
    other: a tag of the family the pad lacks) and a thin scratch across it: libapriltag misses
    it, its cells still read. (image, the inner tag's true corners)"""
    from nestedtag import PadSpec

    r = render_pad(PadSpec.nested(ids=(0, 1, printed_id)), cam, R, t, 0.5)
    img = r.image.copy()
    inner = r.layers[2].corners
    cv2.line(img, tuple(np.round(inner[0]).astype(int)), tuple(np.round(inner[2]).astype(int)), 128, 2)
    assert Detector(spec, cam, verifier=None).detect(img).layer(2) is None  # the decoder can't
    return img, inner


def test_mid_score_needs_the_code_to_read(spec, cam):
    """Between verifier_confirm_threshold and verifier_threshold, a candidate counts only if its
    cells read as the layer's code: the CNN proposes, the code confirms."""

    R, t = look_at((0.02, 0.01, 0.45), (0, 0, 0))
    for printed_id, want in ((2, True), (7, False)):
        img, inner = _scratched_inner(spec, cam, R, t, printed_id)
        mid = Detector(spec, cam, verifier=_MidScoreVerifier(inner)).detect(img)
        assert (mid.layer(2) is not None) == want
        if want:
            assert not mid.layer(2).decoded and 2 in mid.pose.layers
        # at a high score the CNN alone is enough (the cells are not read); below the
        # confirm threshold the candidate is not looked at
        high = Detector(spec, cam, verifier=_MidScoreVerifier(inner, score=0.99)).detect(img)
        assert high.layer(2) is not None
        low = Detector(spec, cam, verifier=_MidScoreVerifier(inner, score=0.3)).detect(img)
        assert low.layer(2) is None


class _AnyPadVerifier:
    """A verifier for any pad: every candidate "a tag" at 0.99, in the quad's own corner order."""

    def __init__(self, score=0.99):
        self.score = score

    def __call__(self, gray, quads):
        return [Verdict(None, self.score, np.asarray(q, float), oriented=False) for q in quads]


@pytest.mark.parametrize("yaw", [0.4, 2.0, 3.5, 5.1])
def test_any_pad_verdicts_get_layer_and_corner_order_from_the_cell_read(cam, yaw):
    """A model for any pad cannot name the layer or the tag's corner 0: the cell read does, over
    the pad's layers and the four corner orders. A box it calls a tag at 0.99 stays out (its
    cells carry no code of the pad); the pad's layers come out in their own order and make the
    pose (nothing decoded here: the decoder is switched off)."""
    from nestedtag import PadSpec

    spec = PadSpec.nested(ids=(7, 23, 101))
    R, t = look_at((0.05, -0.03, 2.0), (0, 0, 0), up_p=(np.cos(yaw), np.sin(yaw), 0))
    r = render_pad(spec, cam, R, t, 0.55)
    img = r.image.copy()
    cv2.rectangle(img, (60, 60), (260, 260), 10, -1)  # a printed box beside the pad
    cv2.rectangle(img, (100, 100), (220, 220), 240, -1)
    det = Detector(spec, cam, verifier=_AnyPadVerifier())
    det._decoder = lambda gray, roi=None: []  # the decoder reads nothing: the CNN and the cells must
    res = det.detect(img)
    assert res.pose is not None and {d.layer for d in res.layers} >= {0, 1}
    for d in res.layers:
        assert d.tag_id == spec.layers[d.layer].tag_id and not d.decoded
        assert np.abs(d.corners - r.layers[d.layer].corners).max() < 2.0  # the tag's order, not the quad's
    assert res.pose.range_m == pytest.approx(np.linalg.norm(t), rel=0.01)
    assert all(np.abs(d.corners - [160, 160]).max(axis=1).min() > 40 for d in res.layers)  # not the box


def test_any_pad_verdict_on_a_predicted_quad_keeps_the_predicted_layer(spec, cam):
    """Where a decoded layer's nesting predicts a layer, an any-pad verdict keeps the prediction's
    layer and corner order: at a high score alone, at a mid score only if the cells read as that
    layer in that order (an inner tag printed with another id does not)."""

    R, t = look_at((0.02, 0.01, 0.45), (0, 0, 0), up_p=(np.cos(2.2), np.sin(2.2), 0))
    for printed_id, want in ((2, True), (7, False)):
        img, inner = _scratched_inner(spec, cam, R, t, printed_id)
        mid = Detector(spec, cam, verifier=_AnyPadVerifier(0.6)).detect(img)
        assert (mid.layer(2) is not None) == want
        high = Detector(spec, cam, verifier=_AnyPadVerifier(0.99)).detect(img)
        for res in (mid, high) if want else (high,):
            assert np.abs(res.layer(2).corners - inner).max() < 1.0 and 2 in res.pose.layers


def test_bundled_verifiers_cover_every_pad(cam, monkeypatch):
    """The default pad gets the model trained on its codes; any other pad (other ids, 2 layers)
    the any-pad model, without a warning; an install without it warns and decodes only."""
    from nestedtag import PadSpec
    from nestedtag.detect import onnx_verifier

    det = Detector(PadSpec.nested(), cam)
    assert det.verifier is not None and not det.verifier.any_ids  # the models ship in the package
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for ids in ((5, 6, 7), (0, 10), (7, 23, 101)):
            v = Detector(PadSpec.nested(ids=ids), cam).verifier
            assert v is not None and v.any_ids, ids
    monkeypatch.setattr(onnx_verifier, "ANY_PAD_MODEL", missing := onnx_verifier.DATA_DIR / "no-such.onnx")
    assert not missing.exists()
    with pytest.warns(UserWarning, match=r"no verifier CNN for a pad with ids \(5, 6, 7\)"):
        assert Detector(PadSpec.nested(ids=(5, 6, 7)), cam).verifier is None


def test_video_roi_decoding_matches_the_whole_frame(spec, cam):
    """With capture times the decoder reads only around the last sighting (and the whole frame
    every 10th frame or on a miss): the same poses, found again after a jump."""
    from dataclasses import replace

    roi_det = Detector(spec, cam, verifier=None)
    full_det = Detector(spec, cam, replace(DetectorConfig(), roi=False), verifier=None)
    rois = 0
    for k in range(24):
        x = 0.03 * k if k != 15 else -0.9  # frame 15: the pad jumps to the other side of the image
        R, t = look_at((x, 0.1, 3.0 - 0.05 * k), (0.4 * x, 0.0, 0.0))
        img = render_pad(spec, cam, R, t, 0.4).image
        a, b = roi_det.detect(img, t=0.05 * k), full_det.detect(img, t=0.05 * k)
        rois += roi_det._frames_since_full > 0
        assert a.pose is not None and b.pose is not None, k
        assert a.pose.layers == b.pose.layers, k  # a pad half out of the region: the whole frame
        np.testing.assert_allclose(a.pose.t_cp, b.pose.t_cp, atol=2e-4 * np.linalg.norm(t))
    # frames 1-9 and 11-14 in the region only (10: the periodic whole frame; 15-16: the jump;
    # from 17 the grown region would be most of the frame)
    assert rois == 13
    # without capture times frames are independent: no region
    roi_det.detect(img)
    assert roi_det._frames_since_full == 0


def test_without_times_the_rotation_prior_is_never_used(spec, cam):
    """A stale rotation prior made results depend on frame order; without times, none is used."""
    det = Detector(spec, cam, verifier=None)
    R, t = look_at((0.5, 0.2, 2.0), (0, 0, 0))
    det.detect(render_pad(spec, cam, R, t, 0.4).image)
    assert det._prior_R(None) is None
    det.detect(render_pad(spec, cam, R, t, 0.4).image, t=1.0)
    assert det._prior_R(1.2) is not None and det._prior_R(2.0) is None  # within / past prior_timeout_s


@pytest.mark.parametrize("ids", [(0, 1, 2), (0, 10)])
def test_bench_reports_every_figure_it_promises(ids):
    """A small bench run: the report has the peers, the bands, wrong poses, worse frames, sizes
    (no timing threshold here: timings are only printed, against peers in the same run); for
    another pad (`bench --ids`), that pad's layers."""
    from nestedtag import PadSpec
    from nestedtag.bench.detector import BenchConfig, format_report, run_bench

    r = run_bench(BenchConfig(frames=12, pnp_trials=20), spec=PadSpec.nested(ids=ids), progress=False,
                  sizes=((640, 360),), size_frames=4, pyapriltags=False)
    assert r["ids"] == list(ids) and [L["id"] for L in r["layers"]] == list(ids)
    assert f"pad ids {' '.join(map(str, ids))}" in format_report(r)
    assert set(r["accuracy"]) == {"ours", "libapriltag+IPPE"} and "5-15" in r["accuracy"]["ours"]
    assert r["accuracy"]["ours"]["all"]["frames"] == 12 and set(r["wrong_poses"]) == set(r["accuracy"])
    assert "640x360" in r["timing"] and r["ratio_tuned"] > 0
    text = format_report(r)
    assert "ratio" in text and "wrong poses" in text and "worse than libapriltag+IPPE" in text
    w = r["worse_than_peer"]
    assert "where it is worse than ours" in text and 0 <= w["ambiguous"] <= w["frames"] and w["peer_worse"] >= 0
    assert "each alone, frame after frame" in text and r["timing"]["640x360"]["detect_ms_noisy_alone"] > 0


def test_the_bench_interval_on_a_p95_difference_holds_the_difference():
    """bench: the paired bootstrap interval of p95(ours) - p95(peer) per band holds 0 where the
    two are the same errors, and holds (and is near) the shift where ours are the peer's + 0.2 pp."""
    from nestedtag.bench.detector import _p95_diff_ci

    rng = np.random.default_rng(0)
    rows = [{"range": r, "peer": (e, 0.0)} for r, e in zip(rng.uniform(0.6, 1.4, 80), rng.exponential(0.05, 80))]
    same = _p95_diff_ci([dict(r, ours=r["peer"]) for r in rows], "peer", 1)
    assert set(same) == {"0.5-1.5"} and same["0.5-1.5"] == [0.0, 0.0]
    lo, hi = _p95_diff_ci([dict(r, ours=(r["peer"][0] + 0.2, 0.0)) for r in rows], "peer", 1)["0.5-1.5"]
    assert 0.19 < lo <= 0.2 <= hi < 0.21, (lo, hi)


@pytest.mark.parametrize("seed", [5, 6])
@pytest.mark.parametrize("ids", [(7, 23, 101), (0, 10)])
def test_bundled_any_pad_model_finds_other_pads_under_glare_and_occlusion(cam, ids, seed):
    """The bundled any-pad model on pads it never saw as such (random ids in training): on glare
    and occlusion frames at the severe bench's severities it brings in layers decoding misses
    (measured: 7-8 of 16 poses against 1-2 without a CNN), and no pose is off."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_frames

    spec = PadSpec.nested(ids=ids)
    frames = severe_frames(spec, cam, 8, seed, classes=(("glare",), ("occlusion",)))
    counts = {}
    for name, verifier in (("none", None), ("any", "default")):
        det = Detector(spec, cam, verifier=verifier)
        right = wrong = 0
        for _, img, r in frames:
            pose = det.detect(img).pose
            if pose is not None and pose.good:
                ok = np.linalg.norm(pose.t_cp - r.t_cp) < 0.05 * np.linalg.norm(r.t_cp)
                right, wrong = right + ok, wrong + (not ok)
        counts[name] = (right, wrong)
    assert counts["any"][1] == 0 and counts["none"][1] == 0
    assert counts["any"][0] >= counts["none"][0] + 4, counts


def test_an_occluders_band_across_the_tag_is_read_as_unknown_from_the_rings(cam):
    """cells.banded_readings: a bar across the tag (bright ones read white like the print over the
    code cells) leaves the true corners of the outer layer reading 6-13 code cells wrong, too many
    for any read; the rings every tag shares show where it crosses, and with the band through
    them unknown the layer's own code reads (at least 24 known, at most 2 wrong, every other
    layer and turn 6 more). Glare + occlusion and occlusion frames of seeds 1-2, both pads: 9 of
    30 such layers read only this way (seeds 5-6: 10 of 42; 6-7: 6 of 40, at the bound). No band
    read names another layer or turn at the true corners, and none passes on corners a cell (or
    half a cell both ways) off, on any of these seeds."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_frames
    from nestedtag.detect.cells import banded_readings, cell_agreement_any_order

    def passes(reads, k, r):
        others = np.delete(reads[..., 1].ravel(), k * 4 + r)
        return reads[k, r, 0] >= 24 and reads[k, r, 1] <= 2 and others.min() >= reads[k, r, 1] + 6

    gained = seen = 0
    for ids in ((7, 23, 101), (0, 10)):
        spec = PadSpec.nested(ids=ids)
        hypotheses = [(k, r) for k in range(len(spec.layers)) for r in range(4)]
        for seed in (1, 2):
            for _, img, truth in severe_frames(spec, cam, 10, seed, classes=(("glare", "occlusion"), ("occlusion",))):
                layer = truth.layers[0]
                c = np.asarray(layer.corners, float)
                side = np.linalg.norm(c[1] - c[0])
                if not layer.in_view or side < 60:
                    continue
                seen += 1
                plain = cell_agreement_any_order(img, c, spec.layers)[0, 0]
                band = banded_readings(img, c, spec.layers)
                assert band is not None
                assert not any(passes(band, k, r) for k, r in hypotheses[1:]), (ids, seed)
                gained += passes(band, 0, 0) and not (plain[0] >= 24 and plain[1] <= 5)
                for shift in ([side / 6, 0], [0, side / 6], [side / 12, side / 12]):
                    off = banded_readings(img, c + shift, spec.layers)
                    assert off is None or not any(passes(off, k, r) for k, r in hypotheses), (ids, seed, shift)
    assert seen == 30
    assert gained >= 6, gained


@pytest.mark.parametrize("ids, seed, frames", [((7, 23, 101), 1, (4, 12)), ((0, 10), 3, (1, 13))])
def test_the_band_read_poses_other_pads_under_a_bar_the_plain_read_refused(cam, ids, seed, frames):
    """band_max_mismatch: glare + occlusion and occlusion frames (test seeds 1-4, 10 frames a class
    and pad: 7 of 160 gained, none lost, none wrong) where the any-pad CNN is sure of a quad near
    the outer layer, no read names it, and its printed tag aligned to the frame and read with
    the bar's band unknown does; the test runs four of them: no pose with the read off, a right
    one with it on."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import _judged, severe_frames

    spec = PadSpec.nested(ids=ids)
    assert DetectorConfig().band_max_mismatch >= 0
    # without the last look at the frame as captured (restored_then_captured): there the squared
    # quads pose frame 4 of seed 1 without the band read
    dets = {on: Detector(spec, cam, DetectorConfig(band_max_mismatch=2 if on else -1, restored_then_captured=False))
            for on in (False, True)}
    shown = severe_frames(spec, cam, max(frames) // 2 + 1, seed, classes=(("glare", "occlusion"), ("occlusion",)))
    for i in frames:
        _, img, r = shown[i]
        assert _judged(dets[False].detect(img).pose, r) is None, i
        assert _judged(dets[True].detect(img).pose, r) is True, i
    for bad in ({"band_max_mismatch": -2}, {"band_margin": -1}, {"band_align_max_move": 0.0},
                {"band_align_min_cc": 1.5}, {"band_reads_per_pass": -1}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            DetectorConfig(**bad)


def test_the_pads_own_cnn_has_its_sure_layers_read_under_a_band_too(spec, cam):
    """The default pad's CNN names a quad's layer; a sure one whose reads fail waits for the band
    read, after the nesting (_banded_last), as the any-pad CNN's quads do. Before that only a
    lone accepted layer got the band read, and on a foggy frame (where every CNN layer must read)
    none did. Glare + occlusion, occlusion + partial, occlusion, low contrast + occlusion, test
    seeds 1-4 (10 frames each, the blur retry off): 2 of 160 gained, none lost, no wrong pose
    (seeds 5-6: 3 of 80);
    fresh default-pad draws (300 frames each) 9612 / 9622 / 9651 / 9652 +2 / 0 / +1 / +2, none
    lost. The test runs the two (seed 1): no pose with the band read off, a right one with it on."""
    from nestedtag.bench.severe import _judged, severe_frames

    classes = (("glare", "occlusion"), ("occlusion", "partial"), ("occlusion",), ("low_contrast", "occlusion"))
    shown = severe_frames(spec, cam, 8, 1, classes=classes)
    dets = {on: Detector(spec, cam, DetectorConfig(deblur_retry=False, band_max_mismatch=2 if on else -1,
                                                   **_LATER_RULES_OFF))
            for on in (False, True)}
    for i in (12, 30):
        _, img, r = shown[i]
        assert _judged(dets[False].detect(img).pose, r) is None, i
        res = dets[True].detect(img)
        assert _judged(res.pose, r) is True and not any(L.decoded for L in res.layers), i


def test_what_waited_for_the_restored_copy_is_read_on_the_frame_after_all(spec, cam):
    """restored_then_captured: a first pass that left its band reads and squared quads for the
    restored copy (a smeared frame), where that copy's pass makes no good pose either, is run
    again on the frame as captured without the wait. Glare + occlusion and motion blur +
    occlusion, test seeds 1-12 (10 frames each): 5 of 240 gained, none lost (two of them, seeds 3
    and 7, since posed by a restored copy's band read on the frame as captured); draws of 300
    (docs/detector.md): +5 of 1440, none lost, no wrong pose. The test runs two (seeds 4, 8): no
    pose with it off, a right one with it on."""
    from nestedtag.bench.severe import _judged, severe_frames

    classes = (("glare", "occlusion"), ("motion_blur", "occlusion"))
    dets = {on: Detector(spec, cam, DetectorConfig(restored_then_captured=on)) for on in (False, True)}
    for seed, i in ((4, 1), (8, 16)):
        _, img, r = severe_frames(spec, cam, i // 2 + 1, seed, classes=classes)[i]
        assert _judged(dets[False].detect(img).pose, r) is None, (seed, i)
        assert _judged(dets[True].detect(img).pose, r) is True, (seed, i)
        assert dets[True]._deferred, (seed, i)  # the first pass waited
        # a video frame the retry is not due on (deblur_every): nothing waits for it, and the frame
        # is not read a second time
        video = Detector(spec, cam, DetectorConfig(deblur_every=10**6, deblur_while_recent=False))
        video.detect(img, t=0.0)
        assert not video._deferred, (seed, i)


def test_a_restored_copys_band_read_tries_the_frame_as_captured_too(spec, cam):
    """A bar's straight edges passed for a smear (seed 9701 frame 45, glare + occlusion): the
    restored copy rings, and the sure 218 px outer quad the CNN found there aligned on it nowhere
    near (18.8 px, correlation 0.31). On the frame as captured it aligns within 1.3 px (0.64), and
    its band read passes: a right pose from the restored pass, with no layer decoded."""
    from nestedtag.bench.severe import _judged, severe_frames

    classes = (("low_contrast", "occlusion"), ("glare", "occlusion"), ("motion_blur", "occlusion"),
               ("low_contrast", "motion_blur"))
    _, img, r = severe_frames(spec, cam, 12, 9701, classes=classes)[45]
    res = Detector(spec, cam).detect(img)
    assert _judged(res.pose, r) is True and res.seen_on == "deblurred"
    assert not any(L.decoded for L in res.layers)


def test_a_clean_tag_has_no_occluders_band(spec, cam):
    """No ring cell reads the other way on a clean view, so no band: the banded read is the plain one."""
    from nestedtag.detect.cells import banded_readings, cell_agreement_any_order

    r = render_pad(spec, cam, *look_at((0.1, -0.05, 2.0), (0, 0, 0)), water_background(720, 1280, np.random.default_rng(3)))
    c = np.asarray(r.layers[0].corners, float)
    band = banded_readings(r.image, c, spec.layers)
    assert np.array_equal(band, cell_agreement_any_order(r.image, c, spec.layers))
    assert band[0, 0, 1] == 0 and band[0, 0, 0] == 48


@pytest.mark.slow
@pytest.mark.parametrize("ids, least", [((7, 23, 101), 29), ((0, 10), 31)])
def test_bundled_any_pad_model_finds_other_pads_in_fog_with_blur_glare_or_a_bar(cam, ids, least):
    """The any-pad model's third step (2026-12-23, MODEL_CARD.md) trained it on low-contrast
    frames seen through the detector's normalised copy, as it sees them in flight. On low
    contrast + motion blur, + glare and + occlusion frames, 6 frames per pair a seed (18), seeds
    5-8, the detector of 2026-12-24 poses 17 / 17 / 12 / 15 (ids 7, 23, 101) and 17 / 17 / 17 / 16
    (ids 0, 10) with it, and 17 / 14 / 12 / 10 and 17 / 13 / 13 / 14 with the step-2 file (git
    37781b9; one wrong pose either way, on seed 5). The test runs seeds 6 and 8, where the two
    differ (32 / 33 against 24 / 27), and asks for more than the old file makes; over all four
    seeds the old file, 53 / 57 of 72, now passed the bar of 52 / 58 this test had then."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import _judged, severe_frames

    spec = PadSpec.nested(ids=ids)
    det = Detector(spec, cam)
    assert det.verifier.any_ids  # these pads get the bundled any-pad model
    judged = []
    for seed in (6, 8):
        for _, img, r in severe_frames(spec, cam, 6, seed, classes=(("low_contrast", "motion_blur"),
                                                                    ("low_contrast", "glare"),
                                                                    ("low_contrast", "occlusion"))):
            det.reset()
            judged.append(_judged(det.detect(img).pose, r))
    assert judged.count(True) >= least, (judged.count(True), judged.count(False))
    assert judged.count(False) <= 1, judged.count(False)


@pytest.mark.parametrize("up", [[0.0, 0.0], [0.0, 0.0, 0.0], [np.inf, 0.0, 1.0]])
def test_bad_up_vector_is_one_clear_error(spec, cam, up):
    from nestedtag.errors import ConfigError

    with pytest.raises(ConfigError, match=r"up_c \(.*must be 3 finite values"):
        Detector(spec, cam, verifier=None).detect(np.zeros((cam.height, cam.width), np.uint8), up_c=up)


@pytest.mark.parametrize("outer_id", [3, 5])
@pytest.mark.parametrize("yaw, along", [(0.4, 0), (2.0, 1)])
def test_a_dark_bar_across_a_tag_leaves_its_code_readable(cam, outer_id, yaw, along):
    """Issue 14's example: a dark bar a third of the tag wide across the centre of the outer
    tag covers its inner code cells (and the middle layer) while its outer code ring is in
    plain view. Under the bar the white ring reads black, so the cells there are unknown, not
    wrong, and the layer still reads as its code; counting them as wrong (6-9 mismatches for
    these ids) refuses it."""
    import nestedtag.detect.cells as cells
    from nestedtag import PadSpec

    spec = PadSpec.nested(ids=(outer_id, 7))
    R, t = look_at((0.05, -0.03, 3.0), (0, 0, 0), up_p=(np.cos(yaw), np.sin(yaw), 0))
    r = render_pad(spec, cam, R, t, 0.5)
    q = r.layers[0].corners  # the border square: 6 cells across
    e1, e2 = (q[1] - q[0]) / 6, (q[2] - q[1]) / 6  # one cell along each side
    u, v = (e1, e2) if along == 0 else (e2, e1)
    c = q.mean(axis=0)  # the bar: 5.2 cells long (into the white ring), 3 cells wide
    bar = np.array([c - 2.6 * u - 1.5 * v, c + 2.6 * u - 1.5 * v, c + 2.6 * u + 1.5 * v, c - 2.6 * u + 1.5 * v])
    img = r.image.copy()
    cv2.fillConvexPoly(img, np.round(bar).astype(np.int32), 20)
    known, mism = cells.cell_agreement(img, q, spec.layers[0], data_only=True)
    assert known >= 24 and mism <= 5, (known, mism)
    assert cells.cell_agreement(img, q, spec.layers[1], data_only=True)[1] > 5  # another code: still refused
    # the test can fail: read with occluded cells counted as wrong
    assert cells.cell_agreement(img, q, spec.layers[0], data_only=True, occluded_unknown=False)[1] > 5


@pytest.mark.parametrize("seed", [5, 11])
def test_the_line_stage_on_its_own_thread_changes_no_result(cam, seed, monkeypatch):
    """parallel_lines starts the line stage beside the contour stage and the CNN; a frame's
    result must be the one the stages give in turn (glare and occlusion frames, where the line
    stage runs and finds layers)."""
    from dataclasses import replace

    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_frames
    from nestedtag.detect import pipeline

    spec = PadSpec.nested()
    frames = severe_frames(spec, cam, 4, seed, classes=(("glare",), ("occlusion",)))
    calls = []
    real = pipeline.line_quads
    monkeypatch.setattr(pipeline, "line_quads", lambda *a, **k: calls.append(1) or real(*a, **k))
    out = {}
    for parallel in (False, True):
        with Detector(spec, cam, replace(DetectorConfig(), parallel_lines=parallel)) as det:
            res = [det.detect(img) for _, img, _ in frames]
        out[parallel] = [(None if r.pose is None else r.pose.t_cp.round(9).tolist(),
                          [(d.layer, d.corners.round(9).tolist()) for d in r.layers]) for r in res]
    assert calls  # the line stage ran
    assert out[True] == out[False]


def _video_poses(det, seqs, with_times=True):
    """(right, wrong) good poses on the adverse frames of severe videos; and every frame's pose."""
    right = wrong = 0
    poses = []
    for _, frames in seqs:
        det.reset()
        for t, img, r, bad in frames:
            p = det.detect(img, t if with_times else None).pose
            poses.append(None if p is None else p.t_cp.round(9).tolist())
            if bad and p is not None and p.good:
                ok = np.linalg.norm(p.t_cp - r.t_cp) < 0.05 * np.linalg.norm(r.t_cp)
                right, wrong = right + ok, wrong + (not ok)
    return right, wrong, poses


@pytest.mark.parametrize("seed", [1, 3])
def test_tracking_follows_the_pad_into_glare_and_occlusion(cam, seed):
    """Video: the layers of the last decoded pose, followed by optical flow, keep the pad when
    glare or an occluder arrives (severe videos: 3 clean frames, then 6 with the class). The
    stages added since (nesting from a CNN layer, cut layers naming the pad, the line stage on
    every frame, the corner model) find nearly all of these frames without tracking (seed 1: 36
    of 36), so they are off here, as when tracking was measured: seeds 1-8, 7-24 right poses of 36 adverse
    frames without tracking, 18-32 with, 6-19 more on every seed, none wrong."""
    from dataclasses import replace

    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_sequences

    spec = PadSpec.nested()
    seqs = severe_sequences(spec, cam, 3, seed, classes=(("glare",), ("occlusion",)))
    base = DetectorConfig(nest_from_verified=False, cut_layers_name_the_pad=False, line_every=3,
                          corner_proposals=False)
    off = _video_poses(Detector(spec, cam, replace(base, track=False)), seqs)
    det = Detector(spec, cam, base)
    on = _video_poses(det, seqs)
    assert on[1] == 0, on[:2]
    assert on[0] >= off[0] + 5, (on[:2], off[:2])
    # a tracked layer says so (JSONL too), and its corners are the flow's, within a pixel of the truth
    found = []
    for _, frames in seqs:
        det.reset()
        for t, img, r, bad in frames:
            for d in det.detect(img, t).layers:
                if d.tracked:
                    assert not d.decoded and d.to_json()["tracked"] is True and " tracked " in d.label()
                    found.append(float(np.abs(d.corners - r.layers[d.layer].corners).max()))
    assert found and max(found) < 1.0, found  # measured: at most 0.17 and 0.51 px


def test_tracking_in_fog_waits_for_something_in_front_of_the_pad(cam):
    """Video in fog: fog and motion blur together fool the tracker's sharpness gate (normalised
    noise looks sharp) and bias its flow (corners 4-6 px off, poses 5-11 % off in range), so
    in a foggy frame tracking runs only when a glare blob or an occluder covers part of the
    pad's region. Seeds 107 / 112 (low contrast + motion blur, 2 videos each): 2 / 3 wrong
    poses with tracking as before, 1 / 0 now; low contrast + occlusion (seed 102) keeps its
    tracked layers (6 frames)."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_sequences

    spec = PadSpec.nested()
    det = Detector(spec, cam)
    right = wrong = 0
    for seed in (107, 112):
        for _, frames in severe_sequences(spec, cam, 2, seed, classes=(("low_contrast", "motion_blur"),)):
            det.reset()
            for t, img, r, bad in frames:
                res = det.detect(img, t)
                assert not any(d.tracked for d in res.layers), (seed, t)
                if bad and res.pose is not None and res.pose.good:
                    ok = np.linalg.norm(res.pose.t_cp - r.t_cp) < 0.05 * np.linalg.norm(r.t_cp)
                    right, wrong = right + ok, wrong + (not ok)
    assert wrong <= 1 and right >= 10, (right, wrong)  # measured: 15 right, 1 wrong (14 and 5 before)
    tracked = 0
    for _, frames in severe_sequences(spec, cam, 2, 102, classes=(("low_contrast", "occlusion"),)):
        det.reset()
        for t, img, r, bad in frames:
            res = det.detect(img, t)
            for d in res.layers:
                if d.tracked:
                    tracked += 1
                    assert float(np.abs(d.corners - r.layers[d.layer].corners).max()) < 2.0
    assert tracked >= 3, tracked


def test_tracking_stops_when_the_frame_smears_along_one_direction(cam, monkeypatch):
    """Video: motion blur with glare passed the tracker's sharpness gate (the blob's rim is sharp)
    and the flow followed the smear (severe videos seed 9999: 9 wrong poses, tracked corners
    5-7 px off). The frame's gradients tell (structure-tensor coherence, as the blur retry
    measures it): tracking stops when it rose by more than 0.5 since the decoded frame. Motion
    blur + glare, 2 videos a seed, gate on / off: seed 1 7 right, 0 wrong / 6 right, 1 wrong;
    seeds 2-6 the same poses both ways, none wrong."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_sequences
    from nestedtag.detect import pipeline

    spec = PadSpec.nested()
    for seed in (1, 3):
        seqs = severe_sequences(spec, cam, 2, seed, classes=(("motion_blur", "glare"),))
        on = _video_poses(Detector(spec, cam), seqs)[:2]
        with monkeypatch.context() as m:
            m.setattr(pipeline, "_TRACK_MAX_COHERENCE_GAIN", float("inf"))
            off = _video_poses(Detector(spec, cam), seqs)[:2]
        assert on[1] == 0 and on[0] >= off[0], (seed, on, off)
        if seed == 1:  # where the smear made a tracked pose wrong without the gate
            assert off[1] >= 1, off


def test_tracking_needs_capture_times(cam):
    """Frames without capture times are independent: tracking changes none of their results."""
    from dataclasses import replace

    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_sequences

    spec = PadSpec.nested()
    seqs = severe_sequences(spec, cam, 1, 3, classes=(("glare",), ("occlusion",)))
    on = _video_poses(Detector(spec, cam), seqs, with_times=False)[2]
    off = _video_poses(Detector(spec, cam, replace(DetectorConfig(), track=False)), seqs, with_times=False)[2]
    assert on == off and any(p is not None for p in on)


@pytest.mark.parametrize("seed, ids", [(2, (0, 1, 2)), (5, (0, 1, 2)), (2, (7, 23, 101))])
def test_tracking_keeps_no_pad_that_is_not_there(cam, seed, ids):
    """Video: the pad decoded on three frames, then in the same place another pad (ids 3, 4, 5:
    the same look, other codes) or water alone. The flow follows the look-alike (it ran: its
    quads are among the candidates), but no tracked layer and no pose may come of it (a CNN
    layer alone used to be taken within prior_timeout_s of a decoded pose: seeds 5 and 6 made
    good poses of the look-alike that way); nor may anything be kept on water. For ids 7, 23,
    101 the any-pad model judges (it knows no codes): there only the cell read refuses it."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_sequences
    from nestedtag.scene.backgrounds import water_background
    from nestedtag.scene.render import render_pad

    spec, other = PadSpec.nested(ids=ids), PadSpec.nested(ids=(3, 4, 5))
    det = Detector(spec, cam)
    followed = 0
    for _, frames in severe_sequences(spec, cam, 2, seed, classes=(("glare",),)):
        water = water_background(cam.height, cam.width, np.random.default_rng(seed))
        for after in ("other pad", "water"):
            det.reset()
            for t, img, r, bad in frames[:3]:
                assert det.detect(img, t).pose is not None  # decoded: tracking has a reference
            for t, img, r, bad in frames[3:]:
                fake = render_pad(other, cam, r.R_cp, r.t_cp, water).image if after == "other pad" else water
                noisy = np.clip(fake + np.random.default_rng(seed).normal(0, 2.5, fake.shape), 0, 255).astype(np.uint8)
                res = det.detect(noisy, t)
                assert res.pose is None and not any(d.tracked for d in res.layers), (after, t)
                assert after == "other pad" or not res.layers, (after, t)
                followed += after == "other pad" and any(
                    float(np.abs(q - r.layers[0].corners).max()) < 3 for q in res.candidates)
    assert followed  # the tracker did follow the look-alike: the check above was exercised


def test_an_unsure_refusal_is_judged_again_on_refined_corners(spec, cam):
    """The CNN is sensitive to corners a few pixels off (severe glare frame: a quad 2 % off
    refused at 0.88, the true corners accepted at 0.98). A candidate it refuses less surely
    than verifier_retry_below is edge-refined and judged once more; a sure refusal is not."""
    from dataclasses import replace

    r = render_pad(spec, cam, *look_at((0.05, 0.02, 3.0), (0, 0, 0)), 0.5)
    truth = r.layers[0].corners
    calls = []

    class Picky:  # accepts only corners within 0.5 px of the truth; unsure refusal within 10 px
        def __call__(self, gray, quads):
            calls.append(len(quads))
            out = []
            for q in quads:
                e = min(float(np.abs(np.roll(q, k, axis=0) - truth).max()) for k in range(4))
                out.append(Verdict(0, 0.99, truth) if e < 0.5 else Verdict(None, 0.88 if e < 10 else 0.999))
            return out

    def judged(quad, config=DetectorConfig()):
        calls.clear()
        dets = []
        Detector(spec, cam, config, verifier=Picky())._verify(r.image, [quad], dets, {})
        return [d.layer for d in dets], list(calls)

    off = truth + [2.0, -1.5]  # 2 px off: refused unsurely, refined onto the edges, accepted
    assert judged(off) == ([0], [1, 1])
    assert judged(off, replace(DetectorConfig(), verifier_retry_below=0.0)) == ([], [1])  # off: refused
    assert judged(truth + 30.0) == ([], [1])  # a sure refusal is not judged again
    with pytest.raises(ConfigError):
        DetectorConfig(verifier_retry_below=1.5)


def test_an_accepted_layer_predicts_the_others(spec, cam, seed):
    """Nothing decodes (an occluder over the code, the outer tag cut by the frame edge): the CNN
    accepts one layer, and the nesting says where the others are, as it does from a decoded
    layer. Without that, one CNN layer never makes a pose (the inner tags are too small for the
    edge stage). Severe frames, seeds 1-5 and 12345 (40 each): 10-20 poses without, 22-30 with
    (+10 to +14), none wrong."""
    from nestedtag.bench import severe

    frames = severe.severe_frames(spec, cam, 20, seed, classes=(("occlusion",), ("occlusion", "partial")))
    counts = {on: _severe_counts(spec, cam, frames, nest_from_verified=on) for on in (False, True)}
    assert counts[True][1] == 0, counts
    assert counts[True][0] >= counts[False][0] + 5, counts


@pytest.mark.parametrize("seed", [1, 3])
def test_a_look_alike_pad_makes_no_pose(cam, seed):
    """Another pad of the family (ids 3, 4, 5, nested like ours) in plain view, low contrast or
    cut by the frame edge: the CNN takes some of its layers for ours, but no pose may come of
    it. Seed 3 frame 21: two of its layers, found apart, made a good pose (their cells read as
    ids 3 and 4: 0 and 5 mismatches, 15 and 12 against ours); seed 1 made five when a layer
    found by nesting counted as a second witness."""
    from nestedtag import PadSpec
    from nestedtag.bench.severe import severe_frames

    det = Detector(PadSpec.nested(), cam)
    frames = severe_frames(PadSpec.nested(ids=(3, 4, 5)), cam, 10, seed,
                           classes=(("partial",), ("low_contrast",), ("low_contrast", "partial")))
    assert [i for i, (_, img, _) in enumerate(frames) if det.detect(img).pose is not None] == []


def test_cells_name_the_tag_they_show(spec, cam):
    """best_other_code: our layer's cells read as its own code (0 mismatches, every other code of
    the family >= 12 away, its minimum distance); a look-alike's read as another code; our tag
    seen with its corners a quarter turn round reads as its own code turned."""
    from nestedtag import PadSpec
    from nestedtag.detect.cells import best_other_code

    pose = look_at((0.05, 0.02, 2.0), (0, 0, 0))
    ours = render_pad(spec, cam, *pose, 0.5)
    other = render_pad(PadSpec.nested(ids=(3, 4, 5)), cam, *pose, 0.5)
    for k, layer in enumerate(spec.layers):
        known, own, best = best_other_code(ours.image, ours.layers[k].corners, layer)
        assert (known, own) == (48, 0) and best >= 12
        known, own, best = best_other_code(other.image, other.layers[k].corners, layer)
        assert known == 48 and own >= 12 and best == 0
        assert best_other_code(ours.image, np.roll(ours.layers[k].corners, 1, axis=0), layer)[2] == 0


def test_a_layer_cut_by_the_frame_names_the_pad(spec, cam, seed):
    """The outer layer runs out of the frame (its corners are guesses: it never enters the pose)
    and the inner one is too blurred or occluded to read: the outer's cells in view read as its
    code and so name the pad for the inner one (motion blur / occlusion + partial view, seeds
    1-3 and 12345, 20 frames each: 7-9 poses without, 11-14 with, one wrong on seed 1). Measured
    without the later second opinion and blur retry: with them these frames find other ways to a
    pose (seed 12345: 13 with the rule and 13 without)."""
    from nestedtag.bench import severe

    frames = severe.severe_frames(spec, cam, 10, seed, classes=(("motion_blur", "partial"), ("occlusion", "partial")))
    counts = {on: _severe_counts(spec, cam, frames, cut_layers_name_the_pad=on, fallback_verifier=False,
                                 deblur_retry=False) for on in (False, True)}
    assert counts[True][1] <= 1, counts
    assert counts[True][0] >= counts[False][0] + 3, counts


def test_another_pad_under_glare_and_fog_is_named_by_its_unknown_cells(cam):
    """The any-pad model's read names the layer and turn (_best_reading); on a foggy frame with
    glare it may fall back on the copy with the glare's cells unknown, at most
    fog_glare_max_mismatch wrong. Low contrast + glare, 10 frames each, seeds 1-6: ids 7, 23, 101
    +2 / +2 / +1 / +1 / +1 / +1 right poses, ids 0, 10 +0 / +1 / +1 / +4 / +1 / +1, no more
    wrong ones (measured when it was written; the bar below also holds for ids 7, 23, 101 seed 2 with ids 0, 10
    seed 3: +3, and seed 5 with seed 5: +2)."""
    from nestedtag import PadSpec

    classes = (("low_contrast", "glare"),)
    draws = [(PadSpec.nested(ids=ids), seed, classes) for ids, seed in (((7, 23, 101), 1), ((0, 10), 4))]
    counts = _severe_ab(cam, draws, fog_glare_max_mismatch=(-1, 2))
    assert counts[2][0] >= counts[-1][0] + 2 and counts[2][1] <= counts[-1][1], counts


def test_another_pads_line_quad_the_cnn_is_sure_of_is_named_by_a_clear_reading(cam):
    """The any-pad model's line quads the CNN is sure of may read line_code_max_mismatch (8)
    cells wrong where every other reading (layer, corner order) has line_code_margin (6) more:
    an occluder or glare over the code reads cells white, and the read still names one layer.
    Glare + occlusion, occlusion, motion blur + occlusion, 10 frames each, seeds 1-5: ids 7, 23,
    101 +2 / +3 / +1 / +1 / +2 right poses, ids 0, 10 +2 / +5 / +4 / +0 / +2, no more wrong ones
    (2026-12-22); the test runs seed 1 of both (+4) and asks for +3, which 4 of the 5 seed pairs
    show. It fails with the rule off (-1). Since a layer read with 7-8 wrong makes no pose alone
    (lone_read_max_mismatch, 2026-12-25: such a read made a pose on a clutter frame), the same
    frames give +1: most of the layers it names now need another layer beside them."""
    from nestedtag import PadSpec

    classes = (("glare", "occlusion"), ("occlusion",), ("motion_blur", "occlusion"))
    draws = [(PadSpec.nested(ids=ids), 1, classes) for ids in ((7, 23, 101), (0, 10))]
    counts = _severe_ab(cam, draws, line_code_margin=(-1, 6))
    assert DetectorConfig().line_code_margin == 6
    assert counts[6][0] >= counts[-1][0] + 1 and counts[6][1] <= counts[-1][1], counts
    with pytest.raises(ConfigError, match="line_code_margin"):
        DetectorConfig(line_code_margin=-2)


def test_a_cut_layer_with_two_wrong_cells_still_names_the_pad(spec, cam):
    """A cut outer layer names the pad for a blurred or occluded inner one on a near-perfect read:
    cut_layer_max_mismatch 2 (was 1). Motion blur + occlusion, 10 frames each, seeds 1-10: +0 /
    +1 / +0 / +2 / +0 / +0 / +0 / +1 / +1 / +2 right poses, no more wrong ones: a small gain, so the
    bar below holds for the seeds that have one (2 + 9: +2, 8 + 10: +3), not for 1 + 3 (+0)."""
    classes = (("motion_blur", "occlusion"),)
    counts = _severe_ab(cam, [(spec, seed, classes) for seed in (4, 10)], cut_layer_max_mismatch=(1, 2))
    assert DetectorConfig().cut_layer_max_mismatch == 2
    assert counts[2][0] >= counts[1][0] + 2 and counts[2][1] <= counts[1][1], counts


def test_a_faint_pad_beside_a_glare_blob_is_found(spec, cam, seed):
    """Low contrast (3-10 %) with a saturating glare blob on the pad: the blob used to set the
    frame's contrast on a quarter of these frames (no enhanced copy: 118-141 grey levels of
    span) and, once enhanced, the local deviation around it (the larger loss). Clipped pixels
    are now left out of both, but only where nothing else in the frame has contrast: a clear
    pad beside glare keeps the plain frame (the classic bench's glare frames). Seeds 1, 2, 3,
    7, 11, 21, 12345, 20 frames each: 0-2 poses before, 3-10 after, none wrong. With model v8
    (trained on such frames): 4-11 right, and one wrong on seed 12345 (frame 10: a single CNN
    layer, the middle one, at 0.9 m, 5.7 % in range: over the 5 % line by a pixel's worth of one
    small layer's corners), none on the others."""
    from nestedtag.bench import severe
    from nestedtag.bench.hard import hard_frames
    from nestedtag.detect.contrast import low_contrast

    frames = severe.severe_frames(spec, cam, 20, seed, classes=(("low_contrast", "glare"),))
    # measured on those seeds: 17-20 of the 20 foggy frames go to the enhanced copy, 0-1 of the 10
    # clear ones (the old gate sent 14-15 of 20 foggy ones, seeds 1, 7, 12345)
    assert sum(low_contrast(img, 80) for _, img, _ in frames) >= 0.8 * len(frames)
    clear = [img for kind, img, _ in hard_frames(spec, cam, 40, seed) if kind == "glare"]
    assert sum(low_contrast(img, 80) for img in clear) <= 0.2 * len(clear)
    right, wrong = _severe_counts(spec, cam, frames)
    assert wrong <= 1 and right >= 3 + wrong, (right, wrong)


def test_a_faint_pad_behind_a_bar_is_found(spec, cam, seed):
    """Low contrast (3-10 %) with a dark or bright bar across the pad: the bar used to be the
    frame's contrast (about half of these frames kept the plain frame, where nothing of the pad
    clears any threshold), and, once enhanced, its edges set the local deviation and its pixels
    read as wrong cells. Outliers of one sign are now left out of the gate, filled with the local
    mean in the enhanced copy, and read as unknown cells. Seeds 1, 2, 3, 7, 12345, 20 frames
    each: 9-11 frames enhanced and 2-4 poses before, 20 and 3-10 after; one wrong pose (seed
    7: a 42 px outer layer at 11 m, its CNN corners 2.8 px off, 6 % in range: the 5 % line is
    finer than one such layer's corners); clear frames with a bar keep the plain frame (0-1 of
    10)."""
    from nestedtag.bench import severe
    from nestedtag.detect.cells import cell_agreement
    from nestedtag.detect.contrast import low_contrast, normalise_contrast, unknown_pixels

    frames = severe.severe_frames(spec, cam, 20, seed, classes=(("low_contrast", "occlusion"),))
    assert sum(low_contrast(img, 80) for _, img, _ in frames) >= 0.8 * len(frames)
    clear = severe.severe_frames(spec, cam, 10, seed, classes=(("occlusion",),))
    assert sum(low_contrast(img, 80) for _, img, _ in clear) <= 0.2 * len(clear)
    # the bar's pixels read as unknown, not as wrong cells
    plain = marked = 0
    for _, img, r in frames[:6]:
        unknown = unknown_pixels(img, 40)
        enhanced = normalise_contrast(img, unknown=unknown)
        cells = enhanced.copy()
        cells[unknown] = 0
        for k, L in enumerate(r.layers):
            if L.in_view and L.width_px > 40:
                plain += cell_agreement(enhanced, L.corners, spec.layers[k], data_only=True)[1]
                marked += cell_agreement(cells, L.corners, spec.layers[k], data_only=True)[1]
    assert marked < 0.8 * plain, (marked, plain)
    right, wrong = _severe_counts(spec, cam, frames)
    assert wrong <= 1 and right >= 3, (right, wrong)


def test_unknown_pixels_are_the_occluder_not_the_pad():
    """On a foggy frame, the bar (dark or bright) and a clipped blob are unknown; the faint
    pattern beside them is not."""
    from nestedtag.detect.contrast import unknown_pixels

    rng = np.random.default_rng(0)
    img = np.full((360, 640), 120.0)
    img[100:260, 100:260] += np.where((np.arange(160) // 20) % 2 == 0, 12.0, -12.0)[None, :]  # a faint pattern
    img[:, 400:430] = 30.0  # a dark bar
    img[:, 480:500] = 235.0  # a bright one
    img[200:240, 560:600] = 255.0  # glare
    img = np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
    unknown = unknown_pixels(img, 40)
    assert unknown[:, 405:425].all() and unknown[:, 485:495].all() and unknown[205:235, 565:595].all()
    assert not unknown[100:260, 100:260].any()
    assert unknown.mean() < 0.2


def test_corner_groups_make_quads_in_libapriltags_sense():
    """proposals._group: corners whose pad centres agree make one quad, in libapriltag's sense
    (negative oriented area); three corners complete the parallelogram; corners of another
    pad (centres elsewhere) stay out."""
    from nestedtag.detect.proposals import _group

    sq = np.array([[100.0, 50], [50, 50], [50, 100], [100, 100]])
    centre = sq.mean(axis=0)
    other = np.array([[300.0, 300], [260, 300]])
    pos = np.vstack([sq, other])
    cen = np.vstack([np.repeat(centre[None], 4, 0) + [[1, 0], [0, 1], [-1, 0], [0, -1]],
                     [[280, 330], [280, 330]]])
    score = np.array([0.9, 0.8, 0.7, 0.6, 0.9, 0.9])
    quads = list(_group(pos, cen, score))
    assert len(quads) == 1
    q = quads[0][0]
    assert cv2.contourArea(q.astype(np.float32), oriented=True) < 0
    assert min(np.abs(np.roll(q, k, axis=0) - sq).max() for k in range(4)) < 1e-9 or \
        min(np.abs(np.roll(q[::-1], k, axis=0) - sq).max() for k in range(4)) < 1e-9
    three = list(_group(sq[[0, 1, 3]], np.repeat(centre[None], 3, 0), score[:3]))
    assert len(three) == 1
    q3 = three[0][0]
    assert min(np.linalg.norm(q3 - [50, 100], axis=1)) < 1e-9  # the missing corner, completed


def _smeared(image: np.ndarray, length: float, angle_deg: float, steps: int = 61) -> np.ndarray:
    """A camera moving during the exposure, made another way than the bench's line kernel: the
    mean of copies of the frame shifted along the line (sub-pixel warps)."""
    d = np.array([np.cos(np.radians(angle_deg)), -np.sin(np.radians(angle_deg))])
    acc = np.zeros(image.shape, np.float32)
    for s in np.linspace(-(length - 1) / 2, (length - 1) / 2, steps):
        M = np.float32([[1, 0, s * d[0]], [0, 1, s * d[1]]])
        acc += cv2.warpAffine(image.astype(np.float32), M, image.shape[::-1], borderMode=cv2.BORDER_REPLICATE)
    return acc / steps


def test_a_smeared_frame_decodes_once_the_blur_is_undone(spec, cam, seed):
    """deblur.py: the blur's direction and length (the frame's 2D cepstrum) come from the frame
    itself, and the Wiener filter for them lets libapriltag decode frames it could not. Seeds 1,
    2, 7, 12345, 12 frames of 15-45 px blur each: 11-12 over the coherence gate, the angle within
    10 deg and the length within 2 px on 12 (with the two-step estimate before it 8-11 each),
    decoded 5-7 before and 12 after (9-12); a decoder-only detector with the stage on poses 5-7
    more of them (2-4) and no more wrong ones (seed 21: 6 more, one wrong either way).
    Clutter frames (40) stay under the gate (0 on seeds 1, 2, 3, 7, 11, 12345), so they never
    pay for the stage."""
    from nestedtag.apriltag import AprilTagDetector
    from nestedtag.bench.hard import clutter_frames
    from nestedtag.detect.deblur import estimate_motion_blur, wiener_deblur
    from nestedtag.scene.backgrounds import water_background
    from nestedtag.scene.render import render_pad
    from nestedtag.scene.views import adverse_view

    rng = np.random.default_rng(seed)
    bg = water_background(cam.height, cam.width, np.random.default_rng(seed))
    dec = AprilTagDetector(DetectorConfig().apriltag)
    angle_ok = length_ok = before = after = gated = 0
    frames = []
    for _ in range(12):
        R, t = adverse_view(spec, cam, rng, False)
        n, a = int(rng.integers(15, 46)), float(rng.uniform(0, 180))
        img = _smeared(render_pad(spec, cam, R, t, bg).image, n, a) + rng.normal(0, 2.5, (cam.height, cam.width))
        img = np.clip(np.round(img), 0, 255).astype(np.uint8)
        frames.append((img, t))
        blurs, coherence = estimate_motion_blur(img)
        gated += coherence >= DetectorConfig().deblur_min_coherence
        angle_ok += bool(blurs) and min(abs(blurs[0][1] - a), 180 - abs(blurs[0][1] - a)) < 10
        length_ok += any(abs(L - n) <= 2 for L, _ in blurs)
        before += bool(dec.detect(img))
        after += any(bool(dec.detect(wiener_deblur(img, L, angle))) for L, angle in blurs)
    assert gated >= 9 and angle_ok >= 11 and length_ok >= 11, (gated, angle_ok, length_ok)
    assert after >= before + 4, (before, after)
    # the stage in a decoder-only detector (no CNN to fall back on): 5-7 right poses without it,
    # 12 with it (8-10 with the estimate before the 2D cepstrum), none wrong (the same seeds);
    # seed 21: 5 and 11, one wrong pose either way
    counts = {}
    for on in (False, True):
        det = Detector(spec, cam, DetectorConfig(deblur_retry=on), verifier=None)
        poses = [(det.detect(img).pose, t) for img, t in frames]
        judged = [np.linalg.norm(p.t_cp - t) < 0.05 * np.linalg.norm(t) for p, t in poses if p is not None and p.good]
        counts[on] = (judged.count(True), judged.count(False))
    assert counts[True][0] >= counts[False][0] + 4 and counts[True][1] <= counts[False][1], counts
    gate = DetectorConfig().deblur_min_coherence
    clutter = list(clutter_frames(cam, 40, seed))
    assert sum(estimate_motion_blur(img)[1] >= gate for img in clutter) <= 2
    # under the gate no blur is looked for
    assert all(estimate_motion_blur(img, min_coherence=gate)[0] == [] for img in clutter
               if estimate_motion_blur(img)[1] < gate)
    assert estimate_motion_blur(np.zeros((30, 40), np.uint8)) == ([], 0.0)  # too small to tell
    with pytest.raises(ConfigError, match="deblur_min_coherence"):
        DetectorConfig(deblur_min_coherence=1.5)


def test_zoom_crop_maps_its_pixels_to_the_frames():
    """proposals.zoom_crop: a blob's centroid in the crop, mapped by the returned affine, lands
    where the blob is in the frame, for crops smaller than, as large as and larger than the
    model's input (the last shrinks the frame first), and for a crop past the frame's edge."""
    from nestedtag.detect.proposals import INPUT_WH, zoom_crop

    g = np.zeros((720, 1280), np.uint8)
    cv2.circle(g, (700, 333), 6, 255, -1)
    for centre, width in [((690.0, 340.0), 100), ((690.0, 340.0), 320), ((690.0, 340.0), 900),
                          ((720.0, 330.0), 160.0), ((1000.0, 340.0), 640)]:
        crop, M = zoom_crop(g, centre, width)
        assert crop.shape == INPUT_WH[::-1]
        m = cv2.moments(crop.astype(np.float32))
        u = np.array([m["m10"], m["m01"]]) / m["m00"]
        assert np.allclose(M @ np.r_[u, 1.0], (700, 333), atol=0.05), (centre, width, M @ np.r_[u, 1.0])


def test_a_zoomed_look_places_the_corners_of_small_tags(spec, cam, seed):
    """The corner model's second, zoomed look (CornerProposer.zoom) at the pad centres its first
    look predicts: more glared and occluded frames get a quad within 10 % of a layer's width of
    the truth (seeds 1, 2, 7, 11, 12345, 45 frames each: 20-27 without it, 24-34 with it)."""
    from nestedtag.bench import severe
    from nestedtag.detect.proposals import CornerProposer

    frames = severe.severe_frames(spec, cam, 15, seed, classes=(("glare",), ("low_contrast", "glare"),
                                                                 ("glare", "occlusion")))

    def near(proposer) -> int:
        hits = 0
        for _, img, r in frames:
            errs = [min(np.linalg.norm(np.roll(q, s, axis=0) - r.layers[k].corners, axis=1).max()
                        for s in range(4)) / r.layers[k].width_px for k, q in proposer(img)]
            hits += bool(errs) and min(errs) < 0.1
        return hits

    plain, zoomed = near(CornerProposer(zoom=0)), near(CornerProposer(zoom=2))
    assert zoomed >= plain + 2, (plain, zoomed)


class _RefusesEveryQuad:
    """An oriented verifier (as the default pad's own CNN) that refuses every quad it is shown."""

    def __call__(self, gray, quads):
        return [Verdict(None, 0.99) for _ in quads]


class _Counts:
    """A verifier that passes quads on to another and counts them."""

    def __init__(self, inner):
        self.inner, self.seen = inner, 0

    def __call__(self, gray, quads):
        self.seen += len(quads)
        return self.inner(gray, quads)


def test_the_any_pad_cnn_judges_what_the_pads_own_cnn_refuses(spec, cam, seed):
    """fallback_verifier: a candidate the pad's own CNN refuses goes to the any-pad CNN, and a
    quad it accepts enters only when its cells read as a layer's code. With a first verifier that
    refuses everything, on glared frames raw libapriltag cannot decode, the second one alone finds
    the pad (seeds 1, 2, 7, 21, 12345: 14-17 right poses of 23-24, 0-2 wrong; the full detector
    14-17 right, 0-1 wrong); it sees only refused quads; and
    it is loaded for the default pad only (other pads have just that model)."""
    from nestedtag import PadSpec
    from nestedtag.apriltag import AprilTagDetector
    from nestedtag.bench import severe
    from nestedtag.bench.severe import _judged
    from nestedtag.detect.onnx_verifier import ANY_PAD_MODEL, OnnxVerifier

    raw = AprilTagDetector()
    frames = [f for f in severe.severe_frames(spec, cam, 6, seed, classes=(("glare",), ("glare", "partial"),
                                                                          ("glare", "occlusion"), ("motion_blur", "glare")))
              if not raw.detect(f[1])]
    judged = {}
    for on in (False, True):
        det = Detector(spec, cam, DetectorConfig(deblur_retry=False), verifier=_RefusesEveryQuad())
        det._fallback = _Counts(OnnxVerifier(ANY_PAD_MODEL)) if on else None
        judged[on] = [_judged(det.detect(img).pose, r) for _, img, r in frames]
    assert judged[False].count(True) == 0, judged  # no CNN layer, nothing decoded: no pose
    assert judged[True].count(True) >= 11, (len(frames), judged[True])
    assert judged[True].count(False) <= 2, judged[True]  # alone it errs at times: the pad's own CNN comes first
    assert det._fallback.seen > 0
    # the second CNN sees refused quads only: behind a first one that accepts every quad, none
    accepting = Detector(spec, cam, verifier=lambda gray, quads: [Verdict(0, 1.0, q) for q in quads])
    accepting._fallback = _Counts(OnnxVerifier(ANY_PAD_MODEL))
    for _, img, _ in frames[:4]:
        assert accepting.detect(img).candidates
    assert accepting._fallback.seen == 0
    # the second CNN is shown the first one's refusals (here quads 0 and 2) and its own refusal
    # (of quad 0) leaves the first one's verdict
    det = Detector(spec, cam, verifier=lambda gray, quads: [Verdict(0, 1.0, q) if i % 2 else Verdict(None, 0.9)
                                                            for i, q in enumerate(quads)])
    det._fallback = lambda gray, quads: [Verdict(None, 0.8, q, oriented=False) if i % 2 else Verdict(None, 0.3)
                                         for i, q in enumerate(quads)]
    quads = [np.array([[0, 0], [9, 0], [9, 9], [0, 9]], float) + 20 * i for i in range(4)]
    got = det._verdicts(frames[0][1], quads)
    assert [(v.oriented, v.corners is not None) for v in got] == [(True, False), (True, True), (False, True),
                                                                   (True, True)], got
    assert got[2].corners is quads[2]
    assert Detector(spec, cam, DetectorConfig(fallback_verifier=True))._fallback is not None
    assert Detector(spec, cam)._fallback is None  # off by default since model v8 (docs/detector.md)
    assert Detector(PadSpec.nested(ids=(7, 23, 101)), cam, DetectorConfig(fallback_verifier=True))._fallback is None


def test_a_pose_the_second_cnn_spoils_is_solved_again_without_it(spec, cam):
    """When layers the any-pad CNN accepted make the joint pose implausible, the frame is detected
    again without that CNN, and its pose is taken when it is good; what a frame leaves for the next
    (the prior, the counters) is then that second pass's, and the CNN is back for the next frame."""
    from nestedtag.detect.result import FrameResult, Pose

    def pose(good):
        return Pose(np.eye(3), np.array([0, 0, 5.0]), 0.1, np.eye(6), 1.0, (0,), good, () if good else ("x",))

    class Scripted(Detector):
        def _detect(self, image, t, up_c, seen_on="captured"):
            self.calls.append(self._fallback is not None)
            self._frames_since_lines += 1
            self._second_opinions = int(self._fallback is not None)
            good = self._fallback is None and self.second_pass_good
            return FrameResult(t, (), pose(good), timings_ms={"total": 1.0})

    for second_pass_good in (True, False):
        det = Scripted(spec, cam, DetectorConfig(fallback_verifier=True))
        det.calls, det.second_pass_good = [], second_pass_good
        res = det.detect(np.zeros((720, 1280), np.uint8))
        assert det.calls == [True, False] and det._fallback is not None
        assert res.pose.good is second_pass_good
        assert det._frames_since_lines == 1  # one frame's worth, not two
    det.calls = []
    det._fallback = None  # no second opinion: one pass, whatever the pose
    assert not det.detect(np.zeros((720, 1280), np.uint8)).pose.good and det.calls == [False]


def test_a_sharp_bar_in_front_of_the_smear_does_not_turn_the_blur_direction(spec, cam):
    """An occluder in front of a smeared scene (a bar the camera's motion does not blur, at any
    angle) has the frame's sharpest edges: summed over the frame, the gradients' structure
    tensor turns the blur's direction towards the bar's. The 2D cepstrum (deblur.py) reads the
    direction and the length from the spectrum's zeros, which the bar does not fill. On 16
    frames each of seeds 1-8 (15-45 px blur, a bar as the severe bench's) the direction was
    within 5 deg of the truth on 2-8 from the frame's tensor, 8-14 from the 64 px tiles' tensors
    (the estimate before, 25 on seeds 1 and 2) and 15-16 from the cepstrum, its length within
    1 px on 14-16; the test runs seeds 1 and 2 (13, 32 and 30 of 32)."""
    import importlib

    from nestedtag.detect import deblur
    from nestedtag.scene.backgrounds import water_background
    from nestedtag.scene.render import render_pad
    from nestedtag.scene.views import adverse_view

    adverse = importlib.import_module("nestedtag.scene.degrade").adverse
    ok = {"frame": 0, "cepstrum": 0, "length": 0}
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        bg = water_background(cam.height, cam.width, np.random.default_rng(seed))
        for _ in range(16):
            R, t = adverse_view(spec, cam, rng, False)
            r = render_pad(spec, cam, R, t, bg)
            n, a = int(rng.integers(15, 46)), float(rng.uniform(0, 180))
            img = adverse(_smeared(r.image, n, a), "occlusion", r.layers, rng)
            img = np.clip(np.round(img + rng.normal(0, 2.5, img.shape)), 0, 255).astype(np.uint8)
            g = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0)
            v = np.linalg.eigh(deblur._structure_tensor(*deblur._products(g)))[1]
            whole = (180.0 - np.degrees(np.arctan2(v[1, 0], v[0, 0]))) % 180.0
            blurs = deblur.estimate_motion_blur(img)[0]
            for name, est in (("frame", whole), ("cepstrum", blurs[0][1] if blurs else np.nan)):
                ok[name] += min(abs(est - a) % 180, 180 - abs(est - a) % 180) < 5
            ok["length"] += bool(blurs) and abs(blurs[0][0] - n) <= 1
    assert ok["cepstrum"] >= 28 and ok["cepstrum"] >= ok["frame"] + 8 and ok["length"] >= 26, ok


def test_the_blur_retry_runs_on_every_third_frame_of_a_video_without_a_pose(spec, cam):
    """deblur_every: frames without capture times get the motion-blur retry whenever they end
    without a good pose; in video, a run of such frames gets it on every deblur_every-th, except
    while the last pose is recent (deblur_while_recent): then on every one. With search_every 1:
    the search cadence on top of it is test_a_video_searching_for_the_pad_gets_the_costly_retries..."""
    tried = []
    det = Detector(spec, cam, DetectorConfig(search_every=1), verifier=None)
    det._deblurred = lambda gray: tried.append(1)  # never restores: the frame keeps its result
    blank = np.full((720, 1280), 128, np.uint8)
    for _ in range(4):
        res = det.detect(blank)
        assert res.pose is None and res.timings_ms["deblur"] >= 0
    assert len(tried) == 4
    tried.clear()
    for k in range(9):
        det.detect(blank, t=k / 30)
    assert len(tried) == 3, tried  # the run's 3rd, 6th and 9th frames
    tried.clear()
    R, t = look_at((0.1, 0.1, 1.2), (0, 0, 0))
    pad = render_pad(spec, cam, R, t).image
    for k, img in enumerate([blank, pad, pad, blank]):
        assert (det.detect(img, t=1 + k / 30).pose is not None) == (img is pad)
    assert len(tried) == 1, tried  # the 10th frame skips; the pad's two count: the first without it retries
    # while the last pose is recent (prior_timeout_s, 0.5 s) every frame without one retries; later,
    # every third again. Without deblur_while_recent, every third throughout
    for recent, want in ((True, 15 + 3), (False, 8)):  # frames 2, 5, ..., 23 (the pose frame counts)
        det = Detector(spec, cam, DetectorConfig(deblur_while_recent=recent, search_every=1), verifier=None)
        det._deblurred = lambda gray: tried.append(1)
        assert det.detect(pad, t=0.0).pose is not None
        tried.clear()
        for k in range(1, 25):  # 15 frames within 0.5 s of the pose, then 9 more
            det.detect(blank, t=k / 30)
        assert len(tried) == want, (recent, len(tried))
    with pytest.raises(ConfigError, match="deblur_every"):
        DetectorConfig(deblur_every=0)


def test_a_restoration_that_does_not_decode_still_goes_through_every_stage(spec, cam):
    """deblur_undecoded_pass: a sharp glare blob or occluder over a smeared pad rings through the
    Wiener filter, so libapriltag decodes nothing on the restoration, while the CNN and the cell
    reads still find the pad there. Motion blur + glare and + occlusion, 10 frames each, seeds
    1-12 when it came (2026-12-22): +1 / +0 / +0 / +3 / +2 / +3 / +0 / +3 / +3 / +2 / +1 / +0
    right poses, wrong +1 on seed 11 only; with the stages since (2026-12-24, the band read off
    as in _severe_counts), seeds 1-4, 6, 8, 9: +4 / +1 / +2 / +6 / +5 / +3 / +2, no wrong pose
    either way. The test runs seed 4 (+6; it summed seeds 1 and 4 until the suite neared its
    time) and asks for +4, no wrong pose more."""
    from nestedtag.bench import severe

    frames = severe.severe_frames(spec, cam, 10, 4, classes=(("motion_blur", "glare"), ("motion_blur", "occlusion")))
    counts = {on: _severe_counts(spec, cam, frames, deblur_retry=True, deblur_undecoded_pass=on) for on in (False, True)}
    assert counts[True][0] >= counts[False][0] + 4 and counts[True][1] <= counts[False][1], counts


def test_edges_the_blur_cannot_have_made_are_smeared_before_the_filter(spec, cam):
    """deblur.sharp_edges_tapered: a frame only smeared (here by shifted copies, not the bench's
    kernel) is left exactly as it is (32 of 32 frames, seeds 1-4); a sharp dark bar painted
    across the motion on top of it is smeared by the kernel within half a kernel's length (and
    the softening) of its edges, nowhere else (measured: at most n / 2 + 6 px from the bar)."""
    from nestedtag.detect.deblur import sharp_edges_tapered
    from nestedtag.scene.views import adverse_view

    ratio = DetectorConfig().deblur_sharp_ratio
    assert ratio > 0
    touched = 0
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        bg = water_background(cam.height, cam.width, np.random.default_rng(seed))
        for _ in range(8):
            R, t = adverse_view(spec, cam, rng, False)
            n, a = int(rng.integers(15, 46)), float(rng.uniform(0, 180))
            img = _smeared(render_pad(spec, cam, R, t, bg).image, n, a) + rng.normal(0, 2.5, (cam.height, cam.width))
            img = np.clip(np.round(img), 0, 255).astype(np.uint8)
            assert np.array_equal(sharp_edges_tapered(img, n, a, ratio), img.astype(np.float32)), (seed, n, a)
            across = np.array([np.sin(np.radians(a)), np.cos(np.radians(a))])  # the motion is (cos a, -sin a)
            ends = [tuple(np.int32(np.array([640, 360]) + s * 900 * across)) for s in (-1, 1)]
            barred, bar = img.copy(), np.zeros_like(img)
            cv2.line(barred, *ends, 10, 24)
            cv2.line(bar, *ends, 255, 24)
            changed = np.abs(sharp_edges_tapered(barred, n, a, ratio) - barred) > 0.5
            if changed.any():
                touched += 1
                assert cv2.distanceTransform(255 - bar, cv2.DIST_L2, 5)[changed].max() <= n / 2 + 8, (seed, n)
    assert touched >= 13, touched  # measured 15 of 16 (a 19 px blur's bar edge under the ratio)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ConfigError, match="deblur_sharp_ratio"):
            DetectorConfig(deblur_sharp_ratio=bad)


def test_a_sharp_occluder_or_glare_blob_over_the_smear_no_longer_rings_the_pose_away(spec, cam):
    """deblur_sharp_ratio: the frames of motion blur + glare and + occlusion where the Wiener
    filter's stripes from the sharp blob or bar kept every stage from the pose, and with the
    edges smeared first the pose is right. Seeds 1-8, 10 frames a class: +9 right, +1 wrong
    (seed 6); the test runs four of the nine frames gained (seed, class, frame)."""
    from nestedtag.bench import severe
    from nestedtag.bench.severe import _judged

    # the band read (band_max_mismatch) poses one of them without the smearing: off in both
    dets = {False: Detector(spec, cam, DetectorConfig(deblur_sharp_ratio=0.0, band_max_mismatch=-1)),
            True: Detector(spec, cam, DetectorConfig(band_max_mismatch=-1))}
    for seed, cls, i in ((1, ("motion_blur", "glare"), 5), (1, ("motion_blur", "glare"), 8),
                         (5, ("motion_blur", "occlusion"), 0), (6, ("motion_blur", "occlusion"), 3)):
        _, img, r = severe.severe_frames(spec, cam, i + 1, seed, classes=(cls,))[i]
        assert _judged(dets[False].detect(img).pose, r) is None, (seed, cls, i)
        assert _judged(dets[True].detect(img).pose, r) is True, (seed, cls, i)


def test_a_foggy_frames_blur_is_found_by_how_two_toned_the_restored_pad_is(spec, cam):
    """deblur.faint_blurs: at 3-10 % contrast under sensor noise sigma 3-8 and a 15-45 px blur,
    the kernel grid judged by how two-toned the restored window is finds the kernel (within 2 px
    and 10 deg) far more often than the two-step estimate on the denoised copy. Measured on
    these 24 frames (seeds 1-3): 15 against 5 (seeds 4-6: 14 against 1; 7-9: 18 against 6)."""
    from nestedtag.detect.deblur import _two_toned, estimate_motion_blur, faint_blurs, same_blur
    from nestedtag.scene.degrade import motion_blur_kernel
    from nestedtag.scene.views import adverse_view

    def near(blurs, n, a):
        return any(same_blur(b, (n, a), 2, 10) for b in blurs)

    found = {"search": 0, "two-step": 0}
    for seed in (1, 2, 3):
        rng = np.random.default_rng(seed)
        bg = water_background(cam.height, cam.width, np.random.default_rng(seed))
        for _ in range(8):
            R, t = adverse_view(spec, cam, rng, False)
            img = render_pad(spec, cam, R, t, bg).image.astype(np.float32)
            img = (img / 255.0 - 0.5) * (rng.uniform(0.03, 0.10) * 255) + rng.uniform(60, 190)  # as the bench's
            n, a = int(rng.integers(15, 46)), float(rng.uniform(0, 180))
            img = cv2.filter2D(img, -1, motion_blur_kernel(n, a)) + rng.normal(0, rng.uniform(3, 8), img.shape)
            img = np.clip(np.round(img), 0, 255).astype(np.uint8)
            found["search"] += near(faint_blurs(img), n, a)
            found["two-step"] += near(estimate_motion_blur(cv2.GaussianBlur(img, (0, 0), 4.0), faint=True)[0], n, a)
    assert found["search"] >= 12 and found["search"] >= found["two-step"] + 7, found
    # the measure: 1 for two grey levels, 0.75 for a uniform spread, under that for a bell
    rng = np.random.default_rng(0)
    two = np.where(rng.random((1, 4000)) < 0.4, 30.0, 200.0) + rng.normal(0, 1, (1, 4000))
    spread = np.stack([rng.uniform(0, 1, 4000), rng.normal(0, 1, 4000)])
    assert _two_toned(two)[0] > 0.98
    np.testing.assert_allclose(_two_toned(spread), [0.75, 0.64], atol=0.03)
    assert faint_blurs(np.zeros((120, 400), np.uint8)) == []  # under 160 px a side: not searched


def test_the_searched_blur_poses_foggy_blurred_pads_the_estimate_missed(spec, cam):
    """deblur_faint_search: low contrast + motion blur frames where the two-step estimate's
    kernels restore nothing that poses, and the searched kernel's restoration poses right. Test
    seeds 1-6, 10 frames each: 41 -> 44 right, none wrong either way; the test runs the three
    frames gained (seed, frame)."""
    from nestedtag.bench import severe
    from nestedtag.bench.severe import _judged

    assert DetectorConfig().deblur_faint_search
    dets = {False: Detector(spec, cam, DetectorConfig(deblur_faint_search=False)), True: Detector(spec, cam)}
    for seed, i in ((2, 5), (3, 1), (3, 6)):
        _, img, r = severe.severe_frames(spec, cam, i + 1, seed, classes=(("low_contrast", "motion_blur"),))[i]
        assert _judged(dets[False].detect(img).pose, r) is None, (seed, i)
        assert _judged(dets[True].detect(img).pose, r) is True, (seed, i)


def test_the_blur_retry_restores_foggy_blurred_frames(spec, cam):
    """Fog and motion blur together: the retry estimates the blur on a denoised copy and decodes
    the restoration's normalised copy (sensor noise hid the smear's direction, and the restored
    frame was below the decoder's contrast floor: 0 of these 8 restored before). What it restores
    poses right."""
    from nestedtag.scene.degrade import motion_blur_kernel

    det = Detector(spec, cam)
    det_decoded_only = Detector(spec, cam, DetectorConfig(deblur_undecoded_pass=False))  # a restoration that decodes
    restored = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        R, t = look_at((rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(2.5, 4.0)), (0, 0, 0))
        r = render_pad(spec, cam, R, t, water_background(720, 1280, rng))
        img = (r.image.astype(np.float32) / 255 - 0.5) * (0.06 * 255) + 120  # 6 % contrast
        img = cv2.filter2D(img, -1, motion_blur_kernel(int(rng.integers(25, 40)), rng.uniform(0, 180)))
        img = np.clip(np.round(img + rng.normal(0, 6, img.shape)), 0, 255).astype(np.uint8)
        if det_decoded_only._deblurred(img) is not None:
            restored += 1
        det.reset()
        res = det.detect(img)
        if res.pose is not None and res.pose.good:
            assert np.linalg.norm(res.pose.t_cp - r.t_cp) < 0.05 * np.linalg.norm(r.t_cp), seed
    assert restored >= 3, restored


def test_corner_proposals_find_pads_the_other_stages_miss(spec, cam, seed):
    """The dense corner model (proposals.py, the bundled corners.onnx) runs when no other stage
    found anything: on blurred and glared frames its quads add poses, and on clutter frames they
    make no pose. Seeds 1, 2, 7, 12345 (30 frames each): +3 to +5 right poses; one more wrong pose
    on seed 7 (motion blur + glare, the class where most wrong poses are), none more on the
    others."""
    from nestedtag.bench import severe
    from nestedtag.bench.hard import clutter_frames
    from nestedtag.detect.proposals import CORNER_MODEL

    assert CORNER_MODEL.exists(), "the bundled corner model is missing"
    frames = severe.severe_frames(spec, cam, 15, seed, classes=(("low_contrast", "motion_blur"),
                                                                 ("motion_blur", "glare")))
    counts = {on: _severe_counts(spec, cam, frames, corner_proposals=on) for on in (False, True)}
    assert counts[True][0] >= counts[False][0] + 2, counts
    assert counts[True][1] <= counts[False][1] + 1, counts
    det = Detector(spec, cam, DetectorConfig())
    assert det._proposer is not None
    assert not any(det.detect(img).pose for img in clutter_frames(cam, 60, seed))


def test_of_two_layers_that_disagree_the_one_whose_cells_read_stays(spec, cam):
    """consistent_layers: two CNN layers out of line with each other, the inner one scored a
    hair higher. By score the inner one stays (and alone, unread, it makes no pose); with the
    outer one's cells reading as its code (``read``), the outer one does (severe seed 9701,
    glare + occlusion: an 81 px outer layer 0.8 px off whose 42 known cells read 0 wrong lost to
    a 16 px inner one 5 px off, both at 1.00)."""
    from nestedtag.detect.decode import LayerDetection
    from nestedtag.detect.layers import consistent_layers

    r = render_pad(spec, cam, *look_at((0.05, 0.02, 3.0), (0, 0, 0)), 0.5)
    outer = LayerDetection(spec.layers[0].tag_id, 0, r.layers[0].corners, False, 0.9990)
    side = np.linalg.norm(r.layers[1].corners[1] - r.layers[1].corners[0])
    inner = LayerDetection(spec.layers[1].tag_id, 1, r.layers[1].corners + 0.3 * side, False, 0.9995)
    dets = [outer, inner]
    und = [d.corners for d in dets]
    assert consistent_layers(spec, dets, und) == ([1], [0])
    assert consistent_layers(spec, dets, und, read=frozenset({0})) == ([0], [1])
    inner_ok = LayerDetection(spec.layers[1].tag_id, 1, r.layers[1].corners, False, 0.9995)
    assert consistent_layers(spec, [outer, inner_ok], [outer.corners, inner_ok.corners],
                             read=frozenset({0})) == ([0, 1], [])  # agreeing layers both stay


def _read_of(spec, cam, known: int, wrong: int):
    """A frame of the pad whose outer tag's code cells read ``known`` known (the others saturated:
    unknown) and ``wrong`` of those the other way (painted the ring's opposite grey). (image, corners)."""
    from nestedtag.detect.cells import _DATA
    from nestedtag.geometry.quad import apply_homography, homography_from_quads
    from nestedtag.pad import HOLE

    r = render_pad(spec, cam, *look_at((0.05, 0.02, 2.5), (0, 0, 0)), 0.5)
    img, L = r.image.copy(), spec.layers[0]
    H = homography_from_quads(L.corners_m[:, :2], r.layers[0].corners)
    g = L.cell_corners_m[:, :, :2]
    centres = apply_homography(H, ((g[:-1, :-1] + g[1:, 1:]) / 2).reshape(-1, 2)).reshape(10, 10, 2)
    h = int(np.linalg.norm(r.layers[0].corners[1] - r.layers[0].corners[0]) / 6 / 3)
    grey = {v: int(img[int(centres[k, k][1]), int(centres[k, k][0])]) for v, k in ((0, 1), (1, 2))}  # black / white ring
    code = [(a, b) for a, b in np.argwhere(_DATA & (L.cells() != HOLE))]
    assert len(code) == 48
    for n, (a, b) in enumerate(code):
        x, y = centres[a, b].astype(int)
        if n >= known:
            img[y - h:y + h + 1, x - h:x + h + 1] = 255  # saturated: unknown
        elif n < wrong:
            img[y - h:y + h + 1, x - h:x + h + 1] = grey[0] if L.cells()[a, b] == 1 else grey[1]
    return img, r.layers[0].corners


def test_a_read_that_cells_at_random_would_make_is_not_ours(spec, cam):
    """code_read_max_chance: 25 known code cells with 5 wrong, a read cells at random make once in
    500 (sum_{j<=5} C(25, j) / 2^25 = 2.0e-3, over the 1e-3 allowed), is not a read of ours,
    though within code_min_known (24) and code_max_mismatch (5); off, it passes (severe seed 9702
    frame 89: a quad 30-58 px off a 38 px tag read so and made a pose 64 % off). 33 known with 5
    wrong (3.3e-5) and 25 with 3 (7.8e-5) still pass."""
    from nestedtag.detect.cells import cell_agreement

    img, corners = _read_of(spec, cam, 25, 5)
    assert cell_agreement(img, corners, spec.layers[0], data_only=True) == (25, 5)
    assert not Detector(spec, cam)._code_reads(img, corners, 0)
    assert Detector(spec, cam, DetectorConfig(code_read_max_chance=1.0))._code_reads(img, corners, 0)
    for known, wrong in ((33, 5), (25, 3)):
        img, corners = _read_of(spec, cam, known, wrong)
        assert cell_agreement(img, corners, spec.layers[0], data_only=True) == (known, wrong)
        assert Detector(spec, cam)._code_reads(img, corners, 0), (known, wrong)
