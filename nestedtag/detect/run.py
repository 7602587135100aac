"""``nestedtag detect``: run the detector over a source, write JSONL and an annotated video.

Outputs are written to temporary files beside their targets and renamed when the
run ends, also on Ctrl-C, so a target is never half a line: an interrupted run
keeps every finished frame.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from nestedtag.errors import ImageError, SourceError
from nestedtag.geometry.camera import Camera
from nestedtag.io import atomic_open, atomic_path
from nestedtag.pad import PadSpec
from nestedtag.sources import open_source

from .config import DetectorConfig
from .pipeline import Detector

__all__ = ["DetectRun", "run_detection", "format_summary"]

log = logging.getLogger("nestedtag.detect")


@dataclass
class DetectRun:
    frames: int = 0
    pose_frames: int = 0
    layer_frames: dict = field(default_factory=dict)  # layer index -> frames with it
    stage_ms: dict = field(default_factory=dict)  # stage -> list of ms
    dropped: int = 0
    bad_frames: int = 0  # could not be decoded: skipped
    mcap_counts: dict = field(default_factory=dict)  # messages per MCAP topic
    resized_frames: int = 0  # of another size than the first: resized into the annotated video
    interrupted: bool = False
    wall_s: float = 0.0

    def summary(self) -> dict:
        n = max(self.frames, 1)
        return {
            "frames": self.frames,
            "pose_rate": self.pose_frames / n,
            "layer_rate": {str(k): v / n for k, v in sorted(self.layer_frames.items())},
            "median_ms": {k: float(np.median(v)) for k, v in self.stage_ms.items()},
            "dropped_frames": self.dropped,
            "bad_frames": self.bad_frames,
            "resized_frames": self.resized_frames,
            "interrupted": self.interrupted,
            "fps": self.frames / self.wall_s if self.wall_s > 0 else None,
        }


_COLOURS_RGB = [(1.0, 0.8, 0.0), (0.0, 1.0, 0.0), (1.0, 0.3, 1.0), (0.0, 1.0, 1.0)]


def run_detection(source: str, pad: PadSpec, camera: Camera | None, out_jsonl: str | None = None,
                  out_video: str | None = None, max_frames: int | None = None,
                  config: DetectorConfig = DetectorConfig(), verifier="default", progress: bool = True,
                  out_mcap: str | None = None, topic: str | None = None, camera_info_topic: str | None = None,
                  listen: bool = False) -> DetectRun:
    """camera None: a bag's own camera_info for its topic, else the bundled default camera."""
    import cv2

    run = DetectRun()
    src = open_source(source, topic=topic, camera_info_topic=camera_info_topic, listen=listen)
    if camera is None:
        camera = (src.camera() if hasattr(src, "camera") else None) or Camera.default()
    jpath = Path(out_jsonl) if out_jsonl else None
    vpath = Path(out_video) if out_video else None
    writer = None
    bar = None
    unusable = 0
    last_t = 0.0
    t_start = time.perf_counter()
    if not src.live:
        # a recording waits for us: every frame gets every stage (search_every is for live frames)
        config = replace(config, search_every=1)
    with contextlib.ExitStack() as stack:
        stack.enter_context(src)
        det = stack.enter_context(Detector(pad, camera, config, verifier))
        # outputs appear whole when the run ends, also on Ctrl-C (every finished frame kept)
        jf = stack.enter_context(atomic_open(jpath, keep_partial=True)) if jpath else None
        fw = None
        if out_mcap:
            from nestedtag.foxglove import FoxgloveWriter

            fw = stack.enter_context(FoxgloveWriter(out_mcap))
        total = len(src)
        if max_frames:
            total = min(total, max_frames) if total else max_frames
        if progress and not src.live:
            from tqdm import tqdm

            bar = tqdm(total=total or None, desc="detect", unit="frame")
        try:
            for i, t, frame in src:
                if max_frames is not None and i >= max_frames:
                    break
                try:
                    res = det.detect(frame, t)
                except ImageError as exc:  # a frame the detector can't take (too small, odd channels)
                    unusable += 1
                    if unusable == 1:
                        log.warning("frame %d skipped: %s (counted in the summary)", i, exc)
                    continue
                run.frames += 1
                run.pose_frames += res.pose is not None
                for d in res.layers:
                    run.layer_frames[d.layer] = run.layer_frames.get(d.layer, 0) + 1
                for k, v in res.timings_ms.items():
                    run.stage_ms.setdefault(k, []).append(v)
                record = res.to_json(frame=i)
                last_t = float(t) if t is not None else 0.0
                if jf is not None:
                    jf.write(json.dumps(record) + "\n")
                if fw is not None:
                    _mcap_frame(fw, frame, res, record, pad, det.camera_for(frame.shape[1], frame.shape[0]), t, i)
                if vpath is not None:
                    from .annotate import annotate

                    img = annotate(frame, res, pad, camera)
                    if writer is None:
                        vtmp = stack.enter_context(atomic_path(vpath, suffix=vpath.suffix or ".mp4",
                                                               keep_partial=True))
                        fps = getattr(src, "fps", 30.0) or 30.0
                        video_size = (img.shape[1], img.shape[0])
                        writer = cv2.VideoWriter(str(vtmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, video_size)
                        if not writer.isOpened():
                            raise SourceError(f"can't write video {vpath}: no mp4v encoder in this OpenCV")
                    if (img.shape[1], img.shape[0]) != video_size:
                        run.resized_frames += 1  # VideoWriter would drop it silently
                        img = cv2.resize(img, video_size, interpolation=cv2.INTER_AREA)
                    writer.write(img)
                if bar is not None:
                    bar.update(1)
        except KeyboardInterrupt:
            run.interrupted = True
        finally:
            if bar is not None:
                bar.close()
            if writer is not None:
                writer.release()
            run.dropped = src.dropped
            run.bad_frames = src.bad_frames + unusable
        if fw is not None:  # the summary closes the MCAP (written also after Ctrl-C)
            fw.json("/summary", last_t, run.summary(), "nestedtag.DetectSummary")
            fw.metadata("nestedtag.summary", run.summary())
            run.mcap_counts = dict(fw.counts)
    run.wall_s = time.perf_counter() - t_start
    return run


def _mcap_frame(fw, frame, res, record, pad: PadSpec, cam: Camera, t: float, i: int) -> None:
    """One frame into the MCAP: image, calibration, annotations, the pose (transform, pose, covariance)."""
    t = float(t if t is not None else i / 30.0)
    fw.image("/camera/image", t, frame)
    fw.camera("/camera/calibration", t, cam)
    fw.annotations("/pad/annotations", t, [
        (d.corners, _COLOURS_RGB[d.layer % len(_COLOURS_RGB)], d.label()) for d in res.layers])
    fw.json("/detections", t, record, "nestedtag.FrameResult")
    p = res.pose
    if p is not None:
        fw.frame_transform("/tf", t, "camera", "pad", p.t_cp, p.R_cp)
        cov = np.zeros((6, 6))  # ours: (rotation d, t); Foxglove's: (x, y, z, rx, ry, rz)
        cov[:3, :3], cov[3:, 3:] = p.cov[3:, 3:], p.cov[:3, :3]
        cov[:3, 3:], cov[3:, :3] = p.cov[3:, :3], p.cov[:3, 3:]
        fw.pose("/pad/pose", t, "camera", p.t_cp, p.R_cp, cov)


def format_summary(run: DetectRun, pad: PadSpec) -> str:
    s = run.summary()
    lines = [f"{s['frames']} frames" + (" (interrupted)" if s["interrupted"] else "")
             + (f", {s['fps']:.1f} frames/s" if s["fps"] else "")
             + (f", {s['dropped_frames']} dropped by the live camera" if s["dropped_frames"] else "")
             + (f", {s['bad_frames']} could not be decoded (skipped)" if s["bad_frames"] else "")
             + (f", {s['resized_frames']} of another size (resized in the video)" if s["resized_frames"] else ""),
             f"pose on {100 * s['pose_rate']:.1f} % of frames"]
    for k, layer in enumerate(pad.layers):
        rate = s["layer_rate"].get(str(k), 0.0)
        lines.append(f"layer {k} (id {layer.tag_id}, {layer.total_width_m * 100:g} cm): {100 * rate:.1f} % of frames")
    if s["median_ms"]:
        lines.append("median ms per stage: " + ", ".join(f"{k} {v:.2f}" for k, v in s["median_ms"].items()))
    return "\n".join(lines)
