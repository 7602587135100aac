"""The detector: a frame in, every visible layer and the pad's pose out.

Stages (Algorithm 1 steps 1-3), each in its own module, in the order they run:
decode (libapriltag) -> candidates (edges, nested predictions) -> verify (CNN hook) ->
corner refinement -> layer check (nested geometry, on the refined corners) -> PnP over
all kept layers (eqs. 31-35).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import replace

import numpy as np

from nestedtag.apriltag import as_gray_u8
from nestedtag.geometry.camera import Camera
from nestedtag.geometry.pnp import PnPResult, reprojection_rms, solve_pnp, unit_vector
from nestedtag.geometry.quad import apply_homography, homography_from_quads, mean_side, squared_on_side
from nestedtag.pad import BORDER_CELLS, TOTAL_CELLS, PadSpec

from .align import align_to_code, code_margin
from .candidates import find_candidates, quad_overlaps
from .cells import banded_readings, best_other_code, cell_agreement, cell_agreement_any_order
from .config import DetectorConfig, LargeFrames
from .contrast import low_contrast, normalise_contrast, occluder_pixels, unknown_pixels
from .decode import Decoder, LayerDetection
from .layers import consistent_layers
from .lines import line_quads
from .refine import refine_corners
from .result import FrameResult, Pose
from .verify import Verdict, Verifier

__all__ = ["Detector", "DetectorConfig", "FrameResult", "LargeFrames", "Pose"]


class Detector:
    """Finds the nested pad in frames and solves its pose.

    >>> det = Detector(PadSpec.load("pad.yaml"), Camera.default())   # doctest: +SKIP
    >>> res = det.detect(frame, t=0.033)                              # doctest: +SKIP
    >>> res.pose.t_cp                                                    # doctest: +SKIP
    """

    def __init__(self, pad: PadSpec, camera: Camera | None = None, config: DetectorConfig = DetectorConfig(),
                 verifier: Verifier | None | str = "default") -> None:
        """verifier: "default" loads the bundled ONNX CNN for this pad's ids (the default pad's own
        model, or the any-pad model for every other pad); None turns it off (candidates are then
        reported, never used for pose); or any Verifier."""
        self.pad = pad
        self.camera = camera or Camera.default()
        self.config = config
        self._fallback: Verifier | None = None  # the any-pad CNN, for the pad's own CNN's refusals
        if isinstance(verifier, str):
            if verifier != "default":
                raise ValueError(f"verifier must be 'default', None or a Verifier, got {verifier!r}")
            from .onnx_verifier import bundled_model_for, load_any_pad_verifier, load_default_verifier

            ids = tuple(layer.tag_id for layer in pad.layers)
            verifier = load_default_verifier(ids)
            if verifier is None:
                warnings.warn(f"this install has no verifier CNN for a pad with ids {ids} ({bundled_model_for(ids)} "
                              "is missing): decoding only (reinstall, or train one with `nestedtag train`)",
                              stacklevel=2)
            elif config.fallback_verifier and not verifier.any_ids:
                self._fallback = load_any_pad_verifier()
        self.verifier = verifier
        self._proposer = None
        if verifier is not None and config.corner_proposals:
            from .proposals import CORNER_MODEL, load_default_proposer

            self._proposer = load_default_proposer()
            if self._proposer is None:
                warnings.warn(f"this install has no corner model ({CORNER_MODEL} is missing): the detector runs "
                              "without its last candidate stage (reinstall, or train one with "
                              "`nestedtag train-corners`)", stacklevel=2)
        self._decoder = Decoder(pad, config.apriltag_for)
        self._retry: Decoder | None = None
        self._lines = None  # the line stage's thread (_line_worker)
        self._cams: dict[tuple[int, int], Camera] = {}
        self._prior: tuple[float | None, np.ndarray] | None = None
        self._last_seen: tuple[float | None, np.ndarray] | None = None  # (t, corners) of the last pose
        self._seen_before: tuple[float | None, np.ndarray] | None = None  # ... and of the one before it
        self._track_ref: tuple[float, np.ndarray, list] | None = None  # (t, half-size gray, [(layer, corners)])
        self._ref_coherence: tuple[np.ndarray, float] | None = None  # (the reference's half-size gray, its coherence)
        self._frames_since_full = 0
        self._frames_since_lines = 0  # frames since the line stage last ran (video: line_every)
        self._second_opinions = 0  # this frame's verdicts from the fallback CNN
        self._frames_since_deblur = 0  # video: frames since the motion-blur retry last ran (deblur_every)
        # video, searching: frames since the costly retries last ran (search_every); None: never
        self._frames_since_search: int | None = None
        self._search_now = True  # whether this frame gets them (detect)
        self._blur_memo: tuple[np.ndarray, list[tuple[int, float]]] | None = None  # (frame, its blurs): _blurs_of
        self._blur_aligned: set[int] = set()  # the pass's layers placed by _blur_read (their corners stay)
        self._blur_seen = True  # whether the pass's frame is as captured (smeared), not a restored copy
        self._blur_reads = 0
        self._band_reads = 0
        self._squared_due: list = []  # see _squared_last
        self._deferred = False  # this frame's first pass left a stage for the restored copy (_wait_for_restored)
        self._no_wait = False  # a pass that does not wait for it
        self._restore_due = False  # whether this frame gets the motion-blur retry (detect)
        self._captured: np.ndarray | None = None  # the frame as captured (gray), for a restored copy's band reads
        self._band_due: list = []  # see _banded_last

    def camera_for(self, w: int, h: int) -> Camera:
        """The camera for frames of this size (K rescaled once per size, with a warning)."""
        cam = self._cams.get((w, h))
        if cam is None:
            if (w, h) != (self.camera.width, self.camera.height):
                warnings.warn(f"frames are {w}x{h} but camera {self.camera.name!r} is calibrated at "
                              f"{self.camera.width}x{self.camera.height}: rescaling K", stacklevel=3)
            cam = self._cams[(w, h)] = self.camera.scaled_to(w, h)
        return cam

    def detect(self, image: np.ndarray, t: float | None = None, up_c: np.ndarray | None = None) -> FrameResult:
        """Detect the pad in a gray, BGR or BGRA uint8 frame captured at time ``t`` (s).

        up_c : (3,) the world's up in the camera frame at capture, from the vehicle's attitude
            and the camera mount (``R_bc.T @ R_wb.T @ [0, 0, 1]``), or None. For a pad lying
            about level it is where the pad's normal points: it chooses between the two planar
            solutions when both explain the corners and no recent pose does (small far layers;
            see docs/detector.md, "Planar twins").
        """
        if up_c is not None:  # checked here: the solver's ValueError would only drop the pose
            up_c = unit_vector(up_c, "up_c (the world's up in the camera frame, from the vehicle's attitude)")
        before = self._state()
        self._second_opinions = 0
        self._blur_memo = None
        self._deferred = False
        gray = as_gray_u8(image)  # once a frame: every pass reads it
        self._captured = gray
        self._search_now = self._search_due(t, gray.shape)
        # whether the motion-blur retry can run on this frame: only then do stages wait for it
        self._restore_due = self.config.deblur_retry and self._search_now and self._deblur_due(t)
        res = self._detect(gray, t, up_c)
        if self._second_opinions and res.pose is not None and not res.pose.good:
            # layers the any-pad CNN accepted made the pose implausible (each alone was right, the
            # joint pose not: severe seeds 100 / 101, one frame each): the frame again without it
            fallback, self._fallback = self._fallback, None
            try:
                res = self._again(before, res, gray, t, up_c)
            finally:
                self._fallback = fallback
        res.timings_ms["deblur"] = 0.0
        if self.config.deblur_retry and (res.pose is None or not res.pose.good) and self._search_now \
                and self._deblur_due(t):
            # no stage found the pad: a frame smeared along one direction, its blur undone, goes
            # through every stage again where it decodes or deblur_undecoded_pass (deblur.py)
            self._frames_since_deblur = 0
            t0 = time.perf_counter()
            restored = self._deblurred(gray)
            spent = (time.perf_counter() - t0) * 1e3
            res.timings_ms["total"] += spent  # and so in a second pass's total
            if restored is not None:
                res = self._again(before, res, restored, t, up_c, "deblurred")
            res.timings_ms["deblur"] = spent
        elif self._search_now:
            # counted on frames with a pose too (as line_every): the first frame that loses the
            # pad after a run of good ones gets the retry at once. Searching, only the frames
            # that get the costly retries count
            self._frames_since_deblur += 1
        if self._deferred and self.config.restored_then_captured and (res.pose is None or not res.pose.good):
            # the stages that waited for the restored copy, whose pass found no pose either: the frame
            # as captured again, without the wait (a bar's straight edges pass for a smear: on severe
            # seed 9701 frame 45 the band read then ran on a ringing restored copy only, and failed)
            self._no_wait = True
            try:
                res = self._again(before, res, gray, t, up_c)
            finally:
                self._no_wait = False
        self._captured = None  # not the caller's frame beyond the call
        return res

    def _search_due(self, t: float | None, shape: tuple) -> bool:
        """Whether this frame gets the costly retries: always without capture times or with a
        pose within search_after_s (unless the pad has left the view since, _left_view), else
        every search_every-th frame (counted here)."""
        cfg = self.config
        seen = self._last_seen[0] if self._last_seen is not None else None
        recent = seen is not None and t is not None and 0 <= t - seen <= cfg.search_after_s \
            and not (cfg.search_left_view and self._left_view(t, shape))
        if t is None or cfg.search_every == 1 or recent:
            self._frames_since_search = 0
            return True
        due = self._frames_since_search is None or self._frames_since_search + 1 >= cfg.search_every
        self._frames_since_search = 0 if due else self._frames_since_search + 1
        return due

    def _left_view(self, t: float, shape: tuple) -> bool:
        """Whether the pad's centre (the mean of the last pose's corners: its layers are
        concentric), moved on to ``t`` at its image velocity between the last two poses, is
        outside the frame. False with fewer than two timed poses, or two more than search_after_s
        apart (a velocity over a gap says nothing of where the pad went)."""
        if self._seen_before is None or self._seen_before[0] is None:
            return False
        (t0, p0), (t1, p1) = self._seen_before, self._last_seen
        if not 0 < t1 - t0 <= self.config.search_after_s:
            return False
        c0, c1 = p0.mean(axis=0), p1.mean(axis=0)
        x, y = c1 + (c1 - c0) * (t - t1) / (t1 - t0)
        h, w = shape[:2]
        return not (0 <= x <= w - 1 and 0 <= y <= h - 1)

    def _deblur_due(self, t: float | None) -> bool:
        """Whether a frame that ended without a good pose gets the motion-blur retry: always
        without capture times, in video while the last pose is recent, else every deblur_every-th."""
        cfg = self.config
        if t is None or self._frames_since_deblur + 1 >= cfg.deblur_every:
            return True
        seen = self._last_seen[0] if self._last_seen is not None else None
        return cfg.deblur_while_recent and seen is not None and 0 <= t - seen <= cfg.prior_timeout_s

    def _again(self, before: tuple, res: FrameResult, image: np.ndarray, t, up_c,
               seen_on: str = "captured") -> FrameResult:
        """A second pass over the frame (``image``: it, or a restored copy) from the state the
        first one started from; its result where its pose is good, else the first's (and the
        first's state)."""
        after = self._state()
        self._set_state(before)
        alt = self._detect(image, t, up_c, seen_on)
        if alt.pose is not None and alt.pose.good:
            alt.timings_ms["total"] += res.timings_ms["total"]
            return alt
        self._set_state(after)
        return res

    def _state(self) -> tuple:
        """What a frame leaves for the next (see reset)."""
        return (self._prior, self._last_seen, self._seen_before, self._track_ref, self._frames_since_full,
                self._frames_since_lines)

    def _set_state(self, state: tuple) -> None:
        (self._prior, self._last_seen, self._seen_before, self._track_ref, self._frames_since_full,
         self._frames_since_lines) = state

    def _detect(self, image: np.ndarray, t: float | None, up_c: np.ndarray | None,
                seen_on: str = "captured") -> FrameResult:
        cfg = self.config
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        gray = as_gray_u8(image)
        cam = self.camera_for(gray.shape[1], gray.shape[0])
        self._blur_aligned = set()  # this pass's layers placed by their code smeared as the frame (_blur_read)
        self._blur_seen = seen_on != "deblurred"  # a restored copy is no longer smeared
        self._blur_reads = 0  # this pass's _blur_read calls (blur_reads_per_pass)
        self._band_reads = 0  # this pass's _banded_reading alignments (band_reads_per_pass)
        self._squared_due = []  # this pass's any-pad quads to square when all else is done (_squared_last)
        self._band_due = []  # ... and those left to read under an occluder's band (_banded_last)
        self._sure_only = set()  # this pass's layers (index in dets) read only at the sure read's level
        cells = gray  # the frame the tags' cells are read on (cells.py)
        glare_cells = None  # a foggy frame with glare: its copy with glare's cells unknown too
        unknown = None  # a foggy frame's pixels that show something in front of the fog
        roi = self._roi(t, gray.shape)
        dets = self._decoder(gray, roi)
        if roi is not None and not self._pad_inside(dets, roi, cam, gray.shape):
            roi = None  # the pad left the region (or part of it did): the whole frame
            dets = self._decoder(gray)
        raw = gray  # the frame as captured (the corner model was trained on such frames)
        if not dets and cfg.low_contrast_retry and self._search_now and low_contrast(gray, cfg.low_contrast_span):
            # the later stages (candidates, CNN, cell read, refinement) use the enhanced copy too:
            # at 3-10 % contrast no edge in the frame itself clears their thresholds
            # the cells are read where the frame shows the pad: an occluder's pixels, filled with
            # the local mean by the normalisation, read as unknown (0), not as wrong. A glare blob's (the
            # parts with clipped pixels) read as white here; as unknown only on glare_cells, where a read
            # must be near-perfect (fog_glare_max_mismatch): with 5 wrong cells allowed, layers with
            # corners beside the blob a few px off made poses 5-8 % off in range
            enhanced, unknown = self._enhanced(gray)
            cells = enhanced.copy()
            cells[occluder_pixels(unknown, gray)] = 0
            if cfg.fog_glare_max_mismatch >= 0 and (gray >= 250).any():
                glare_cells = enhanced.copy()
                glare_cells[unknown] = 0
            gray = enhanced
            dets = self._retry_decoder(gray)
            seen_on = "normalised" if seen_on == "captured" else seen_on
            roi = None
        self._frames_since_full = 0 if roi is None else self._frames_since_full + 1
        t1 = time.perf_counter()
        timings["decode"] = (t1 - t0) * 1e3

        # nothing decoded: the line stage may be wanted below. Its quads come from a second thread
        # started now, beside the contour stage and the CNN; if those find the pad it is not used
        lines_due = (not dets and self.verifier is not None and cfg.candidates.enabled and cfg.line_candidates
                     and self._search_now and (t is None or self._frames_since_lines + 1 >= cfg.line_every))
        line_args = (gray, cfg.candidates.min_side_px)
        line_kw = {"max_corner_quads": cfg.line_corner_quads}
        pending = self._line_worker().submit(line_quads, *line_args, **line_kw) \
            if lines_due and cfg.parallel_lines else None
        quads: list[np.ndarray] = []
        predicted: list[tuple[int, np.ndarray]] = []  # (layer, corners in its order) where the nesting says
        if cfg.candidates.enabled and len(dets) < len(self.pad.layers):
            predicted = self._predicted_quads(gray, dets, cam)
            quads = [q for _, q in predicted]
            # with a decoded layer the nesting says where every other layer is: the edge stage (the
            # detector's costliest, 2-3 ms) only runs when nothing decoded
            if not dets or cfg.edge_candidates_when_decoded:
                quads += find_candidates(gray, cfg.candidates, exclude=[d.corners for d in dets] + quads)
        t2 = time.perf_counter()
        timings["candidates"] = (t2 - t1) * 1e3

        refined: dict[int, np.ndarray] = {}  # mid-score verdicts: corners refined for their code read
        keep: set[int] = set()  # layers whose corners are final as found (not refined again)
        from_nesting: set[int] = set()  # layers found where an undecoded layer's nesting put them
        if self.verifier is not None and quads:
            self._verify(gray, quads[:cfg.max_verify], dets, refined, layers_of=[k for k, _ in predicted],
                         cells=cells, glare_cells=glare_cells, unknown=unknown)
        if not dets and self.verifier is not None and cfg.candidates.enabled:
            # video, nothing decoded or accepted: the last decoded pose's layers, followed here
            tracked = self._tracked_quads(gray, t, unknown)
            if tracked:
                self._verify(gray, [q for _, q in tracked], dets, refined, layers_of=[k for k, _ in tracked],
                             tracked=True, cells=cells, glare_cells=glare_cells, unknown=unknown)
                quads += [q for _, q in tracked]
        def lines_stage(wanted) -> None:
            # quads from straight edge segments, for a border that a glare blob or an occluder
            # breaks (lines.py; on these frames only). wanted(): whether the frame still has nothing
            # to pose from
            self._frames_since_lines = 0
            found = pending.result() if pending is not None else line_quads(*line_args, **line_kw)
            # a line quad is new unless it matches a candidate corner for corner: one at the same
            # place and size with other corners (a skewed contour the CNN refused) deserves its try
            more = [q for q in found.sides if not any(_same_corners(q, o) for o in quads)]
            quads.extend(more)
            if more:
                self._verify(gray, more[:cfg.max_verify], dets, refined, code_always=True, cells=cells,
                             sure_max_mismatch=cfg.line_code_max_mismatch, glare_cells=glare_cells, unknown=unknown)
            if wanted():
                # squares guessed from two sides: the CNN places their corners, and the cells must
                # read as on any quad (severe seeds 100 / 101: with the sure read's 8 wrong cells
                # 4 more wrong poses of 600, with 5 two). Only where the whole printed tag (10 / 6
                # of the border square) would be in view: a guess cut by the frame edge made a
                # layer a cell off, and a nested one after it a wrong pose
                more = [q for q in found.corners if not any(_same_corners(q, o) for o in quads)
                        and _inside(q.mean(0) + (q - q.mean(0)) * _OUTLINE_SCALE, gray.shape)]
                quads.extend(more)
                if more:
                    self._verify(gray, more, dets, refined, code_always=True, cells=cells,
                                 glare_cells=glare_cells, unknown=unknown)

        proposer_due = self._proposer is not None and cfg.candidates.enabled and self._search_now

        def proposer_stage() -> None:
            # the corner model's quads, but not one another stage found as well
            more = [q for _, q in self._proposer(raw)
                    if _inside(q, gray.shape) and mean_side(q) >= cfg.candidates.min_side_px
                    and not any(_same_corners(q, o) for o in quads)]
            if more:
                quads.extend(more)
                self._verify(gray, more[:cfg.max_verify], dets, refined, cells=cells, glare_cells=glare_cells,
                             unknown=unknown)

        if lines_due and not dets:  # nothing decoded or accepted
            lines_stage(lambda: not dets)
        else:
            self._frames_since_lines += 1
        if not dets and proposer_due:  # still nothing
            proposer_stage()
        if self._squared_due:
            self._squared_last(gray, cells, dets, refined)

        def nest():
            # nothing decoded, a layer accepted: the nesting says where the others are, as it does
            # from a decoded layer (occluded or blurred pads: the inner tags are too small for the
            # edge stage, and the CNN alone never makes a pose from one layer)
            nested = self._predicted_quads(gray, [replace(d, corners=refined.get(i, d.corners))
                                                  for i, d in enumerate(dets)], cam, agree=cfg.nest_agree)
            if nested:
                n = len(dets)
                self._verify(gray, [q for _, q in nested], dets, refined, layers_of=[k for k, _ in nested],
                             keep=keep, cells=cells, glare_cells=glare_cells, unknown=unknown)
                quads.extend(q for _, q in nested)
                from_nesting.update(range(n, len(dets)))

        def nest_due() -> bool:
            return (cfg.nest_from_verified and self.verifier is not None and cfg.candidates.enabled and bool(dets)
                    and not any(d.decoded for d in dets) and len({d.layer for d in dets}) < len(self.pad.layers))

        if nest_due():
            nest()
        if self._band_due:
            n = len(dets)
            self._banded_last(gray, cells, dets, refined, unknown)
            if len(dets) > n and nest_due():
                nest()  # from the layers the band reads found
        if cfg.search_past_cut_layers and dets and (lines_due or proposer_due) \
                and not self._poseable(dets, cam, gray.shape):
            # every layer found is a CNN layer cut by the frame edge, and their nesting found no
            # layer that is not: those never enter the pose (their corners are guesses), so the
            # stages for a frame with nothing found run now. A close view with the outer layer cut
            # and a bar across the middle layer's border (no contour quad there) gets the line
            # stage's quads (search_past_cut_layers). After the nesting, not in place of it: line
            # quads taken first for a layer the nesting places right took its place (a fresh glare
            # + occlusion draw, 60 frames: +1 -3 that way)
            n = len(dets)
            if lines_due:
                lines_stage(lambda: not self._poseable(dets, cam, gray.shape))
            if proposer_due and not self._poseable(dets, cam, gray.shape):
                proposer_stage()
            if self._squared_due:
                self._squared_last(gray, cells, dets, refined)
            if len(dets) > n and nest_due():
                nest()
        t3 = time.perf_counter()
        timings["verify"] = (t3 - t2) * 1e3

        code_read = set(refined) if cfg.refine_corners else set()  # read on the corners PnP will use
        # ... and those of them that may make a pose alone: not a read that passed only with more
        # wrong cells than lone_read_max_mismatch (the line stage's sure allowance)
        alone_read = code_read - self._sure_only
        if cfg.refine_corners:
            # the largest decoded layer, which the pose leans on most, refined twice where its cells
            # are small (decoded_recentre_cell_px)
            outer = min((d.layer for d in dets if d.decoded), default=None)

            def final_corners(i: int, d: LayerDetection) -> np.ndarray:
                if i in refined:
                    return refined[i]
                if i in keep:
                    return d.corners
                if not d.decoded:
                    return refine_corners(gray, d.corners)
                return refine_corners(gray, d.corners, cfg.decoded_refine_min_cell_px,
                                      cfg.decoded_recentre_cell_px if d.layer == outer else 0.0)

            dets = [replace(d, corners=final_corners(i, d)) for i, d in enumerate(dets)]
        smeared = set(self._blur_aligned)  # layers placed by their code smeared as the frame is
        if dets and not any(d.decoded for d in dets) and cfg.code_align_min_cc <= 1:
            # nothing decoded: each CNN layer's corners from its printed code aligned to the frame,
            # where its cells read no worse there (align.py: the edge refinement leaves a small
            # tag under noise, glare or an occluder a few px off, and layers disagree); on a smeared
            # frame, fitted by the code smeared alike (_smeared_fit). Not a tracked layer: the
            # flow's corners were within 0.5 px, the alignment's up to 1.06 (glare videos)
            for i, d in enumerate(dets):
                if d.tracked or i in smeared:  # the sharp code's fit would undo the smeared one's
                    continue
                sc = self._smeared_fit(gray, d.corners, d.layer, unknown)
                if sc is not None:
                    dets[i] = replace(d, corners=sc)
                    smeared.add(i)
                    continue
                ac = self._aligned(gray, d.corners, d.layer, unknown)
                if ac is not None and self._reads_no_worse(cells, ac, d.corners, d.layer):
                    dets[i] = replace(d, corners=ac)
        und = [cam.undistort_pixels(d.corners) for d in dets]
        # of two CNN layers that disagree, the one whose cells read as its code: the CNN is as sure of
        # a 16 px inner layer 5 px off as of the 81 px outer one whose 42 known cells read 0 wrong.
        # Only where nothing decoded (a decoded layer ranks first anyway; the reads cost 0.3-0.9 ms)
        read = frozenset(i for i, d in enumerate(dets) if i in code_read or self._code_reads(cells, d.corners, d.layer)) \
            if len(dets) > 1 and not any(d.decoded for d in dets) else frozenset()
        # the CNN layers whose whole printed tag is in view. Integrity: one whose printed tag is cut
        # by the frame edge has corners the CNN had to guess (2-26 px off, measured): it is
        # reported, but never enters the pose; so of two that disagree and both read, the one in
        # view ranks first (whole_layers_first)
        in_view = {i for i, d in enumerate(dets)
                   if not d.decoded and self._whole_tag_in_view(und[i], d.layer, cam, gray.shape)}
        whole = frozenset(in_view) if cfg.whole_layers_first and len(dets) > 1 and not any(d.decoded for d in dets) \
            else frozenset()
        kept, rejected = consistent_layers(self.pad, dets, und, cfg.layer_tol, read, whole)
        partial = {i for i in kept if not dets[i].decoded and i not in in_view}
        t4 = time.perf_counter()
        timings["layers"] = (t4 - t3) * 1e3

        pose = None
        use = [i for i in kept if mean_side(und[i]) >= cfg.min_layer_px and i not in partial]
        # CNN-verified layers alone make a pose only with corroboration (see verified_alone_layers).
        # A layer found where another CNN layer's nesting put it is not a second witness: the CNN
        # takes a look-alike pad's layers (other ids of the family) for ours, nested as ours are
        # (seed 100: 3 good poses of 150 look-alike frames counted that way; its cells name the
        # other tag, 15 mismatches against our code, 0 against its own). Without two witnesses, one
        # layer whose cells read as its code names the pad for all of them (a nested layer too
        # blurred to read does not undo the outer one's read), and so may a layer cut by the
        # frame edge: it stays out of the pose (its corners are guesses) but its cells in view
        # still say whose pad it is (severe seeds 100 / 101: +28 / +24 poses of 300, +0 / +1 wrong,
        # on the usual read of at most 5 wrong cells; 3 / 2 fewer on the near-perfect read
        # cut_layer_max_mismatch asks for)
        if use and not any(dets[i].decoded for i in use) and cfg.code_other_max >= 0:
            # integrity: a CNN layer whose cells read as another tag of the family is that tag
            other = [i for i in use if self._names_other_tag(cells, dets[i].corners, dets[i].layer)]
            rejected += other
            kept = [i for i in kept if i not in other]
            use = [i for i in use if i not in other]
        sq = None  # a lone CNN layer's squared corners (_squared), where its own do not read
        if use and not any(dets[i].decoded for i in use) \
                and len([i for i in use if i not in from_nesting]) < cfg.verified_alone_layers \
                and not any(self._reads_alone(dets, i, alone_read, cells, glare_cells) for i in use) \
                and not (cfg.cut_layers_name_the_pad and any(
                    self._code_reads(cells, dets[i].corners, dets[i].layer, cfg.cut_layer_max_mismatch)
                    for i in sorted(partial))) \
                and not (cfg.squared_sides and len(use) == 1
                         and (sq := self._squared(gray, cells, dets[use[0]].corners, unknown, dets[use[0]].layer))) \
                and not (len(use) == 1 and (sq := self._banded_lone(gray, cells, dets[use[0]].corners,
                                                                     dets[use[0]].layer, unknown))):
            rejected += use
            kept = [i for i in kept if i not in use]
            use = []
        elif sq is not None:  # a lone CNN layer squared (_squared) or read under a band: its corners for the pose
            dets[use[0]] = replace(dets[use[0]], corners=sq[2])
            und[use[0]] = cam.undistort_pixels(sq[2])
        if smeared.intersection(use):
            # the nested layers smaller than a layer fitted by its smeared code: their corners are
            # still on the smear (smear_fit_min_cc in DetectorConfig), and the pose is the fitted one's
            big = max(mean_side(und[i]) for i in smeared.intersection(use))
            use = [i for i in use if i in smeared or mean_side(und[i]) >= big]
        if use:
            prior_R = self._prior_R(t)
            res = self._solve(dets, und, use, cam, prior_R, up_c)
            # integrity: an undecoded layer whose residual is out of line with the decoded ones is
            # dropped and the pose solved again without it
            outlier = self._residual_outlier(dets, und, use, cam, res) if res is not None else None
            if outlier is not None:
                use = [i for i in use if i != outlier]
                kept = [i for i in kept if i != outlier]
                rejected.append(outlier)
                res = self._solve(dets, und, use, cam, prior_R, up_c)
            if res is not None and res.t_cp[2] > 0:
                flags = self._implausible(res, [und[i] for i in use])
                # integrity: a flagged pose of several layers, one of them off, solved again without it
                dropped = self._without_one(dets, und, use, cam, prior_R, up_c, cells, glare_cells, alone_read,
                                            from_nesting) \
                    if flags and cfg.drop_one_flagged else None
                if dropped is not None:
                    use = [j for j in use if j != dropped[0]]
                    kept = [j for j in kept if j != dropped[0]]
                    rejected.append(dropped[0])
                    res, flags = dropped[1], ()
                self._seen_before = self._last_seen
                self._last_seen = (t, np.concatenate([dets[i].corners for i in kept]))
                layers_used = tuple(sorted(dets[i].layer for i in use))
                decoded = any(dets[i].decoded for i in use)
                cov = res.cov if decoded else res.cov * cfg.cnn_cov_scale
                if cfg.adverse_range_sd > 0 and (not decoded or seen_on != "captured"):
                    cov = cov.copy()
                    cov[3:, 3:] += np.eye(3) * (cfg.adverse_range_sd * float(np.linalg.norm(res.t_cp))) ** 2
                if cfg.unread_range_sd > 0 and not decoded and not any(
                        self._code_known(cells, dets[i].corners, dets[i].layer) for i in use):
                    cov = cov.copy()
                    cov[3:, 3:] += np.eye(3) * (cfg.unread_range_sd * float(np.linalg.norm(res.t_cp))) ** 2
                pose = Pose(res.R_cp, res.t_cp, res.reproj_px, cov, res.ambiguity, layers_used, not flags, flags,
                            res.twin_prob, res.R_twin)
                if pose.good:  # a flagged pose never becomes the next frame's prior
                    self._prior = (t, res.R_cp)
                    if cfg.track and t is not None and any(dets[i].decoded for i in use):
                        self._track_ref = (t, _half(gray), [(dets[i].layer, dets[i].corners) for i in kept])
        timings["pnp"] = (time.perf_counter() - t4) * 1e3
        timings["total"] = (time.perf_counter() - t0) * 1e3
        kept_sorted = sorted(kept, key=lambda i: dets[i].layer)
        return FrameResult(t, tuple(dets[i] for i in kept_sorted), pose, tuple(quads),
                           tuple(dets[i] for i in rejected), timings, seen_on)

    def _verify(self, gray: np.ndarray, quads: list[np.ndarray], dets: list[LayerDetection],
                refined: dict[int, np.ndarray], code_always: bool = False, layers_of: list[int] = (),
                tracked: bool = False, retry: bool = True, keep: set[int] | None = None,
                cells: np.ndarray | None = None, sure_max_mismatch: int | None = None,
                glare_cells: np.ndarray | None = None, unknown: np.ndarray | None = None) -> None:
        """The CNN's verdicts on candidate quads: a layer is appended to ``dets`` on a high score
        alone, or on a mid score when its cells, read on the edge-refined corners (kept in
        ``refined`` by its index in ``dets``), carry the layer's code. code_always: the cells
        must read at any score (quads from line segments: on 2000 clutter frames the CNN alone
        accepted 35 of them as a layer, none a pose). layers_of: the layer of each of the first
        quads (predictions from a decoded layer's nesting, corners in the layer's order).

        A verdict of a model for any pad (not ``oriented``) names neither the layer nor the
        tag's corner 0: the cell read does, over the pad's layers and the four corner orders
        (code_min_known and code_max_mismatch as for any read; the family's codes differ in
        >= 12 cells under every rotation). A prediction keeps its layer and order: there the
        CNN's score alone may accept it, as an oriented verdict's.

        tracked: the quads are layers followed from a decoded frame (``_tracked_quads``); the
        verdict judges them (an oriented one must name the same layer) and the cells must read at
        any score (the flow under glare and blur was 10 % off at times, and the CNN, shown the
        quad, agreed: its corners follow the quad it is given), but their corners stay,
        unrefined (in ``refined``): on glare videos they were within 0.2 px of the truth where
        the CNN's corners and the edge refinement's were 2-4 px off.

        retry: a candidate the CNN refuses with a score under verifier_retry_below is refined on
        its edges and judged again, once (see DetectorConfig).

        keep: the quads are predictions whose corners are final (``nest_agree``): a verdict must
        name their layer, and an accepted one keeps the quad's corners (its index goes in
        ``keep``, or in ``refined`` when its cells were read on them).

        cells: the frame the cells are read on (default ``gray``; on the enhanced copy of a foggy
        frame, that copy with an occluder's pixels at 0: unknown).

        sure_max_mismatch: the wrong cells a read may have when the CNN's score is at least
        verifier_threshold and the quad's sides line_code_min_side_px (otherwise, and by default,
        code_max_mismatch, as for any read).

        glare_cells: a foggy frame's copy with a glare blob's cells unknown as well: a read that
        fails on ``cells`` may pass there with at most fog_glare_max_mismatch wrong cells.

        unknown: a foggy frame's pixels that show something in front of the pad, left out where
        a read that failed is tried again on the layer's code aligned to the frame (_aligned)."""
        cells = gray if cells is None else cells
        code_always = code_always or tracked
        cfg = self.config
        unsure = []  # candidates refused without much conviction: tried again on refined corners
        for q, verdict in enumerate(self._verdicts(gray, quads)):
            # the CNN is sure of it: a read may have sure_max_mismatch wrong (sides permitting)
            sure_score = sure_max_mismatch if verdict.score >= cfg.verifier_threshold else None
            # only the oriented model's refusals: with the any-pad model (seed 100, ids 7, 23, 101)
            # the retry added one wrong pose and no right one
            if retry and not tracked and q >= len(layers_of) and verdict.corners is None and verdict.oriented \
                    and verdict.score < cfg.verifier_retry_below:
                unsure.append(q)
            if verdict.corners is None or verdict.score < cfg.verifier_confirm_threshold:
                continue
            # the any-pad CNN's second opinion (fallback_verifier) needs the code, on predictions
            # too: by its score alone it took predictions from a layer cut by the frame edge 4-22 px
            # off (severe seed 21: 2 wrong poses); the code on predictions from a decoded layer as
            # well made no difference on seeds 100 / 101
            second = self._fallback is not None and not verdict.oriented
            if tracked or keep is not None:
                if verdict.oriented and verdict.layer != layers_of[q]:
                    continue
                verdict = replace(verdict, layer=layers_of[q], oriented=True, corners=quads[q])
            elif not verdict.oriented:
                if q >= len(layers_of):
                    self._verify_unoriented(gray, verdict, dets, refined, cells, glare_cells, unknown, sure_score)
                    continue
                # a prediction: its layer and corner order are known, the rest is an oriented verdict's
                verdict = replace(verdict, layer=layers_of[q], oriented=True)
            if (verdict.layer is None or not 0 <= verdict.layer < len(self.pad.layers)
                    or any(quad_overlaps(verdict.corners, d.corners) for d in dets)):
                continue
            d = LayerDetection(self.pad.layers[verdict.layer].tag_id, verdict.layer,
                               np.asarray(verdict.corners, float), False, verdict.score, tracked=tracked)
            if verdict.score >= cfg.verifier_threshold and not (code_always or second):
                if keep is not None:
                    keep.add(len(dets))
                dets.append(d)
                continue
            rc = d.corners if tracked or keep is not None else refine_corners(gray, d.corners)
            sure = sure_score if mean_side(rc) >= cfg.line_code_min_side_px else None
            read, alone = self._read_on(cells, glare_cells, rc, d.layer, sure)
            if read and not alone:
                self._sure_only.add(len(dets))
            own = None if read or tracked or keep is not None or cfg.candidate_read_max_mismatch < 0 \
                else self._candidate_corners(gray, quads[q], d.corners)
            if own is not None and self._code_reads(cells, own, d.layer, cfg.candidate_read_max_mismatch):
                rc = own  # the candidate's own corners read where the CNN's do not
            elif not read:
                ac = self._aligned(gray, rc, d.layer, unknown)
                read, alone = (False, False) if ac is None else self._read_on(cells, glare_cells, ac, d.layer, sure)
                if not read:
                    ac = None if tracked or keep is not None or d.score < cfg.verifier_threshold \
                        else self._blur_read(gray, rc, d.layer)
                    if ac is None:
                        if not (tracked or keep is not None or d.score < cfg.verifier_threshold
                                or self._wait_for_restored(gray)):
                            # a sure quad of a named layer whose reads fail: read under an
                            # occluder's band once all else is done (_banded_last), as the any-pad
                            # CNN's are; not on a smeared frame's first pass (the restored copy
                            # decodes more: severe seed 9612 frame 166, a band read 10 px off made
                            # a pose 21 % off that the restored pass posed right)
                            self._band_due.append((rc, d.corners, d.score, _named(d.layer)))
                        continue
                    self._blur_aligned.add(len(dets))
                elif not alone:
                    self._sure_only.add(len(dets))
                rc = ac
            refined[len(dets)] = rc
            dets.append(d)
        if unsure:
            self._verify(gray, [refine_corners(gray, quads[q]) for q in unsure], dets, refined, code_always, cells=cells,
                         retry=False, sure_max_mismatch=sure_max_mismatch, glare_cells=glare_cells, unknown=unknown)

    def _read_on(self, cells, glare_cells, corners, layer: int, sure: int | None) -> tuple[bool, bool]:
        """(whether the layer's cells read as its code on ``corners``, within ``sure`` wrong cells
        when given (the sure read's allowance) or on a foggy frame's glare copy; whether that read
        may make a pose of the layer alone: within _lone_limit, or on the glare copy)."""
        known, mism = self._cell_read(cells, corners, layer)
        if self._read_stands(known, mism, self.config.code_max_mismatch if sure is None else sure):
            if sure is None or self._read_stands(known, mism, self._lone_limit()):
                return True, True
            return True, self._glare_read(glare_cells, corners, layer)
        glared = self._glare_read(glare_cells, corners, layer)
        return glared, glared

    def _lone_limit(self) -> int:
        """The wrong cells a read may have and still make a pose of its layer alone: a read within
        code_max_mismatch always may; one the sure read let in with more, up to lone_read_max_mismatch."""
        return max(self.config.lone_read_max_mismatch, self.config.code_max_mismatch)

    def _candidate_corners(self, gray: np.ndarray, quad: np.ndarray, cnn: np.ndarray) -> np.ndarray | None:
        """The candidate quad's own corners, edge-refined, in the order of the CNN's corners for it
        (which name the tag's corner 0); None where they are the CNN's within a pixel, or where no
        order puts each of the quad's corners within a third of a side of the CNN's.

        The CNN's corners follow the part of a tag it sees: on a tag whose printed outline runs
        out of the frame, crossed by a bar, they were 23.7 px off on a 709 px border square that
        the line stage had found 0.4 px off (severe seed 9991, frame 119 of the weak classes)."""
        quad = np.asarray(quad, float)
        cnn = np.asarray(cnn, float)
        errs = [np.abs(np.roll(quad, -r, axis=0) - cnn).max() for r in range(4)]
        r = int(np.argmin(errs))
        if errs[r] <= 1.0 or errs[r] > mean_side(cnn) / 3:
            return None
        return refine_corners(gray, np.roll(quad, -r, axis=0))

    def _verdicts(self, gray: np.ndarray, quads: list[np.ndarray]) -> list[Verdict]:
        """The verifier's verdicts; where it refuses a quad (no corners, or a score under
        verifier_confirm_threshold) and the any-pad CNN accepts it, that one's (fallback_verifier)."""
        verdicts = list(self.verifier(gray, quads))
        if self._fallback is None:
            return verdicts
        low = self.config.verifier_confirm_threshold
        refused = [i for i, v in enumerate(verdicts) if v.corners is None or v.score < low]
        if refused:
            for i, v in zip(refused, self._fallback(gray, [quads[i] for i in refused])):
                if v.corners is not None and v.score >= low:
                    verdicts[i] = v
                    self._second_opinions += 1
        return verdicts

    def _verify_unoriented(self, gray, verdict, dets, refined, cells, glare_cells=None, unknown=None,
                           sure_max_mismatch=None) -> None:
        """An any-pad verdict on a quad nothing predicted: the cell read, on the edge-refined
        corners, names the layer and the tag's corner 0 (the best reading of the layers not yet
        found, in the four corner orders), or the quad is dropped. glare_cells: as for _verify
        (a read that fails on ``cells`` may pass there, at most fog_glare_max_mismatch wrong).
        Where no reading passes, the two with the fewest wrong cells are tried again on the
        corners of that layer's code aligned to the frame (_aligned). sure_max_mismatch (a line
        quad the CNN is sure of): a read with this many wrong may pass where every other reading
        has line_code_margin more (_clear_reading), its sides line_code_min_side_px or more."""
        cfg = self.config
        corners = np.asarray(verdict.corners, float)
        if any(quad_overlaps(corners, d.corners) for d in dets):
            return
        rc = refine_corners(gray, corners)
        have = {d.layer for d in dets}
        ranked = self._ranked_readings(cells, rc)
        best = self._best_reading(ranked, have, cfg.code_max_mismatch)
        if best is None and glare_cells is not None:
            best = self._best_reading(self._ranked_readings(glare_cells, rc), have, cfg.fog_glare_max_mismatch)
        if best is None and sure_max_mismatch is not None and cfg.line_code_margin >= 0 \
                and mean_side(rc) >= cfg.line_code_min_side_px:
            best = self._clear_reading(ranked, have, sure_max_mismatch, cfg.line_code_margin)
            if best is not None and ranked[0][0] > self._lone_limit():  # _clear_reading takes ranked[0]
                self._sure_only.add(len(dets))
        if best is not None:
            k, r = best
            rc = np.roll(rc, -r, axis=0)  # the tag's corner i is the quad's corner (i + r) % 4
        else:
            best = self._aligned_reading(gray, rc, ranked, have, cells, glare_cells, unknown)
            if best is None:
                best = self._blur_reading(gray, rc, ranked, have) if verdict.score >= cfg.verifier_threshold else None
                if best is None:
                    if (cfg.squared_sides or cfg.band_max_mismatch >= 0) and verdict.score >= cfg.verifier_threshold:
                        self._squared_due.append((rc, corners, verdict.score, ranked))  # tried last (_squared_last)
                    return
                self._blur_aligned.add(len(dets))
            k, r, rc = best
        refined[len(dets)] = rc
        dets.append(LayerDetection(self.pad.layers[k].tag_id, k, np.roll(corners, -r, axis=0), False, verdict.score))

    def _squared_last(self, gray, cells, dets, refined) -> None:
        """The any-pad CNN's sure quads whose cells named no layer (``_verify_unoriented``), squared
        (_squared) once every other stage has had its turn: a guess, it must not take a layer a
        better quad finds later (severe seed 9203: one squared 7 px off took the outer layer, and
        the nested layer predicted from it made the pose implausible). Each that reads as a layer
        not yet found is appended to ``dets`` (its corners in ``refined``); the others wait for
        _banded_last."""
        for rc, corners, score, ranked in self._squared_due:
            have = {d.layer for d in dets}
            if any(quad_overlaps(corners, d.corners) for d in dets):
                continue
            best = self._squared(gray, cells, rc, have=have) if self.config.squared_sides else None
            if best is not None:
                k, r, q = best
                refined[len(dets)] = q
                dets.append(LayerDetection(self.pad.layers[k].tag_id, k, np.roll(corners, -r, axis=0), False, score))
            elif self.config.band_max_mismatch >= 0:
                self._band_due.append((rc, corners, score, ranked))
        self._squared_due = []

    def _banded_last(self, gray, cells, dets, refined, unknown) -> None:
        """The sure quads _squared_last left (and the pad's own CNN's sure quads whose reads failed,
        _verify), read under an occluder's band (_banded_reading) after
        the nesting has predicted the layers from those found: a read that stands 30 px off took
        the middle layer that the nesting then placed right (severe seed 9501 frame 298), and was
        dropped with it. Each that reads as a layer not yet found is appended to ``dets``. Then those that failed
        are read again from the quad made square on the side that reads best, with alignments of
        their own (``band_squared_reads``: a bar and a glare blob can each take a side of the same
        quad). Not before every quad's own read: when the first version's squared quads came first,
        the pass's reads ran out before a quad whose own read stood (severe seed 9991, a frame lost).
        Not on a motion-blurred frame's restored copy: there the alignment took a squared quad of a
        55 px tag from 3.7 to 6.1 px off, and the read stood (seed 9995 frame 115, a pose 5 % off)."""
        failed = []
        for entry in self._band_due:
            rc, corners, score, ranked = entry
            if any(quad_overlaps(corners, d.corners) for d in dets):
                continue
            best = self._banded_reading(gray, rc, ranked, {d.layer for d in dets}, cells, unknown)
            if best is None:
                failed.append(entry)
            else:
                self._append_banded(dets, refined, best, corners, score)
        if not (self.config.band_squared_reads > 0 and failed and self._blur_seen) or self._wait_for_restored(gray):
            failed = []  # not on a restored copy: its ringing moved one from 3.7 to 6.1 px off a 55 px tag
        spent, self._band_reads = self._band_reads, 0  # the squared quads' alignments are counted apart
        limit = self.config.band_squared_reads
        for rc, corners, score, ranked in failed:
            have = {d.layer for d in dets}
            if self._band_reads >= limit:
                break
            if any(quad_overlaps(corners, d.corners) for d in dets):
                continue
            hyp = self._squared_for_band(gray, cells, rc, ranked, have)
            best = None if hyp is None else self._banded_reading(gray, hyp[0], hyp[1], have, cells, unknown, limit)
            if best is not None:
                self._append_banded(dets, refined, best, corners, score)
        self._band_reads = spent
        self._band_due = []

    def _append_banded(self, dets, refined, best, corners, score) -> None:
        """A band read's layer (layer, corner order, corners) appended to ``dets``, its corners in ``refined``."""
        k, r, q = best
        refined[len(dets)] = q
        dets.append(LayerDetection(self.pad.layers[k].tag_id, k, np.roll(corners, -r, axis=0), False, score))

    def _squared_for_band(self, gray, cells, corners, ranked, have) -> tuple[np.ndarray, list] | None:
        """(corners, ranking) of the quad made square on one side (``squared_on_side``),
        edge-refined: of the four, the one whose best reading allowed (``ranked``: one named by the
        pad's own CNN, else any layer not in ``have``) has the fewest wrong cells; None where none
        has one. For the band read, which aligns the layer's printed tag from it: a bar and a
        glare blob each take a side of the same quad (severe seed 9991, glare + occlusion: the
        line stage's quad 34 px off a 197 px tag, the read 11 wrong; squared on the side that
        reads best, 11 px off and 7 wrong; aligned from there, 0.2 px off, and the band read
        stands)."""
        named = {(k, r) for *_, k, r in ranked} if len(ranked) == 1 else None
        best = None
        for side in range(4):
            q = refine_corners(gray, squared_on_side(corners, side))
            rq = [x for x in self._ranked_readings(cells, q) if x[2] not in have
                  and (named is None or (x[2], x[3]) in named)]
            if rq and (best is None or rq[0][:2] < best[1][0][:2]):
                best = (q, rq)
        return best

    def _squared(self, gray, cells, corners, unknown=None, layer: int | None = None,
                 have: set[int] = frozenset()) -> tuple[int, int, np.ndarray] | None:
        """A quad the CNN accepted whose cells do not read, where an occluder's edge may have
        taken one side (the CNN's corners follow the part in view: a bar's edge inside the tag,
        or a bright bar merged with its white ring): the quad made square on each side in turn
        (``squared_on_side``), edge-refined, read again. (layer, corner order r, corners) of the
        hypothesis with the fewest wrong cells whose cells read (code_max_mismatch) and whose
        printed tag is in view, else None. layer: the oriented CNN's layer, in its corner order
        (a read that fails is tried again on the layer's code aligned to the frame); None: any
        layer not in ``have``, in any order (the any-pad CNN). Not on a smeared frame's first pass:
        its restored copy's pass tries, with sharper edges to refine on (without that wait,
        severe seed 101: a frame the restored pass posed right was posed 8 % off here)."""
        if self._wait_for_restored(gray):
            return None
        occ = self.config.code_occluded_unknown
        if cell_agreement(cells, corners, self.pad.layers[0], data_only=True, occluded_unknown=occ)[0] \
                < self.config.code_min_known:
            return None  # too few cells known to tell (fog, an occluder), not cells read wrong: no cut side
        cam = self.camera_for(gray.shape[1], gray.shape[0])
        best = None
        for k in range(4):
            q = refine_corners(gray, squared_on_side(corners, k))
            if layer is None:
                found = self._best_reading(self._ranked_readings(cells, q), have, self.config.code_max_mismatch)
            elif self._code_reads(cells, q, layer):
                found = (layer, 0)
            else:
                q = self._aligned(gray, q, layer, unknown)
                found = (layer, 0) if q is not None and self._code_reads(cells, q, layer) else None
            if found is None:
                continue
            q = np.roll(q, -found[1], axis=0)
            if not self._whole_tag_in_view(cam.undistort_pixels(q), found[0], cam, gray.shape):
                continue
            wrong = cell_agreement(cells, q, self.pad.layers[found[0]], data_only=True, occluded_unknown=occ)[1]
            if best is None or wrong < best[0]:
                best = (wrong, (found[0], found[1], q))
        return None if best is None else best[1]

    def _ranked_readings(self, cells: np.ndarray, corners: np.ndarray) -> list[tuple[int, int, int, int]]:
        """The quad's cell reads as every layer in every corner order r, best first:
        [(wrong cells, -known cells, layer, r)]."""
        reads = cell_agreement_any_order(cells, corners, self.pad.layers, occluded_unknown=self.config.code_occluded_unknown)
        return sorted((int(reads[k, r, 1]), -int(reads[k, r, 0]), k, r) for k in range(len(self.pad.layers))
                      for r in range(4))

    def _best_reading(self, ranked, have: set[int], max_mismatch: int) -> tuple[int, int] | None:
        """(layer, corner order r) of the best reading (``_ranked_readings``) among the layers not
        in ``have`` with code_min_known cells known and at most max_mismatch wrong, else None.
        At code_max_mismatch or fewer, the read must also be one cells at random seldom make
        (_read_stands): None where the best is not."""
        # the chance is of the best of every reading tried (layers not yet found, four turns each)
        tried = sum(1 for _, _, k, _ in ranked if k not in have)
        for mism, neg_known, k, r in ranked:
            if k not in have and -neg_known >= self.config.code_min_known and mism <= max_mismatch:
                return (k, r) if self._read_stands(-neg_known, mism, max_mismatch, tried=tried) else None
        return None

    def _read_stands(self, known: int, mism: int, limit: int, chance: bool = False, tried: int = 1) -> bool:
        """Whether a read of ``known`` code cells, ``mism`` of them wrong, carries the code under a
        read's ``limit`` of wrong cells: at least code_min_known known, at most ``limit`` wrong, and,
        for a limit of code_max_mismatch or less, one cells at random come as near no more often
        than code_read_max_chance (sum_{j<=mism} C(known, j) / 2^known). A larger limit is a sure
        CNN quad's (line_code_max_mismatch), where an occluder's cells read wrong: not held to it
        unless ``chance`` (gate_read_max_mismatch). tried: the readings the best was chosen from
        (layers and turns): the chance is held to code_read_max_chance / tried."""
        cfg = self.config
        if known < cfg.code_min_known or mism > limit:
            return False
        return (limit > cfg.code_max_mismatch and not chance) or cfg.code_read_max_chance >= 1 or \
            sum(math.comb(known, j) for j in range(mism + 1)) * tried <= cfg.code_read_max_chance * 2.0 ** known

    def _clear_reading(self, ranked, have: set[int], max_mismatch: int, margin: int) -> tuple[int, int] | None:
        """(layer, corner order r) of the best reading where it has at most max_mismatch wrong cells
        and every other reading of every layer at least ``margin`` more, else None."""
        (mism, neg_known, k, r), runner_up = ranked[0], ranked[1]
        if k in have or -neg_known < self.config.code_min_known or mism > max_mismatch or runner_up[0] < mism + margin:
            return None
        return k, r

    def _banded_reading(self, gray, corners, ranked, have, cells, unknown, limit: int | None = None):
        """(layer, corner order r, the layer's corners) where one of the two best readings of the
        layers not in ``have`` stands once its printed tag is aligned to the frame from ``corners``
        (up to band_align_max_move of the side) and its code cells are read with an occluder's
        band unknown (cells.banded_readings; band_max_mismatch in DetectorConfig), else None. limit:
        the pass's alignments for it (default band_reads_per_pass)."""
        cfg = self.config
        limit = cfg.band_reads_per_pass if limit is None else limit
        if cfg.band_max_mismatch < 0 or cfg.code_align_min_cc > 1:
            return None
        cam = self.camera_for(gray.shape[1], gray.shape[0])
        # on a restored copy, the frame as captured too: where the blur was a bar's straight edges
        # taken for a smear, the copy rings and the tag aligns only on the frame (seed 9701 frame 45)
        views = [(gray, cells)]
        if not self._blur_seen and self._captured is not None and cells is gray \
                and self._captured.shape == gray.shape:
            views.append((self._captured, self._captured))
        for k, r in _two_best(ranked, have):
            if self._band_reads >= limit:
                return None
            self._band_reads += 1
            for view, view_cells in views:
                ac = self._aligned(view, np.roll(corners, -r, axis=0), k, unknown, cfg.band_align_max_move,
                                   cfg.band_align_min_cc)
                if ac is None or not self._whole_tag_in_view(cam.undistort_pixels(ac), k, cam, gray.shape):
                    continue
                reads = banded_readings(view_cells, ac, self.pad.layers)
                if reads is None:
                    continue
                known, wrong = reads[k, 0]
                others = np.delete(reads[..., 1].ravel(), k * 4)
                if known >= cfg.code_min_known and wrong <= cfg.band_max_mismatch \
                        and others.min() >= wrong + cfg.band_margin:
                    return k, r, ac
        return None

    def _banded_lone(self, gray, cells, corners, layer, unknown) -> tuple[int, int, np.ndarray] | None:
        """(layer, 0, its corners) where a lone layer of the pad's own CNN (its layer and corner
        order named), whose cells do not read, stands by _banded_reading, else None."""
        return self._banded_reading(gray, corners, _named(layer), set(), cells, unknown)

    def _blur_read(self, gray: np.ndarray, corners: np.ndarray, layer: int) -> np.ndarray | None:
        """The layer's corners from its printed tag, smeared by the frame's motion blur, aligned to
        the frame from ``corners`` where the fit and the code's lead stand (blur_align_min_cc,
        blur_code_margin), else None (and always on a frame without a straight blur). Each of the
        blur's candidate lengths is tried; the best fit stands or falls: a smear of the wrong
        length fits a quad stretched along it (severe seed 100: 19 px for a 37 px blur, the pose
        9 % off)."""
        cfg = self.config
        if cfg.blur_code_margin < 0 or not self._blur_seen or self._blur_reads >= cfg.blur_reads_per_pass:
            return None
        self._blur_reads += 1
        fits = [(found, blur) for blur in self._blurs_of(gray)
                if (found := align_to_code(gray, corners, self.pad, layer, blur=blur)) is not None]
        if not fits:
            return None
        (found, cc), blur = max(fits, key=lambda f: f[0][1])
        if cc < cfg.blur_align_min_cc:
            return None
        return found if code_margin(gray, found, self.pad, layer, blur) >= cfg.blur_code_margin else None

    def _smeared_fit(self, gray: np.ndarray, corners: np.ndarray, layer: int,
                     unknown: np.ndarray | None) -> np.ndarray | None:
        """On a smeared frame, a CNN layer's corners from its printed tag fitted to the frame
        sharp and smeared by each blur the estimate offers (smear_fit_* in DetectorConfig): the
        best fit's where it correlates at least smear_fit_min_cc, else None (and always on a
        frame without a straight blur, or on a layer under smear_fit_min_side px)."""
        cfg = self.config
        side = mean_side(corners)
        if cfg.smear_fit_min_cc > 1 or not self._blur_seen or side < cfg.smear_fit_min_side:
            return None
        blurs = [b for b in self._blurs_of(gray) if b[0] <= cfg.smear_fit_max_blur * side]
        if not blurs:
            return None
        mask = _shown(gray, unknown)
        fits = [f for blur in [None, *blurs] if (f := align_to_code(gray, corners, self.pad, layer, mask, blur=blur))]
        if not fits:
            return None
        found, cc = max(fits, key=lambda f: f[1])
        return found if cc >= cfg.smear_fit_min_cc else None

    def _wait_for_restored(self, gray: np.ndarray) -> bool:
        """Whether a stage that places a layer it cannot read (a band read, a squared quad) waits
        for the restored copy's pass: on a smeared frame's first pass, where the motion-blur retry
        can run on this frame (the restored copy decodes more; in video not on every frame,
        deblur_every). Noted in ``_deferred``: where that pass makes no good pose either, detect()
        reads the frame as captured once more without the wait (restored_then_captured)."""
        if self._no_wait or not (self._blur_seen and self._restore_due and self._blurs_of(gray)):
            return False
        self._deferred = True
        return True

    def _blurs_of(self, gray: np.ndarray) -> list[tuple[int, float]]:
        """[(length px, angle deg)] of the frame's straight motion blur, a candidate length each
        (deblur.py), or none where the frame passes no coherence gate; estimated once a frame."""
        from .deblur import estimate_motion_blur

        if self._blur_memo is None or self._blur_memo[0] is not gray:
            self._blur_memo = (gray, estimate_motion_blur(gray, min_coherence=self.config.deblur_min_coherence)[0])
        return self._blur_memo[1]

    def _blur_reading(self, gray, corners, ranked, have):
        """(layer, corner order r, the layer's corners) where one of the two best readings of the
        layers not in ``have`` stands by its code smeared as the frame is (_blur_read), else None."""
        for k, r in _two_best(ranked, have):
            bc = self._blur_read(gray, np.roll(corners, -r, axis=0), k)
            if bc is not None:
                return k, r, bc
        return None

    def _aligned_reading(self, gray, corners, ranked, have, cells, glare_cells, unknown):
        """(layer, corner order r, the layer's corners) where one of the two best readings of the
        layers not in ``have`` passes on the corners of that layer's code aligned to the frame,
        else None."""
        if self.config.code_align_min_cc > 1:
            return None
        for k, r in _two_best(ranked, have):
            ac = self._aligned(gray, np.roll(corners, -r, axis=0), k, unknown)
            if ac is not None and (self._code_reads(cells, ac, k) or self._glare_read(glare_cells, ac, k)):
                return k, r, ac
        return None

    def _predicted_quads(self, gray: np.ndarray, dets: list[LayerDetection], cam: Camera,
                         agree: float = 0.0) -> list[tuple[int, np.ndarray]]:
        """(layer, corners) where the nesting says the undecoded layers are: the largest decoded
        layer's homography maps their corners into the image (then refined on the edges).

        Small tags at the edge of their range, blurred or glared, are exactly the ones the
        edge stage at half resolution misses; these candidates go to the verifier too.

        agree > 0: the edge refinement stands only where it moves no corner by more than this
        share of the layer's side, else the predicted corners are returned (see nest_agree).
        """
        if not dets:
            return []
        ref = min(dets, key=lambda d: d.layer)
        H = homography_from_quads(self.pad.layers[ref.layer].corners_m[:, :2], cam.undistort_pixels(ref.corners))
        have = {d.layer for d in dets}
        out = []
        for k, layer in enumerate(self.pad.layers):
            if k in have:
                continue
            corners = _distorted(cam, apply_homography(H, layer.corners_m[:, :2]))
            if not _inside(corners, gray.shape) or mean_side(corners) < self.config.candidates.min_side_px:
                continue  # the border square must be in view (a layer cut by the frame is reported, not used)
            rc = refine_corners(gray, corners)
            if agree > 0 and np.linalg.norm(rc - corners, axis=1).max() > agree * mean_side(corners):
                rc = corners
            out.append((k, rc))
        return out

    def _tracked_quads(self, gray: np.ndarray, t: float | None,
                       unknown: np.ndarray | None = None) -> list[tuple[int, np.ndarray]]:
        """(layer, corners) of the layers of the last pose with a decoded layer, followed into this
        frame: Lucas-Kanade flow (half size, locally normalised) of a 9 x 9 grid over the largest
        layer's printed tag, checked forward and back, a RANSAC homography of the points that
        followed, each layer's corners through it (not edge-refined: see ``_verify``, tracked).
        [] without such a pose within prior_timeout_s (video only), when the pad's region has
        blurred since (_TRACK_MIN_SHARPNESS) or the frame smeared along one direction
        (_TRACK_MAX_COHERENCE_GAIN), when too few points follow, or for a layer that
        would leave the frame.

        unknown: given for a foggy frame (``gray`` is then its enhanced copy), its
        ``unknown_pixels``: there the flow runs only when something in front of the fog (a glare
        blob, an occluder) covers at least _TRACK_FOGGY_COVER of the pad's region. Fog and motion
        blur together fool the sharpness gate (the normalised noise looks sharp) and bias the
        flow: tracked corners 4-6 px off, poses 5-11 % off in range (low contrast + motion blur,
        seeds 100-115: 16 wrong poses in 576 adverse frames; on 108-115, 10 of the 11 had a
        tracked layer)."""
        import cv2

        from .deblur import gradient_coherence

        ref = self._track_ref
        if not self.config.track or ref is None or t is None or not 0 < t - ref[0] <= self.config.prior_timeout_s:
            return []
        _, prev, layers = ref
        k0, c0 = min(layers, key=lambda lc: lc[0])
        if unknown is not None:
            x0, y0 = np.maximum(np.floor(np.asarray(c0).min(axis=0)).astype(int), 0)
            x1, y1 = np.ceil(np.asarray(c0).max(axis=0)).astype(int) + 1
            if not unknown[y0:y1, x0:x1].mean() >= _TRACK_FOGGY_COVER:  # (an empty region: nan)
                return []
        small = _half(gray)
        if small.shape != prev.shape:
            return []
        if self._ref_coherence is None or self._ref_coherence[0] is not prev:  # once per reference
            self._ref_coherence = (prev, gradient_coherence(prev))
        if gradient_coherence(small) - self._ref_coherence[1] > _TRACK_MAX_COHERENCE_GAIN:
            return []  # smeared along one direction since: the flow drifts (below)
        # locally normalised, both: a frame of fog or dusk then looks like the clear one before it
        small, prev = normalise_contrast(small, 1.0), normalise_contrast(prev, 1.0)
        L = self.pad.layers[k0]
        H = homography_from_quads(L.corners_m[:, :2], (np.asarray(c0, float) + 0.5) / 2 - 0.5)
        lo, hi = L.outline_m[:, :2].min(axis=0), L.outline_m[:, :2].max(axis=0)
        u = np.linspace(0, 1, 9)
        grid = lo + (hi - lo) * np.stack(np.meshgrid(u, u), axis=-1).reshape(-1, 2)
        pts = apply_homography(H, grid).astype(np.float32)
        side = mean_side(np.asarray(c0, float)) / 2
        win = int(np.clip(side / 4, 7, 31)) | 1
        if _sharpness(small, pts) < _TRACK_MIN_SHARPNESS * _sharpness(prev, pts):
            return []  # blurred since: the flow drifts (10-17 % off on 15-45 px motion blur)
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev, small, pts, None, winSize=(win, win), maxLevel=3)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(small, prev, nxt, None, winSize=(win, win), maxLevel=3)
        good = (st[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm(back - pts, axis=1) < 1.0)
        if good.sum() < _TRACK_MIN_POINTS:
            return []
        G, inl = cv2.findHomography(pts[good], nxt[good], cv2.RANSAC, 1.5)
        if G is None or inl.sum() < _TRACK_MIN_POINTS:
            return []
        out = []
        for k, c in layers:
            q = apply_homography(G, (np.asarray(c, float) + 0.5) / 2 - 0.5) * 2 + 0.5
            if _inside(q, gray.shape) and mean_side(q) >= self.config.candidates.min_side_px:
                out.append((k, q))
        return out

    def _poseable(self, dets: list[LayerDetection], cam: Camera, shape) -> bool:
        """Whether any layer found could enter a pose: decoded, or its whole printed tag in view."""
        return any(d.decoded or self._whole_tag_in_view(cam.undistort_pixels(d.corners), d.layer, cam, shape)
                   for d in dets)

    def _whole_tag_in_view(self, und_corners: np.ndarray, layer: int, cam: Camera, shape) -> bool:
        """Whether all 10x10 cells of the layer whose border square is at ``und_corners``
        (undistorted px) lie inside the frame."""
        L = self.pad.layers[layer]
        H = homography_from_quads(L.corners_m[:, :2], und_corners)
        return _inside(_distorted(cam, apply_homography(H, L.outline_m[:, :2])), shape)

    def _code_reads(self, gray: np.ndarray, corners: np.ndarray, layer: int, max_mismatch: int | None = None,
                    chance: bool = False) -> bool:
        """The quad's code cells read as this layer's code (cells.py): at least code_min_known
        known, at most max_mismatch (default code_max_mismatch) wrong (_read_stands, ``chance``)."""
        known, mism = self._cell_read(gray, corners, layer)
        return self._read_stands(known, mism, self.config.code_max_mismatch if max_mismatch is None else max_mismatch,
                                 chance)

    def _cell_read(self, cells: np.ndarray, corners: np.ndarray, layer: int) -> tuple[int, int]:
        """(known, wrong) code cells of the layer read on ``corners`` (cells.py; every read of one
        layer's code goes through here)."""
        return cell_agreement(cells, corners, self.pad.layers[layer], data_only=True,
                              occluded_unknown=self.config.code_occluded_unknown)

    def _code_known(self, cells: np.ndarray, corners: np.ndarray, layer: int) -> bool:
        """Whether at least code_min_known of the layer's code cells read (right or wrong) on ``corners``."""
        return self._cell_read(cells, corners, layer)[0] >= self.config.code_min_known

    def _aligned(self, gray: np.ndarray, corners: np.ndarray, layer: int,
                 unknown: np.ndarray | None, max_move: float = 0.35, min_cc: float | None = None) -> np.ndarray | None:
        """The layer's corners with its printed code aligned to the frame from ``corners``
        (align.py), or None where the alignment fails or correlates under code_align_min_cc.
        Left out of it: ``unknown`` (a foggy frame), else clipped pixels and a margin (glare).
        Where it fails or correlates under the limit on a sharp, clear frame, it is fitted once
        more without the pixels it leaves unexplained (code_align_reject_outliers)."""
        if self.config.code_align_min_cc > 1:
            return None
        mask = _shown(gray, unknown)
        found = align_to_code(gray, corners, self.pad, layer, mask, max_move=max_move)
        min_cc = self.config.code_align_min_cc if min_cc is None else min_cc
        if self.config.code_align_reject_outliers and (found is None or found[1] < min_cc) and unknown is None \
                and mean_side(corners) >= _OUTLIER_FIT_MIN_SIDE and not self._blurs_of(gray):
            # a bar or a glare halo the template does not show pulled the fit: again without it.
            # Not on a smeared frame (the sharp template leaves the whole smear unexplained: a
            # fit 7 px off on an 85 px layer, seed 10137 frame 71), nor on a foggy one (its
            # unknown mask has left out what is in front of the fog; in fog, smeared, the blur
            # estimate can miss the smear: 4 px off on a 64 px layer, a pose 7 % off, seed 10141
            # frame 245), nor on a small tag
            found = align_to_code(gray, corners, self.pad, layer, mask, max_move=min(max_move, _OUTLIER_FIT_MAX_MOVE),
                                  reject_outliers=True)
        return None if found is None or found[1] < min_cc else found[0]

    def _reads_no_worse(self, cells: np.ndarray, corners: np.ndarray, before: np.ndarray, layer: int) -> bool:
        """The layer's code cells read on ``corners`` with no more wrong cells than on ``before``,
        and as many known (or code_min_known)."""
        known, mism = self._cell_read(cells, corners, layer)
        known0, mism0 = self._cell_read(cells, before, layer)
        return mism <= mism0 and known >= min(known0, self.config.code_min_known)

    def _glare_read(self, glare_cells: np.ndarray | None, corners: np.ndarray, layer: int) -> bool:
        """On a foggy frame with glare, the quad's code cells read as this layer's code with the
        glare's cells unknown, at most fog_glare_max_mismatch wrong (False without glare_cells)."""
        return glare_cells is not None and self._code_reads(glare_cells, corners, layer,
                                                            self.config.fog_glare_max_mismatch)

    def _names_other_tag(self, gray: np.ndarray, corners: np.ndarray, layer: int) -> bool:
        """The quad's code cells read as another code of the family, not this layer's (cells.py)."""
        cfg = self.config
        known, ours, other = best_other_code(gray, corners, self.pad.layers[layer], cfg.code_occluded_unknown)
        return known >= cfg.code_other_known and other <= cfg.code_other_max and ours > cfg.code_max_mismatch

    def _roi(self, t: float | None, shape) -> tuple[int, int, int, int] | None:
        """Video (capture times given): the region around where the pad was a moment ago, grown
        by ``roi_margin`` of its size; None (the whole frame) without a recent sighting, every
        ``roi_full_every`` frames, or when the region would be most of the frame anyway."""
        cfg = self.config
        if not cfg.roi or t is None or self._last_seen is None or self._last_seen[0] is None:
            return None
        t_seen, pts = self._last_seen
        if not 0 <= t - t_seen <= cfg.prior_timeout_s or self._frames_since_full + 1 >= cfg.roi_full_every:
            return None
        h, w = shape[:2]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        grow = cfg.roi_margin * float((hi - lo).max()) + 48
        x0, y0 = (int(np.floor(v - grow)) // 2 * 2 for v in lo)  # even: libapriltag decimates by 2
        x1, y1 = (int(np.ceil(v + grow)) for v in hi)
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        if (x1 - x0) * (y1 - y0) > 0.6 * w * h:
            return None
        return x0, y0, x1, y1

    @property
    def _retry_decoder(self) -> Decoder:
        if self._retry is None:  # the normalised copy has full contrast: libapriltag's own floor
            self._retry = Decoder(self.pad, lambda width: replace(self.config.apriltag_for(width),
                                                                  min_white_black_diff=20))
        return self._retry

    def _enhanced(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A foggy frame's contrast-normalised copy, and its ``unknown_pixels`` (left out of the
        normalisation)."""
        unknown = unknown_pixels(gray, self.config.low_contrast_span / 2)
        return normalise_contrast(gray, unknown=unknown), unknown

    def _deblurred(self, gray: np.ndarray) -> np.ndarray | None:
        """The restored frame when the frame is smeared along one direction and the Wiener filter
        for the estimated blur (each candidate length) lets a layer decode; else, with
        ``deblur_undecoded_pass``, the first restoration tried; else None (deblur.py).
        A foggy frame gets a second try on a denoised copy (below)."""
        import cv2

        from .deblur import estimate_motion_blur, faint_blurs, same_blur, wiener_deblur

        cfg = self.config
        first = None  # the first restoration tried: every stage's, where none decodes
        for length, angle in self._blurs_of(gray):  # the estimate a blur read made, if any
            restored = wiener_deblur(gray, length, angle, sharp_ratio=cfg.deblur_sharp_ratio)
            if self._decoder(restored):
                return restored
            first = restored if first is None else first
        if not (cfg.low_contrast_retry and low_contrast(gray, cfg.low_contrast_span)):
            return first if cfg.deblur_undecoded_pass else None
        # fog and blur together: sensor noise (sigma 3-8) swamps the faint smear's gradients
        # (coherence 0.00-0.05 on such frames), so the estimate and the filter work on a denoised
        # copy, and its restoration, as faint as the frame and below the decoder's contrast
        # floor, is decoded on its normalised copy as _detect would. After the plain try: a
        # frame only smeared can be low in contrast too, and there the plain one decodes
        denoised = cv2.GaussianBlur(gray, (0, 0), _FOGGY_DENOISE_SIGMA)
        blurs = estimate_motion_blur(denoised, min_coherence=cfg.deblur_min_coherence, faint=True)[0]
        tries = [(length, angle, nsr) for length, angle in blurs for nsr in _FOGGY_NSR]
        if cfg.deblur_faint_search:  # and the best kernel a search judged by the restored pad's two tones
            tries += [(length, angle, _SEARCHED_NSR) for length, angle in faint_blurs(gray)
                      if not any(same_blur((length, angle), b, 2, 5) for b in blurs)][:1]
        for length, angle, nsr in tries:
            restored = wiener_deblur(denoised, length, angle, nsr)
            if self._retry_decoder(self._enhanced(restored)[0]):
                return restored
            first = restored if first is None else first
        return first if cfg.deblur_undecoded_pass else None

    def _pad_inside(self, dets, roi, cam: Camera, shape) -> bool:
        """Whether the whole pad, where the largest decoded layer says it is, lies in the region
        (as far as it lies in the frame): a pad half out of the region hides layers."""
        if not dets:
            return False
        ref = min(dets, key=lambda d: d.layer)
        H = homography_from_quads(self.pad.layers[ref.layer].corners_m[:, :2], cam.undistort_pixels(ref.corners))
        outline = _distorted(cam, apply_homography(H, self.pad.layers[0].outline_m[:, :2]))
        h, w = shape[:2]
        lo = np.maximum(outline.min(axis=0), 0)
        hi = np.minimum(outline.max(axis=0), [w - 1, h - 1])
        x0, y0, x1, y1 = roi
        return bool(lo[0] >= x0 and lo[1] >= y0 and hi[0] <= x1 - 1 and hi[1] <= y1 - 1)

    def _solve(self, dets, und, use, cam: Camera, prior_R, up_c=None) -> PnPResult | None:
        obj = np.concatenate([self.pad.layers[dets[i].layer].corners_m for i in use])
        img = np.concatenate([und[i] for i in use])
        weights = None
        if len(use) > 1 and self.config.layer_weight_power > 0:
            sides = np.array([mean_side(und[i]) for i in use])
            weights = np.repeat((sides / sides.max()) ** self.config.layer_weight_power, 4)
        try:
            return solve_pnp(obj, img, cam.K, self.config.pnp, prior_R, weights, up_c)
        except ValueError:
            return None

    def _residual_outlier(self, dets, und, use, cam: Camera, res: PnPResult) -> int | None:
        """The undecoded layer whose corners the decoded layers' own pose misses by far more than
        it misses theirs (and by more than outlier_px): a CNN verdict with corners the pad cannot
        have. Judged on the decoded layers' pose, not the joint one: a large CNN layer would
        otherwise pull the joint pose onto itself (layers weigh by size) and hide."""
        decoded = [i for i in use if dets[i].decoded]
        if len(use) < 2 or len(decoded) == len(use) or not decoded:
            return None
        def layer_rms(pose):
            return {i: reprojection_rms(self.pad.layers[dets[i].layer].corners_m, und[i], cam.K, pose.R_cp, pose.t_cp)
                    for i in use}

        rms = layer_rms(res)
        if max(rms[i] for i in decoded) > 0.25 or max(rms.values()) > self.config.outlier_px:
            # the joint pose misses the decoded layers, or something: ask their own pose (when the
            # joint pose fits the decoded layers to 0.25 px, their own pose is the same)
            rms = layer_rms(self._solve(dets, und, decoded, cam, None) or res)
        ref = max(rms[i] for i in decoded)
        worst = max((i for i in use if not dets[i].decoded), key=lambda i: rms[i])
        limit = max(self.config.outlier_px, self.config.outlier_ratio * ref)
        return worst if rms[worst] > limit else None

    def _without_one(self, dets, und, use, cam: Camera, prior_R, up_c, cells, glare_cells, alone_read,
                     from_nesting) -> tuple[int, PnPResult] | None:
        """(the undecoded layer left out, the pose without it) for a flagged pose of two or more
        layers: of the poses solved without one undecoded layer, the one with the lowest residual
        that fits within drop_one_margin of the limit for the layers left, or None. What is left
        must still stand as a pose on its own, as any pose of CNN layers: a decoded layer,
        verified_alone_layers found apart (not one placed by another's nesting), or a layer whose
        cells read as its code."""
        if len(use) < 2:
            return None
        best = None
        for i in use:
            if dets[i].decoded:
                continue
            rest = [j for j in use if j != i]
            apart = [j for j in rest if j not in from_nesting]
            if not (any(dets[j].decoded for j in rest) or len(apart) >= self.config.verified_alone_layers
                    or any(self._reads_alone(dets, j, alone_read, cells, glare_cells) for j in rest)):
                continue
            res = self._solve(dets, und, rest, cam, prior_R, up_c)
            if res is not None and res.t_cp[2] > 0 \
                    and not self._implausible(res, [und[j] for j in rest], self.config.drop_one_margin) \
                    and (best is None or res.reproj_px < best[1].reproj_px):
                best = (i, res)
        return best

    def _reads_alone(self, dets, i: int, alone_read, cells, glare_cells) -> bool:
        """Whether layer ``i``'s cells read as its code well enough to make a pose of CNN layers by
        themselves: read so on the corners the pose uses (``alone_read``: not one only the sure
        read let in), or within code_max_mismatch now (gate_read_max_mismatch where the CNN is sure
        of it, held to code_read_max_chance), or on a foggy frame's glare copy."""
        d, cfg = dets[i], self.config
        limit = max(cfg.gate_read_max_mismatch, cfg.code_max_mismatch) if d.score >= cfg.verifier_threshold \
            else cfg.code_max_mismatch
        return i in alone_read or self._code_reads(cells, d.corners, d.layer, limit, chance=True) \
            or self._glare_read(glare_cells, d.corners, d.layer)

    def _implausible(self, res: PnPResult, layers_px: list[np.ndarray], scale: float = 1.0) -> tuple[str, ...]:
        """Why a pose can't be trusted, or () for a good one: a reprojection error beyond what
        corner noise gives for layers of this size (a wrong corner, a wrong layer); ``scale``
        times that limit."""
        smallest = min(mean_side(q) for q in layers_px)
        limit = scale * (self.config.max_reproj_px + self.config.max_reproj_frac * smallest)
        if len(layers_px) == 1:
            limit *= self.config.single_layer_reproj_scale
        return (f"reprojection {res.reproj_px:.2f} px > {limit:.2f} px",) if res.reproj_px > limit else ()

    def _prior_R(self, t: float | None) -> np.ndarray | None:
        """The previous rotation, to break a planar ambiguity, only when both frames have capture
        times within prior_timeout_s: without times, frames are independent (their order must not
        change a result)."""
        if self._prior is None or t is None or self._prior[0] is None:
            return None
        t_prev, R = self._prior
        return R if 0 <= t - t_prev <= self.config.prior_timeout_s else None

    def reset(self) -> None:
        """Forget the previous pose (a new video, a cut)."""
        self._prior = None
        self._last_seen = None
        self._seen_before = None
        self._track_ref = None
        self._ref_coherence = None
        self._frames_since_full = 0
        self._frames_since_lines = 0
        self._frames_since_deblur = 0
        self._frames_since_search = None

    def _line_worker(self):
        """The thread the line stage runs on (made on first use)."""
        if self._lines is None:
            from concurrent.futures import ThreadPoolExecutor

            self._lines = ThreadPoolExecutor(max_workers=1, thread_name_prefix="nestedtag-lines")
        return self._lines

    def close(self) -> None:
        if self._lines is not None:
            self._lines.shutdown(wait=True)
            self._lines = None
        self._decoder.close()
        if self._retry is not None:
            self._retry.close()

    def __enter__(self) -> Detector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _two_best(ranked, have: set[int]) -> list[tuple[int, int]]:
    """(layer, corner order r) of the two best readings (``_ranked_readings``) of the layers not
    in ``have``: those a failed read tries again another way."""
    return [(k, r) for *_, k, r in ranked if k not in have][:2]


def _named(layer: int) -> list[tuple[int, int, int, int]]:
    """The ranking (as ``_ranked_readings``) of a quad whose layer and corner order the pad's
    own CNN named: that one reading."""
    return [(0, 0, layer, 0)]


_OUTLIER_FIT_MIN_SIDE = 40.0  # px: a layer the code alignment may fit without unexplained pixels (4 px a cell)
_OUTLIER_FIT_MAX_MOVE = 0.2  # of the side: how far that fit may move a corner (it mends a near quad)


def _shown(gray: np.ndarray, unknown: np.ndarray | None) -> np.ndarray | None:
    """The mask (uint8, nonzero where the frame shows the pad) a code alignment fits on:
    ``unknown`` left out (a foggy frame), else clipped pixels and a margin (glare); None: all."""
    import cv2

    if unknown is None and (gray >= 250).any():
        unknown = cv2.dilate((gray >= 250).view(np.uint8), np.ones((9, 9), np.uint8)).view(bool)
    return None if unknown is None else (~unknown).view(np.uint8)


def _same_corners(a: np.ndarray, b: np.ndarray, frac: float = 0.1) -> bool:
    """The same quad, corner for corner (in any cyclic order), within frac of its size."""
    d1, d2 = a[2] - a[0], a[3] - a[1]  # the diagonals: area = |d1 x d2| / 2
    tol = frac * float(np.sqrt(abs(d1[0] * d2[1] - d1[1] * d2[0]) / 2)) + 2.0
    if float(np.abs(a.sum(axis=0) - b.sum(axis=0)).max()) > 4 * tol:  # centres apart: not the same
        return False
    return min(float(np.abs(np.roll(a, k, axis=0) - b).max()) for k in range(4)) < tol


_OUTLINE_SCALE = TOTAL_CELLS / BORDER_CELLS  # the printed tag's width over its border square's

# tracking (Detector._tracked_quads), chosen on severe videos of seeds 100 and 101
# (docs/detector.md, "Video: tracking"): the pad's region must keep this share of its sharpness
# (without the gate 3-4 wrong poses per 360 adverse frames under motion blur + glare) ...
_TRACK_MIN_SHARPNESS = 0.75
# ... in a foggy frame, something in front of the fog must cover this share of the box around
# the last decoded corners of the pad's largest layer (low contrast + motion blur, seeds 100-115:
# wrong poses 16 -> 3, right 317 -> 324 of 576; + occlusion 186 -> 184 of 288, + glare 126 both;
# severe videos seeds 21 / 4242 / 777: 74.4 / 75.0 / 77.0 -> 74.3 / 74.8 / 77.2 %, wrong
# 2 / 1 / 6 -> 1 / 1 / 3) ...
_TRACK_FOGGY_COVER = 0.01
# ... and the frame's gradients must not have turned one-sided since (``gradient_coherence`` up by more
# than this: a smear along one direction; glare's sharp rim passes the sharpness gate). Severe
# videos, gate off -> on: seed 9999 71.3 -> 71.9 %, wrong 10 -> 2 (motion blur + glare, tracked
# corners 5-7 px off, coherence up 0.54-0.63); 2718 69.3 -> 69.6 %, 10 -> 8; 777 77.2 -> 76.3 %
# (5 right tracked motion blur + occlusion frames lost); 21, 4242, 31415 unchanged; motion blur +
# glare alone, seeds 1-16: 113 -> 109 right, 2 -> 1 wrong. (At 0.3: 21 / 4242 0.6 / 0.4 points
# below 0.5's rate, 777 the same, 9999 1 wrong.)
_TRACK_MAX_COHERENCE_GAIN = 0.5
_TRACK_MIN_POINTS = 12  # ... and this many of the 81 grid points follow, forward and back, and fit


def _half(gray: np.ndarray) -> np.ndarray:
    """The frame at half size (area average), as tracking keeps it (0.04 ms at 720p; the local
    normalisation, 1.6 ms, waits until a frame needs tracking)."""
    import cv2

    return cv2.resize(gray, (gray.shape[1] // 2, gray.shape[0] // 2), interpolation=cv2.INTER_AREA)


def _sharpness(img: np.ndarray, pts: np.ndarray) -> float:
    """Mean absolute difference of neighbouring pixels over the box around ``pts``."""
    x0, y0 = np.maximum(np.floor(pts.min(axis=0)).astype(int), 0)
    x1, y1 = np.ceil(pts.max(axis=0)).astype(int) + 1
    a = img[y0:y1, x0:x1].astype(np.float32)
    if min(a.shape) < 2:
        return 0.0
    return float(np.abs(np.diff(a, axis=0)).mean() + np.abs(np.diff(a, axis=1)).mean())


_FOGGY_DENOISE_SIGMA = 4.0  # px: the blur retry on a foggy frame (_deblurred); at 2 the smear's
# coherence stayed under the gate on most low contrast + motion blur frames of seeds 100 / 101
_FOGGY_NSR = (0.01, 0.05)  # ... and the Wiener filter's noise-to-signal ratios it tries there
_SEARCHED_NSR = 0.01  # ... and the one for the searched kernel (deblur_faint_search): on seeds 9421-9423
# (180 frames) 0.01 alone posed 142, both 143, 0.05 alone 138 and a wrong pose more; two kernels 143


def _distorted(cam: Camera, und_px: np.ndarray) -> np.ndarray:
    """Undistorted pixels -> the camera's distorted pixels (identity without distortion)."""
    if not cam.has_distortion:
        return np.asarray(und_px, float)
    rays = np.column_stack([und_px, np.ones(len(und_px))]) @ np.linalg.inv(cam.K).T
    return cam.project(rays)


def _inside(px: np.ndarray, shape) -> bool:
    h, w = shape[:2]
    return bool(np.all(px >= 0) and np.all(px[:, 0] <= w - 1) and np.all(px[:, 1] <= h - 1))
