"""The detector's settings: one frozen dataclass, every stage's knobs with the measurement that set them.

``DetectorConfig`` is validated when built (a bad value is a ``ConfigError`` naming the field
and its range); ``LargeFrames`` is libapriltag's quad search on large frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from nestedtag.apriltag import DetectorParams
from nestedtag.errors import ConfigError
from nestedtag.geometry.pnp import PnPConfig

from .candidates import CandidateConfig

__all__ = ["DetectorConfig", "LargeFrames"]


@dataclass(frozen=True)
class LargeFrames:
    """libapriltag's quad search on frames at least ``min_width_px`` wide: decimated by
    ``quad_decimate`` (a whole number, or 1.5) on ``nthreads`` threads."""

    min_width_px: int
    quad_decimate: float
    nthreads: int = 2

    def __post_init__(self) -> None:
        if not (isinstance(self.min_width_px, int) and self.min_width_px >= 1):
            raise ConfigError(f"LargeFrames.min_width_px must be a whole number of pixels >= 1, got "
                              f"{self.min_width_px!r}")
        DetectorParams(quad_decimate=self.quad_decimate, nthreads=self.nthreads)  # their checks


@dataclass(frozen=True)
class DetectorConfig:
    """Settings of every stage.

    refine_corners: edge-based sub-pixel refinement of each kept layer's corners.
    layer_tol: nested-geometry tolerance, as a fraction of the inner layer's size.
    prior_timeout_s: how long the previous pose may break planar ambiguity.
    min_layer_px: layers whose border square is smaller are not used for pose.
    """

    # libapriltag's defaults except the local-contrast floor, 5 -> 30 grey levels: low-contrast
    # water and sensor noise stop reaching segmentation and quad fitting (3x faster on the
    # benchmark, no decode lost there or on the hard set; docs/detector.md)
    apriltag: DetectorParams = field(default_factory=lambda: DetectorParams(min_white_black_diff=30))
    # frames at least as wide as a tier's min_width_px search for quads at its coarser decimation
    # (corners still come from the full frame, and in video the pad's region is searched with the
    # finer settings of its own width). Noisy frames, libapriltag alone at decimate 2 on one
    # thread: 16-20 ms at 1920x1080, 38 ms at 3840x2160; at these tiers 8-10 and 21 ms. The price,
    # libapriltag's reach on 640 bench frames (seeds 7, 8): layer 2 11.8 -> 8.9 m and layer 3
    # 2.4 -> 1.8 m at 1080p (720p: 7.8 / 1.4 m); docs/detector.md, "Large frames". Threads: the
    # whole detector alone on noisy frames (seed 7, three runs) took 12.1-13.2 ms at 1080p on one
    # and 13.0-13.9 on two, 24.1-26.4 ms at 4K on one and 18.9-20.5 on two.
    # () keeps decimate 2 at every size
    large_frames: tuple[LargeFrames, ...] = (LargeFrames(1600, 3.0, nthreads=1), LargeFrames(2560, 4.0))
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    pnp: PnPConfig = field(default_factory=PnPConfig)
    refine_corners: bool = True
    # a decoded layer's corners are refined on its edges down to cells of this many px (sides of
    # 12 px); other quads from 3 px (refine.py). Debian's libapriltag 3.3 leaves a small tag's
    # corners 0.085 px RMS off (median, sharp 15-18 px sides): refined from 2 px cells, 0.036;
    # 12-15 px 0.19 -> 0.12, blurred and noisy 15-18 px 0.27 -> 0.23 (bench
    # seeds 21 and 23, docs/detector.md, "Small decoded layers refined")
    decoded_refine_min_cell_px: float = 2.0
    # ... and the largest decoded layer refined twice where its cells are under this many px (24
    # px sides: far frames, where it is most of the pose), the profiles centred on the first fit's
    # edge (refine.py). Fresh bench seed 26: beyond 15 m median range error 0.090 -> 0.081 %,
    # rotation 0.85 -> 0.70 deg, wrong poses 19 -> 16 (docs/detector.md, "Small decoded layers
    # refined"). 0: once
    decoded_recentre_cell_px: float = 4.0
    layer_tol: float = 0.2
    prior_timeout_s: float = 0.5
    verified_alone_layers: int = 2  # a pose from CNN-verified layers only needs this many that agree
    # (found apart, not one where another's nesting put it), or one of its layers, or a layer cut by
    # the frame edge, whose cells read as its code (cells.py). A decoded fix within prior_timeout_s no
    # longer stands in for that: in video it let a look-alike tag's layer, and one 59 px off, make
    # good poses; without it the severe videos lost 0 (seed 21) and 7 (seed 101) of 360 poses
    cut_layers_name_the_pad: bool = True  # ... a layer cut by the frame edge may be that one, read
    cut_layer_max_mismatch: int = 2  # ... with at most this many wrong cells: few of its cells are in
    # view, and a clutter quad the any-pad model accepted, cut by the edge, read 27 known, 5 wrong
    # (seed 1235 frame 1545: a false pose at 5); most of the true pad's cut layers read 0-2 wrong.
    # 1 -> 2 (2026-12-22): severe seeds 100 / 101 / 5150 / 6060 +7 right, +1 wrong; fresh 8201-8203
    # +3, +0; ids 7, 23, 101 / 0, 10 (seed 21) +4 / +1, +0; 0 false poses on 2000 clutter frames
    # each (default pad seed 8205, ids 0, 10 seed 8206, ids 7, 23, 101 seed 1235)
    code_min_known: int = 24  # of the 48 code cells (rings excluded: every tag shares them)
    code_max_mismatch: int = 5  # measured (bench --hard): the pad's layers <= 5 with good corners;
    # 623 CNN-accepted clutter quads >= 12; codes of the family differ in >= 12. Occluded layers read
    # 6-10 wrong (bench --hard --severe), but 8 also let through single CNN layers with corners
    # 12-16 px off: on seeds 21, 1234, 4321, 18 more right poses and 2 more wrong (7 vs 5 of 900)
    # a CNN layer of a pose without a decoded one is refused when at least code_other_known of its
    # code cells read within code_other_max cells of another code of the family (any turn) and not
    # as its own: the CNN takes a look-alike pad (other ids, nested alike) for ours; -1 turns it off
    code_other_known: int = 40
    code_read_max_chance: float = 1e-3  # a read with code_max_mismatch wrong cells or fewer passes
    # only where cells at random would come as near the code this seldom: k known, m wrong, the
    # chance sum_{j<=m} C(k, j) / 2^k (24 known with 5 wrong: 3.3e-3; 33 with 5: 3.3e-5). A quad
    # 30-58 px off a 38 px tag read 5 wrong of 25 (2.0e-3) and made a pose 64 % off (severe seed
    # 9702 frame 89, occlusion pairs). Not the reads a sure CNN quad may make with more wrong
    # (line_code_max_mismatch: an occluder's cells, on layers 0.1-1 px off); >= 1: off. The any-pad
    # read, the best of every layer not yet found in four turns, is held to it over all of them
    # (the chance times the readings tried): a white box on clutter read 5 wrong of 27 as a layer
    # (7.6e-4 a reading, 9e-3 of 12) and made a false pose (ids 7, 23, 101, clutter seed 10182)
    code_other_max: int = 3
    lone_read_max_mismatch: int = 6  # a layer read with more wrong cells than this (at the sure
    # read's allowance, line_code_max_mismatch) joins a pose but makes none by itself: on 2000
    # clutter frames (seed 9997) a quad of printed squares read 8 wrong of 38 as the outer layer of
    # ids 7, 23, 101, every other reading 7 more, and made a pose alone. At 5, three fresh severe
    # draws lost 2 right poses each, all read 6 wrong of 35-48 (8 for the old rule)
    gate_read_max_mismatch: int = 7  # the last test before CNN layers alone are refused (_reads_alone):
    # a layer the CNN is sure of (verifier_threshold) whose cells read on the corners the pose would
    # use with this many wrong or fewer, and only where cells at random come as near no more often
    # than code_read_max_chance (40 known, 6 wrong: 4e-6; 24 known: 0.011, refused). On the corners
    # the pose uses, not on a guess: code_max_mismatch 6 everywhere let a square made from two
    # sides of a glared outer layer read 6 wrong of 37 with a corner 35 px off (severe seed 10042,
    # frame 92 of the weak classes: a pose 7 % off). A/B 5 -> 6 on fresh draws (300 frames, every
    # class): 10051-10056 5 poses gained, 1 right pose turned wrong (10055 frame 69, a 67 px tag
    # on a restored frame: 4.4 -> 6.1 % off); 10044 and the other pads (10061 ids 7, 23, 101; 10062 ids
    # 0, 10) unchanged; weak classes of 10042 (240 frames) +1. 0 false poses on 2000 clutter
    # frames each (10047 default pad, 10048 ids 7, 23, 101). 6 -> 7 (2026-12-25): glare + occlusion
    # seed 10111 frame 15, a close view, the outer layer cut, the 192 px middle layer 0.9 px off read
    # 7 wrong of 43 (chance 4e-6); A/B on 780 fresh frames (10111 glare + occlusion 60, the weak
    # classes of 10093 120, 10113 ids 7, 23, 101 and 10116, every class) +2, none lost or wrong; 0
    # false poses on 2000 clutter frames (10117, ids 7, 23, 101). 8 gained 5 and lost 1 of 1380: a
    # quad 32 px off an 82 px glared tag read 8 wrong of 36 and took its layer (10113 frame 122, the
    # pose then flagged): a grid shifted on the tag itself is no random read. code_max_mismatch: off
    line_code_max_mismatch: int = 8  # a quad from line segments the CNN is sure of (verifier_threshold),
    # its sides at least line_code_min_side_px, may read this many code cells wrong (a bright bar
    # or glare over them reads white); others code_max_mismatch. Chosen on severe seed 100 (5 -> 8:
    # 224 -> 234 right of 300, 3 wrong both; 10: 236, 4 wrong, one 85 % off), then on seeds
    # 5150 / 6060: +5 / +8 right, +3 / +0 wrong, two of the three on 37-39 px tags (3 px of corner
    # error is 8 % of such a side): hence the side floor. Fresh seeds 7001 / 7002 / 7003: 230 / 231 /
    # 219 -> 236 / 235 / 224 right, 1 / 4 / 7 -> 3 / 4 / 8 wrong (docs/detector.md, "Broken borders")
    line_code_min_side_px: float = 60.0
    line_corner_quads: int = 8  # squares guessed from two adjacent sides of the line stage's
    # segments (lines.py: a bar and a glare blob together hide the other two), read as any quad
    # (code_max_mismatch); 0: none. Severe seeds 100 / 101 +2 / +5 right of 300, +0 / +1 wrong;
    # fresh 8931 / 8932 +8 / +5, ids 7, 23, 101 (8933) +5, ids 0, 10 (8934) +8, no wrong more;
    # clutter frames +6-8 ms median (docs/detector.md, "Broken borders")
    line_code_margin: int = 6  # the any-pad model's line quads the CNN is sure of (as above) may read
    # line_code_max_mismatch cells wrong where every other reading (layer, corner order) has this
    # many more wrong: the read then still names one layer and order; -1: off. Chosen on severe
    # seed 21: ids 7, 23, 101 244 -> 246 right, ids 0, 10 239 -> 243, no more wrong; fresh 8705 /
    # 8706 231 -> 235 / 247 -> 250, no more wrong; 0 false poses in 2000 clutter frames each pad
    fog_glare_max_mismatch: int = 2  # on a foggy frame's normalised copy a glare blob takes the local
    # mean; a read that fails with its cells as white (wrong) may pass with them unknown, at most
    # this many wrong: tuned on low contrast + glare frames of seeds 1-3, 7, 11, 21, 12345 (at 5:
    # +27 right, +7 wrong of 140, all 7 with 3-5 wrong cells; at 2: +17 right of the 28, none
    # wrong). docs/detector.md, "Cells under an occluder" (glare over fog); -1: off
    code_align_min_cc: float = 0.8  # a read that fails on the CNN's refined corners is tried again
    # on the corners of the layer's printed code aligned to the frame (align.py, ECC) where their
    # correlation reaches this, and where nothing decoded every CNN layer takes such corners;
    # > 1: off. Severe seeds 100 / 101 (chosen there): 240 -> 250 and 237 -> 242 right of 300,
    # wrong 4 -> 0 and 4 -> 1; fresh 8601 / 8602 232 -> 236 / 234 -> 251, wrong 2 / 3 -> 0
    # (docs/detector.md, "Corners from the printed code")
    code_align_reject_outliers: bool = True  # where that alignment fails or correlates under
    # code_align_min_cc, it is fitted again without the pixels the first fit leaves unexplained
    # (align.py, _outliers: a bar across the tag, a glare halo), the correlation then over the rest;
    # not on smeared or foggy frames nor on layers under 40 px. Chosen on seed 10131's glare +
    # occlusion frames (+3 of 60); fresh draws +13 -1 right of 1820 frames, one wrong pose fewer,
    # glare + occlusion 30 -> 36 of 40 on seed 10139 (docs/detector.md, "A bar and a halo left out")
    band_max_mismatch: int = 2  # a quad the any-pad CNN is sure of whose cells name no layer, where
    # an occluder crosses the tag and glare lifts or saturates its cells: the layer's printed tag
    # aligned to the frame from each of its two best readings (ECC, the glare's pixels left out, a
    # corner may move up to band_align_max_move of the side), and the code cells read there with
    # the band an occluder covers unknown, as the rings show it (cells.banded_readings). It stands
    # where at least code_min_known cells are known, at most this many wrong, every other reading
    # (any layer, any turn) band_margin more, and its printed tag is in view; -1: off (and so where
    # code_align_min_cc turns the code alignment off). Tried
    # after the nesting has had its turn (_banded_last). On glare + occlusion misses of seed 320
    # (ids 7, 23, 101) the CNN's quads were 10-40 % of the side off and their reads 6-17 wrong, but
    # ECC from them reached the true corners (<= 2 px) on 16 of 26, where the band read then has
    # 0-3 wrong. Seed 320, 60 glare + occlusion frames: ids 7, 23, 101 33 -> 39 right, ids 0, 10
    # 32 -> 37, wrong 1 / 2 as before; fresh full draws (300 frames each) 9501 / 9503 (ids 7, 23,
    # 101) 257 -> 260, 263 -> 268, 9502 / 9504 (ids 0, 10) 278 -> 280, 269 -> 273, no frame lost,
    # wrong 2 / 6 / 1 / 2 as before; 0 false poses on 2000 clutter frames each pad (seeds 9511 /
    # 9512). For the pad's own CNN, a lone layer whose cells do not read (_banded_lone): default
    # pad seed 320 36 -> 40, fresh 9505 / 9506 266 -> 270, 267 -> 272, wrong 0 / 2 / 3 as before,
    # 0 false poses on 2000 clutter frames (seed 9513); and a sure quad it names whose reads fail,
    # after the nesting as the any-pad CNN's (2026-12-24): 9612 / 9622 / fresh 9651 / 9652 / 9661 /
    # 9662 +2 / 0 / +1 / +2 / +1 / +2 of 300, none lost, 0 false poses on 3000 clutter frames (seeds 9654, 9656)
    # (docs/detector.md, "An occluder's band, from the rings")
    band_margin: int = 6  # as line_code_margin: the family's codes differ in >= 12 cells
    band_align_max_move: float = 0.6
    band_align_min_cc: float = 0.5
    band_reads_per_pass: int = 4  # ... at most this many alignments a pass (each 25-60 ms for tags of
    # 70-300 px here)
    code_occluded_unknown: bool = True  # code cells a dark occluder covers, as the tag's white ring
    # shows, are unknown, not wrong (cells.py); analysis seeds 100/101 of the severe bench: +1 and
    # +4 poses of 300 on the default pad, +0 and +1 on ids 7/23/101, no more wrong, 0 false
    # a candidate the CNN calls "not the pad" less surely than this is refined on its edges and
    # shown to it again (once): the CNN is sensitive to corners 2 % off under glare (a quad it
    # refused at 0.88 it accepted at 0.98 on the true corners). Analysis seeds 100 / 101 of the
    # severe bench: +3 and +0 poses of 300, no wrong ones (the default pad's model only; see
    # _verify); 0 turns it off
    verifier_retry_below: float = 0.95
    verifier_confirm_threshold: float = 0.5  # below verifier_threshold, a candidate is accepted
    # only if its cells also read as the layer's code: two independent pieces of evidence
    min_layer_px: float = 8.0
    band_squared_reads: int = 2  # alignments a pass for reading a sure quad whose band read failed
    # again, from the quad made square on the side that reads best (_squared_for_band; 0: off),
    # beyond band_reads_per_pass: with those shared, the quads' own reads left none for it
    candidate_read_max_mismatch: int = 2  # a read that fails on the CNN's corners of a quad may pass
    # on the quad's own corners, edge-refined, with at most this many wrong cells (_candidate_corners;
    # -1: off). A second read on other corners: at the sure read's 8, a bar and glare over an 80 px
    # tag let a layer 7 px off through (severe glare + occlusion seed 3, frame 9: a pose 7.7 % off)
    verifier_threshold: float = 0.97  # the CNN alone: false-positive rate 6.9e-5 on 102k held-out not-a-pad
    # patches with the bundled model, validation accuracy 99.59 % (MODEL_CARD.md; at 0.9: 1.1e-4, 99.70 %)
    # a pose from CNN-verified layers alone: its covariance times this. Its corners are the CNN's,
    # edge-refined: on bench --hard --severe (seeds 100, 21) the Mahalanobis distance of their
    # position error had median 2.3 / p99 12.4 against 0.7 / 6.3 for poses with a decoded layer
    cnn_cov_scale: float = 9.0
    # a pose whose corners are guesses under adverse light (no decoded layer, or the frame seen
    # deblurred or contrast-normalised): its position covariance plus (adverse_range_sd x range)^2
    # per axis. Their corner errors are biased (glare, blur, an occluder's edge), not the
    # solver's corner noise. Chosen on severe seeds 100 + 101; fresh 5150 / 6060, undecoded poses
    # outside the 99 % ellipsoid 15.9 -> 0.7 % / 20.9 -> 2.2 % (docs/detector.md, "Covariance
    # under adverse frames"); 0: off
    adverse_range_sd: float = 0.004
    unread_range_sd: float = 0.05  # a pose of CNN layers alone none of whose layers has code_min_known
    # code cells read (its corners are the CNN's, unchecked by any cell): its position covariance
    # plus (unread_range_sd x range)^2 more. Fresh severe runs 10072 / 10073 (ids 7, 23, 101 and
    # 0, 10): five of their seven wrong poses were such, 5.5-16 % off with position sd 1-9.5x under
    # the error (docs/detector.md, "A sure layer whose cells read 6 wrong of many"); 0: off
    nest_from_verified: bool = True  # a CNN-accepted layer predicts the others, like a decoded one
    nest_agree: float = 0.03  # ... and its predictions keep their corners unless the edge refinement
    # moves none by more than this share of the side (glare pulls it 4-5 px off where the prediction
    # from a large layer is within 1 px); 0: the refinement always stands
    max_verify: int = 16  # candidates per frame the CNN sees (nested predictions first, then the largest)
    edge_candidates_when_decoded: bool = False  # True: also search edges when a layer decoded (slower)
    # nothing decoded or verified: quads from straight edge segments (lines.py), for borders a glare
    # blob or an occluder breaks (about 10 ms at any frame size, only on those frames)
    line_candidates: bool = True
    # after the nesting: when every layer found is a CNN layer cut by the frame edge (never posed:
    # its corners are guesses) and the nesting found none whole, the line stage and the corner
    # model run as for a frame with nothing found (a close view, the outer layer cut, a bar across
    # the middle layer's border). Fresh draws +3 right of 680, none lost or wrong (docs/detector.md,
    # "A frame with only cut layers found"); False: any layer found ends the search
    search_past_cut_layers: bool = True
    whole_layers_first: bool = True  # of CNN layers that disagree (consistent_layers), nothing
    # decoded and both reading as their code, the one whose whole printed tag is in view wins
    # over one cut by the frame edge (which never enters the pose), before the CNN's score. Fresh
    # draws +2 right of 700 (10147 all 0 of 300, 10148 partial classes +2 of 200, 10149 ids 7, 23,
    # 101 partial classes 0 of 200), none lost or wrong; 0 false poses on 2000 clutter frames
    line_every: int = 1  # video (capture times given): on a run of frames with nothing found, the
    # line stage runs on every this-many-th (it costs about 10 ms a frame, at any size, on its own
    # thread); frames without times get it every time. It was 3: once a layer found predicts the
    # others, line quads feed more poses (severe videos seed 100: 65.0 -> 73.1 % at 1)
    # nothing decoded, and no other stage's quad accepted: quads from the dense corner model
    # (proposals.py, the whole frame at 320x180, 5-6 ms), judged by the CNN as any candidate.
    # Last, not first: ahead of the contour quads they took the CNN's budget and skipped the line
    # stage (severe seed 100: 63.7 -> 61.7 % first, 66.0 % last)
    corner_proposals: bool = True
    squared_sides: bool = True  # a CNN quad whose cells do not read (the oriented CNN's lone layer,
    # the any-pad CNN's sure quad): made square on each side in turn, an occluder's edge may have
    # taken one, and read again (_squared). Severe seeds 100-102 and 9201-9203, three pads: +18
    # right of 2400, none lost, no wrong more; docs/detector.md, "A quad an occluder cut"
    # the default pad: a candidate its own CNN refuses is judged again by the any-pad CNN, trained
    # on the severe bench's adverse classes; what it accepts enters only when its cells read as a
    # layer's code, and a pose its layers make implausible is solved again without it
    # (docs/detector.md, "A second opinion"). It helped beside model v7 (severe seeds 100 / 101:
    # 67.7 -> 68.7 %, 68.7 -> 70.7 %); beside v8, trained on those classes too, it changed no pose
    # on severe seeds 100 / 101 / 31337 / 2468 nor on `bench --hard` seeds 11 / 31, and cost its
    # second CNN pass (clutter frames 60 -> 68-73 ms). Off since 2026-12-21; other pads have only
    # the any-pad model
    fallback_verifier: bool = False
    parallel_lines: bool = True  # the line stage on a second thread, beside the contour stage and
    # the CNN (a frame with nothing decoded then waits for the longer of the two, not their sum)
    # video: when nothing decodes, the layers of the last pose with a decoded layer (within
    # prior_timeout_s) are followed into this frame by optical flow (Lucas-Kanade on a grid over
    # the largest layer, a RANSAC homography); one enters only when the CNN accepts it and its cells
    # read as its code, and a pose from them obeys every rule for CNN-only poses. Severe videos,
    # fresh seed 21: 28.9 -> 42.8 % of adverse frames, 0 wrong (docs/detector.md, "Video: tracking")
    track: bool = True
    roi: bool = True  # video: decode only around where the pad was (capture times within prior_timeout_s)
    roi_margin: float = 1.0  # ... grown by this share of its size on every side (and 48 px)
    roi_full_every: int = 10  # ... and the whole frame every this many frames (a second pad, a jump)
    outlier_px: float = 1.5  # an undecoded layer missed by more than this (px RMS) after the joint solve ...
    outlier_ratio: float = 4.0  # ... and by this many times the decoded layers' residual is dropped
    max_reproj_px: float = 1.5  # a pose is flagged (not good) beyond this RMS ...
    max_reproj_frac: float = 0.02  # ... plus this share of its smallest layer's side (blur grows with size)
    # a flagged pose of two or more layers is solved again without each undecoded one, and the
    # best pose left that is not implausible for its layers stands (what is left must stand
    # alone: a decoded layer, two found apart, or one whose cells read). A smaller CNN layer a
    # few px off holds the joint pose to its own limit: on fresh severe draws 9961-9964 (three
    # pads) +2 / +3 / 0 / +1 right of 300 at the full limit, no wrong more, 0 false poses on 2000
    # clutter frames; with drop_one_margin, fresh 9971 / 9972 +1 / +1 (docs/detector.md, Integrity)
    drop_one_flagged: bool = True
    # ... and the pose left must fit within this share of its layers' limit: the flag says a
    # corner is off, so what is left must fit clearly, not barely. Of the six poses gained on those
    # draws five left 0.02-0.28 of it (0.05-1.25 % off in range), one 0.64 (1.1 %); test seed 4's
    # smeared outer layer alone 0.75 (4.4 % off). Chosen there; fresh draws in docs/detector.md
    drop_one_margin: float = 0.5
    single_layer_reproj_scale: float = 0.7  # a lone layer's limit times this: its 4 corners leave
    # 2 of 8 coordinates to spare, so corner noise leaves about half the RMS it leaves on three
    # layers (18 of 24), sqrt(2/8) / sqrt(18/24) = 0.58. A line quad with one corner run 65 px up a
    # glare blob made a good pose 24 % off at 4.06 px (limit 4.6; seed 9812 frame 47); at 0.58 a
    # right one at 1.89 px on a 65 px tag was flagged (9822), at 0.7 none of 2700 frames (9811-9833)
    # fog, haze, dusk: when nothing decodes in a frame whose grey levels span less than
    # low_contrast_span (1st-99th percentile), decode again on a denoised, locally normalised
    # copy (docs/detector.md, Low contrast); the rest of the frame's stages then use that copy
    low_contrast_retry: bool = True
    low_contrast_span: float = 80.0
    # motion blur: when no stage found a good pose and the frame's gradients lie along one
    # direction (structure-tensor coherence at least deblur_min_coherence: 0.18-0.77 on 15-45 px
    # blurs, at most 0.09 on 40 clutter frames), the blur's direction and length are estimated
    # from the frame and a Wiener filter undoes it; a restored copy that decodes goes through
    # every stage again (deblur.py). It ran first, on every frame where nothing decoded, until
    # 2026-12-21: 1.8x the median severe frame's time, so it was opt-in. Last, severe seeds
    # 100 / 101: 68.7 -> 70.7 %, 70.7 -> 72.0 %, wrong poses 0 / 2 as before (docs/detector.md,
    # "Undoing motion blur")
    deblur_retry: bool = True
    deblur_every: int = 3  # video (capture times given): on a run of frames without a pose, the retry
    # runs on every this-many-th (water smeared by 15-45 px without the pad passes the coherence gate,
    # 0.48-0.62, and the retry added 150-220 ms a frame here: a filter and a decode per candidate
    # length); frames without times get it every time, and so do video frames while the last
    # pose is recent (deblur_while_recent, within prior_timeout_s): a fast turn that smears the
    # pad is when the retry pays (severe videos, docs/detector.md "Undoing motion blur")
    deblur_while_recent: bool = True
    search_every: int = 3  # video (capture times given), no pose within search_after_s: the costly
    # retries (the low-contrast retry and every stage on its normalised copy, the line stage, the
    # corner model, the motion-blur retry) run on every this-many-th frame, the plain decoder, the
    # contour quads and the CNN on every one; the motion-blur retry counts those frames only
    # (deblur_every of them). Frames with nothing in them (open water on the approach) cost
    # 200-300 ms, 0.7-1.2 s on every third, and `land --sim` spent 37 of its 43 s on its
    # first 4.5 s (docs/detector.md, "Searching"). Without times every frame gets everything
    search_after_s: float = 1.0
    # ... and so is a video frame where the pad has left the view: the pad's centre, moved on from
    # the last two poses at their image velocity, is outside the frame. In `land --sim` the pad swept
    # out of the frame's left edge at t = 3.95 s and every frame got every retry for the next second:
    # 8 of the run's 18 s of detection (docs/detector.md, "Searching"). A pad lost inside the frame
    # (a smear, glare, spray, a partial view near the deck) keeps every retry
    search_left_view: bool = True
    deblur_min_coherence: float = 0.15
    # an edge in front of the smear changing along the motion faster than this many times the frame's
    # grey range over the blur's length (a sharp bar, a clipped glare blob) is smeared by the blur
    # before the filter, which would ring there (deblur.sharp_edges_tapered); 0: off. Chosen on
    # seeds 300 / 301 (motion blur + occlusion 73 -> 78, + glare 77 -> 88 of 100); fresh 9301-9303
    # (three pads, all classes) +4 / +1 / +4 right of 300, wrong -1 / -2 / 0; smeared clutter
    # (1000 frames each, seeds 9311 / 9312) 0 poses
    deblur_sharp_ratio: float = 4.0
    # a foggy frame's blur is also searched for (deblur.faint_blurs: a kernel grid, each judged by
    # how two-toned the frame's strongest window is once restored), beside the two-step estimate:
    # its best kernel is tried after that one's. Designed on seeds 100 / 330 (low contrast + motion
    # blur), the filter's noise ratio for it chosen on 9421-9423; fresh 9425 / 9426 / 9427 (three
    # pads, 60 frames each) 38 -> 44, 33 -> 36, 42 -> 49 right, wrong 0 / 3 / 0 as before (43 / 36 /
    # 49 once the search skips frames where no window stands out, chosen on 9425 and open water);
    # then fresh 9428 / 9429 37 -> 40, 42 -> 49, wrong 1 / 1 as before. The price, on a foggy frame
    # left without a pose that has something standing out: foggy clutter 170 -> 488 ms median
    # (smeared too: 208 -> 602; seed 9445), for the search (about 135 ms), a filter and a decode,
    # and the restored copy's pass; open water 195 / 185 ms off / on (docs/detector.md, "Undoing
    # motion blur")
    deblur_faint_search: bool = True
    # a quad the CNN is sure of (verifier_threshold) whose cells do not read, on a frame smeared
    # along one direction (the coherence gate above; the blur's length and direction as deblur.py
    # estimates them, each candidate length tried): its layer's printed tag smeared by that blur is
    # aligned to the frame (align.py, ECC), and the layer stands where the fit correlates at least
    # blur_align_min_cc and its own code explains the frame better than every other code of the
    # family in every turn, by more than blur_code_margin (align.code_margin); < 0: off, the
    # default. A 15-45 px smear mixes every cell with its neighbours: the true corners of layers
    # the CNN accepted at 1.00 read 6-19 cells wrong (motion blur + occlusion, seeds 100 / 101).
    # Measured at 0 (2026-12-22, before the per-pass cap below): severe tuning seeds 100 / 101 (600
    # frames each) +1 / +1 right, no wrong more; fresh 8961-8964 (all three pads, 300 each) +1 / +3
    # / +0 / +1, none; test seeds 1-20 (40 frames each, with the cap) +5 right, +2 wrong; 0 false
    # poses on 1000 frames each of clutter smeared by 15-45 px (seeds 8977 / 8978, both pads). Held
    # against 32 codes instead of the family it gained +3 / +3 on 100 / 101, but made 8 false poses
    # in the first 800 frames of two such draws (docs/detector.md, "Reading the smeared code").
    # Off until its wrong poses are understood
    blur_code_margin: float = -1.0
    blur_align_min_cc: float = 0.55
    blur_reads_per_pass: int = 3  # ... at most this many a pass over a frame (each about 50-100 ms:
    # two fits and the family's codes; the any-pad model is sure of many quads on smeared water)
    # where no candidate length's restoration decodes, the first one tried (the deepest cepstrum
    # dip; on a foggy frame below the coherence gate, the denoised copy's) goes through every stage:
    # the CNN, the cell reads and the alignment find layers libapriltag cannot decode there (a sharp
    # glare blob or occluder over the smeared tag rings through the filter). Severe tuning seeds
    # 100 / 101: 250 -> 255 and 242 -> 245 right poses, one wrong more (5.2 % off); fresh 8901 /
    # 8902 253 -> 259, 239 -> 242, none more; blurred clutter 168 -> 278 ms a frame, 0 false
    # poses either way (docs/detector.md, "Undoing motion blur")
    deblur_undecoded_pass: bool = True
    restored_then_captured: bool = True  # where a smeared frame's first pass left its band reads and
    # squared quads for the restored copy's pass and that pass made no good pose, the frame as
    # captured once more with them (Detector._wait_for_restored)
    # a smeared frame where nothing decoded: the CNN places a layer's corners on the smear's outer
    # ends, and the pose comes out 5-7 % short (motion blur + occlusion, ids 7, 23, 101). Each CNN
    # layer at least smear_fit_min_side px wide is fitted by its printed tag (align.py, ECC; glare's
    # clipped pixels left out), sharp and smeared by each blur the frame's estimate offers that is
    # at most smear_fit_max_blur of the side; the best fit stands where it correlates at least
    # smear_fit_min_cc (> 1: off). The nested layers smaller than a layer so fitted, their corners
    # still on the smear, stay out of the pose (a 37 px middle layer 5 px off on every corner
    # flagged the fitted outer layer's pose, right to 0.3 %, for its reprojection error). A longer
    # blur than 0.3 of the side smears what lies around the tag (unknown to the template) over a
    # third of it: there the fits were worse than the CNN's corners (docs/detector.md, "A smeared
    # layer fitted by its smeared code")
    smear_fit_min_cc: float = 0.6
    smear_fit_min_side: float = 60.0
    smear_fit_max_blur: float = 0.3
    layer_weight_power: float = 2.0  # a layer's corners weigh (its side / the largest's)^this in the joint
    # PnP; 0 = all corners alike (the paper). Equal weights let the 5x smaller layers' corner errors
    # pull the range: p95 range error at 0.5-1.5 m 0.037-0.074 % -> 0.020-0.050 % (6 bench seeds, offline)

    def apriltag_for(self, width_px: int) -> DetectorParams:
        """libapriltag's settings for frames (or regions) this wide: the widest tier they reach."""
        params = self.apriltag
        for tier in sorted(self.large_frames, key=lambda tier: tier.min_width_px):
            if width_px >= tier.min_width_px:
                params = replace(self.apriltag, quad_decimate=tier.quad_decimate, nthreads=tier.nthreads)
        return params

    def __post_init__(self) -> None:
        if not 0 < self.layer_tol < 1:
            raise ConfigError(f"layer_tol must be in (0, 1), got {self.layer_tol}")
        if not (np.isfinite(self.decoded_recentre_cell_px) and self.decoded_recentre_cell_px >= 0):
            raise ConfigError(f"decoded_recentre_cell_px must be >= 0 (px per cell; 0: off), got "
                              f"{self.decoded_recentre_cell_px}")
        if not (np.isfinite(self.decoded_refine_min_cell_px) and self.decoded_refine_min_cell_px >= 1):
            raise ConfigError(f"decoded_refine_min_cell_px must be >= 1 (px per cell), got "
                              f"{self.decoded_refine_min_cell_px}")
        if not 0 <= self.verifier_threshold <= 1:
            raise ConfigError(f"verifier_threshold must be in [0, 1], got {self.verifier_threshold}")
        for tier in self.large_frames:  # each checks its own settings (LargeFrames)
            if not isinstance(tier, LargeFrames):
                raise ConfigError(f"large_frames must hold LargeFrames(min_width_px, quad_decimate, nthreads), "
                                  f"got {tier!r}")
        if not (np.isfinite(self.single_layer_reproj_scale) and 0 < self.single_layer_reproj_scale <= 1):
            raise ConfigError(f"single_layer_reproj_scale must be in (0, 1] (1: a lone layer's limit as any pose's), "
                              f"got {self.single_layer_reproj_scale}")
        if not 0 <= self.layer_weight_power <= 8:
            raise ConfigError(f"layer_weight_power must be in [0, 8], got {self.layer_weight_power}")
        if not self.deblur_sharp_ratio >= 0:
            raise ConfigError(f"deblur_sharp_ratio must be >= 0 (0: off), got {self.deblur_sharp_ratio}")
        if not 0 <= self.deblur_min_coherence <= 1:
            raise ConfigError(f"deblur_min_coherence must be in [0, 1], got {self.deblur_min_coherence}")
        if not 0 <= self.verifier_retry_below <= 1:
            raise ConfigError(f"verifier_retry_below must be in [0, 1] (0: off), got {self.verifier_retry_below}")
        if not 0 <= self.verifier_confirm_threshold <= self.verifier_threshold:
            raise ConfigError(f"verifier_confirm_threshold must be in [0, verifier_threshold], got "
                             f"{self.verifier_confirm_threshold}")
        if not (isinstance(self.line_every, int) and self.line_every >= 1):
            raise ConfigError(f"line_every must be a whole number >= 1, got {self.line_every!r}")
        if not (isinstance(self.search_every, int) and self.search_every >= 1):
            raise ConfigError(f"search_every must be a whole number >= 1, got {self.search_every!r}")
        if not (np.isfinite(self.search_after_s) and self.search_after_s >= 0):
            raise ConfigError(f"search_after_s must be >= 0 seconds, got {self.search_after_s}")
        if not (np.isfinite(self.drop_one_margin) and 0 < self.drop_one_margin <= 1):
            raise ConfigError(f"drop_one_margin must be in (0, 1] (a share of the pose's limit), got {self.drop_one_margin}")
        if not (isinstance(self.deblur_every, int) and self.deblur_every >= 1):
            raise ConfigError(f"deblur_every must be a whole number >= 1, got {self.deblur_every!r}")
        if not (np.isfinite(self.line_code_min_side_px) and self.line_code_min_side_px >= 0):
            raise ConfigError(f"line_code_min_side_px must be >= 0 (pixels), got {self.line_code_min_side_px}")
        if not (np.isfinite(self.unread_range_sd) and 0 <= self.unread_range_sd < 1):
            raise ConfigError(f"unread_range_sd must be in [0, 1) (a share of the range), got {self.unread_range_sd}")
        if not (np.isfinite(self.adverse_range_sd) and 0 <= self.adverse_range_sd < 1):
            raise ConfigError(f"adverse_range_sd must be in [0, 1) (a share of the range), got {self.adverse_range_sd}")
        if not (np.isfinite(self.cnn_cov_scale) and self.cnn_cov_scale >= 1):
            raise ConfigError(f"cnn_cov_scale must be >= 1, got {self.cnn_cov_scale}")
        if not (np.isfinite(self.code_align_min_cc) and self.code_align_min_cc >= 0):
            raise ConfigError(f"code_align_min_cc must be a correlation >= 0 (above 1: off), got {self.code_align_min_cc}")
        if not 0 <= self.nest_agree < 1:
            raise ConfigError(f"nest_agree must be in [0, 1) (a share of the side; 0: always refine), got {self.nest_agree}")
        for name, lo, hi in (("cut_layer_max_mismatch", 0, 48), ("code_other_known", 0, 48), ("code_other_max", -1, 48),
                             ("line_code_max_mismatch", 0, 48), ("fog_glare_max_mismatch", -1, 48),
                             ("line_code_margin", -1, 48), ("band_max_mismatch", -1, 48),
                             ("candidate_read_max_mismatch", -1, 48), ("lone_read_max_mismatch", 0, 48),
                             ("gate_read_max_mismatch", 0, 48), ("band_margin", 0, 48)):
            v = getattr(self, name)
            if not (isinstance(v, int) and lo <= v <= hi):
                raise ConfigError(f"{name} must be a whole number of code cells in [{lo}, {hi}], got {v!r}")
        if not (np.isfinite(self.blur_code_margin) and -1 <= self.blur_code_margin <= 1):
            raise ConfigError(f"blur_code_margin must be a correlation's lead in [0, 1] (< 0: off), "
                              f"got {self.blur_code_margin}")
        if not (isinstance(self.blur_reads_per_pass, int) and 0 <= self.blur_reads_per_pass <= 64):
            raise ConfigError(f"blur_reads_per_pass must be a whole number in [0, 64], got {self.blur_reads_per_pass!r}")
        if not (np.isfinite(self.blur_align_min_cc) and 0 <= self.blur_align_min_cc <= 1):
            raise ConfigError(f"blur_align_min_cc must be a correlation in [0, 1], got {self.blur_align_min_cc}")
        for name in ("band_reads_per_pass", "band_squared_reads"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 64):
                raise ConfigError(f"{name} must be a whole number in [0, 64], got {v!r}")
        if not (np.isfinite(self.band_align_max_move) and 0 < self.band_align_max_move <= 1):
            raise ConfigError(f"band_align_max_move must be a share of the side in (0, 1], got {self.band_align_max_move}")
        if not (np.isfinite(self.smear_fit_min_cc) and self.smear_fit_min_cc >= 0):
            raise ConfigError(f"smear_fit_min_cc must be a correlation >= 0 (above 1: off), got {self.smear_fit_min_cc}")
        if not (np.isfinite(self.smear_fit_min_side) and self.smear_fit_min_side >= 0):
            raise ConfigError(f"smear_fit_min_side must be >= 0 (pixels), got {self.smear_fit_min_side}")
        if not (np.isfinite(self.smear_fit_max_blur) and self.smear_fit_max_blur > 0):
            raise ConfigError(f"smear_fit_max_blur must be > 0 (the blur's length over the side), "
                              f"got {self.smear_fit_max_blur}")
        if not (np.isfinite(self.band_align_min_cc) and 0 <= self.band_align_min_cc <= 1):
            raise ConfigError(f"band_align_min_cc must be a correlation in [0, 1], got {self.band_align_min_cc}")
        if not (isinstance(self.line_corner_quads, int) and 0 <= self.line_corner_quads <= 64):
            raise ConfigError(f"line_corner_quads must be a whole number of quads in [0, 64] (0: none), "
                              f"got {self.line_corner_quads!r}")
