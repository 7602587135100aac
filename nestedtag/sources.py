"""Frame sources: a video file, an image folder or glob, or a live camera.

Every source yields ``(index, t, frame)`` with ``t`` the capture time in
seconds: the video's timestamp, ``index / fps`` for images, and the monotonic
clock at grab time for a live camera. A live camera is read by a thread that
keeps only the newest frame, so a slow consumer drops frames instead of
falling behind (``dropped`` counts them). :class:`Realtime` replays a file on the
monotonic clock (media time rebased at its first frame, paced), for flight dry runs.

Closing is safe from another thread: a capture is never released while a ``read()`` runs
on it (FFmpeg aborts the process when it is).
"""

from __future__ import annotations

import glob
import logging
import os
import threading
import time
from pathlib import Path

import numpy as np

from .errors import SourceError
from .framesource import FrameSource

__all__ = ["FrameSource", "Realtime", "open_source", "IMAGE_SUFFIXES", "to_uint8"]

log = logging.getLogger("nestedtag.sources")


def to_uint8(img: np.ndarray) -> np.ndarray:
    """A frame of any depth as 8-bit: 16-bit by its used bit depth (a 12-bit sensor in a 16-bit file
    is 0..4095: keeping the top 8 bits of 16 would leave it black), signed by its non-negative
    range, float [0, 1] scaled (other floats by their maximum)."""
    if img.dtype == np.uint8:
        return img
    if img.dtype in (np.uint16, np.int16, np.int32, np.uint32):
        a = np.clip(img.astype(np.int64), 0, None)
        top = int(a.max()) if a.size else 0
        bits = max(8, top.bit_length())
        return (a >> (bits - 8)).astype(np.uint8)
    if np.issubdtype(img.dtype, np.floating):
        a = np.nan_to_num(img.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        scale = 255.0 if a.max(initial=0) <= 1.0 else 255.0 / a.max()
        return np.clip(np.round(a * scale), 0, 255).astype(np.uint8)
    raise SourceError(f"frames of type {img.dtype} are not supported; give 8- or 16-bit images")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


class ImageFiles(FrameSource):
    def __init__(self, paths: list[Path], fps: float) -> None:
        self.paths, self.fps = paths, fps

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self):
        import cv2

        for i, p in enumerate(self.paths):
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if img is None:
                self.bad_frames += 1
                if self.bad_frames == 1:
                    log.warning("can't decode image %s: skipped (bad frames are counted in the summary)", p)
                continue
            yield i, i / self.fps, to_uint8(img)


class VideoFile(FrameSource):
    def __init__(self, path: Path) -> None:
        import cv2

        self.path = path
        self.cap = cv2.VideoCapture(str(path))
        if not self.cap.isOpened():
            raise SourceError(f"can't open video {path}: OpenCV has no decoder for it or it is corrupt")
        self.fps = self.cap.get(cv2.CAP_PROP_FPS) or 30.0
        self.count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return max(self.count, 0)

    def __iter__(self):
        import cv2

        i, failed = 0, 0
        while True:
            with self._lock:
                if self.cap is None:
                    return
                ok, frame = self.cap.read()
                ms = self.cap.get(cv2.CAP_PROP_POS_MSEC) if ok else 0.0
            if not ok:
                # a corrupt frame inside the file: skip it; the end (or 25 failures in a row) stops
                if self.count and i < self.count and failed < 25:
                    failed += 1
                    self.bad_frames += 1
                    if self.bad_frames == 1:
                        log.warning("%s: frame %d can't be decoded: skipped (counted in the summary)", self.path, i)
                    i += 1
                    continue
                break
            failed = 0
            yield i, (ms / 1000.0 if ms and ms > 0 else i / self.fps), frame
            i += 1

    def close(self) -> None:
        with self._lock:  # never inside a read
            if self.cap is not None:
                self.cap.release()
                self.cap = None


class LiveCamera(FrameSource):
    live = True

    def __init__(self, device, width: int | None = None, height: int | None = None) -> None:
        import cv2

        self.device = device
        self.cap = cv2.VideoCapture(device)
        if not self.cap.isOpened():
            raise SourceError(
                f"can't open camera {device!r}: no such device or it is busy "
                "(list devices with `v4l2-ctl --list-devices`; check permissions on /dev/video*)"
            )
        if width:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._latest: tuple[float, np.ndarray] | None = None
        self._read_lock = threading.Lock()
        self._cond = threading.Condition()
        self._stop = False
        self._grabbed = 0
        self._thread = threading.Thread(target=self._run, name="nestedtag-camera", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            with self._read_lock:
                if self.cap is None:
                    return
                ok, frame = self.cap.read()
            t = time.monotonic()  # capture time, as close to the grab as user space gets
            with self._cond:
                if not ok:
                    self._stop = True
                    self._cond.notify_all()
                    return
                if self._latest is not None:
                    self.dropped += 1  # the consumer did not take the previous frame
                self._latest = (t, frame)
                self._grabbed += 1
                self._cond.notify_all()

    def __iter__(self):
        i = 0
        while True:
            with self._cond:
                while self._latest is None and not self._stop:
                    self._cond.wait(timeout=1.0)
                if self._latest is None:
                    return
                t, frame = self._latest
                self._latest = None
            yield i, t, frame
            i += 1

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        with self._read_lock:  # never inside a read, even if the thread did not end in time
            if self.cap is not None:
                self.cap.release()
                self.cap = None


class Realtime(FrameSource):
    """A recorded source replayed on the monotonic clock: frame times become
    ``first arrival + (t - t_first)`` and frames are released when that time comes, as a
    camera would deliver them. Live sources pass through unchanged."""

    def __init__(self, source: FrameSource) -> None:
        self.source = source
        self.live = source.live

    def __len__(self) -> int:
        return len(self.source)

    @property
    def dropped(self) -> int:
        return self.source.dropped

    def __iter__(self):
        if self.source.live:
            yield from self.source
            return
        offset = None
        for i, t, frame in self.source:
            if offset is None:
                offset = time.monotonic() - t
            due = t + offset
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            yield i, due, frame

    def close(self) -> None:
        self.source.close()


class NetworkStream(LiveCamera):
    """A network stream (``rtsp://``, ``udp://``, ``rtp://``, ``http(s)://``, ``tcp://``, ``srt://``)
    through OpenCV's FFmpeg, with a live camera's newest-frame semantics (a slow consumer drops
    frames, ``dropped`` counts them). When the stream breaks it reconnects with back-off (0.5 s
    doubling to 8 s); after ``give_up_s`` without a frame the source ends. Capture times come from
    the stream's own time stamps (rebased onto the monotonic clock at each connection), or the
    arrival time where it has none. ``listen``: wait for a sender to push the stream to us
    (FFmpeg's RTSP ``rtsp_flags listen``)."""

    def __init__(self, url: str, listen: bool = False, give_up_s: float = 30.0, read_timeout_s: float = 5.0) -> None:
        self.url, self.listen, self.give_up_s, self.read_timeout_s = url, listen, give_up_s, read_timeout_s
        self.reconnects = 0
        FrameSource.__init__(self)
        self._latest = None
        self._read_lock = threading.Lock()
        self._cond = threading.Condition()
        self._stop = False
        self._grabbed = 0
        self.cap = self._connect(first=True)
        self._thread = threading.Thread(target=self._run, name="nestedtag-stream", daemon=True)
        self._thread.start()

    def _open(self):
        import cv2

        key = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
        old = os.environ.get(key)
        open_s = self.read_timeout_s
        if self.listen:  # FFmpeg's own listen timeout (seconds); its generic "timeout" would end the wait at once
            os.environ[key] = f"rtsp_flags;listen|listen_timeout;{int(self.give_up_s)}"
            open_s = self.give_up_s
        try:
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(open_s * 1000),
                      cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(self.read_timeout_s * 1000)]
            cap = cv2.VideoCapture(self.url, cv2.CAP_FFMPEG, params)
        finally:
            if self.listen:
                os.environ.pop(key) if old is None else os.environ.__setitem__(key, old)
        if not cap.isOpened():
            cap.release()
            return None
        return cap

    def _connect(self, first: bool = False):
        delay, t0 = 0.5, time.monotonic()
        while not self._stop:
            cap = self._open()
            if cap is not None:
                return cap
            if time.monotonic() - t0 > self.give_up_s:
                if first:
                    raise SourceError(f"can't open stream {self.url} within {self.give_up_s:g} s: check the address, "
                                      "that the sender runs, and the firewall (UDP and RTSP ports)")
                return None
            time.sleep(delay)
            delay = min(2 * delay, 8.0)
        return None

    def _run(self) -> None:
        import cv2

        offset = None
        while not self._stop:
            with self._read_lock:
                ok, frame = (False, None) if self.cap is None else self.cap.read()
                ms = self.cap.get(cv2.CAP_PROP_POS_MSEC) if ok else 0.0
            now = time.monotonic()
            if not ok:
                with self._read_lock:
                    if self.cap is not None:
                        self.cap.release()
                        self.cap = None
                if self._stop:
                    break
                log.warning("stream %s broke: reconnecting", self.url)
                cap = self._connect()
                if cap is None:
                    break
                with self._read_lock:
                    self.cap = cap
                self.reconnects += 1
                offset = None
                continue
            if ms and ms > 0:
                if offset is None or abs(ms / 1000.0 + offset - now) > 0.5:
                    offset = now - ms / 1000.0  # first frame, or the stream's clock jumped (a new sender)
                t = min(ms / 1000.0 + offset, now)  # the stream's spacing, never ahead of arrival
            else:
                t = now
            with self._cond:
                if self._latest is not None:
                    self.dropped += 1
                self._latest = (t, frame)
                self._grabbed += 1
                self._cond.notify_all()
        with self._cond:
            self._stop = True
            self._cond.notify_all()


STREAM_SCHEMES = ("rtsp://", "rtsps://", "udp://", "rtp://", "http://", "https://", "tcp://", "srt://", "rtmp://")


def open_source(spec: str, fps: float = 30.0, topic: str | None = None, camera_info_topic: str | None = None,
                listen: bool = False) -> FrameSource:
    """``0`` or ``/dev/video0``: live camera; ``rtsp://``, ``udp://`` ...: a network stream; a ROS 1
    or ROS 2 bag or an MCAP file (``topic``: which image topic); a folder or glob: images (sorted);
    else a video file."""
    if spec.startswith(STREAM_SCHEMES):
        return NetworkStream(spec, listen=listen)
    from .bags import BagSource, is_bag

    if is_bag(spec):
        return BagSource(spec, topic, camera_info_topic)
    if topic or camera_info_topic:
        raise SourceError(f"--topic and --camera-info-topic are for bags and MCAP files; {spec} is neither")
    if spec.isdigit():
        return LiveCamera(int(spec))
    if spec.startswith("/dev/video"):
        return LiveCamera(spec)
    p = Path(spec)
    if p.is_dir():
        paths = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        if not paths:
            raise SourceError(f"folder {p} has no images ({', '.join(IMAGE_SUFFIXES)})")
        return ImageFiles(paths, fps)
    if any(ch in spec for ch in "*?["):
        paths = [Path(q) for q in sorted(glob.glob(spec)) if Path(q).suffix.lower() in IMAGE_SUFFIXES]
        if not paths:
            raise SourceError(f"no images match {spec!r}")
        return ImageFiles(paths, fps)
    if not p.exists():
        raise SourceError(f"source {spec!r} does not exist: give a video file, an image folder or glob, "
                          "or a camera (0, /dev/video0)")
    if p.suffix.lower() in IMAGE_SUFFIXES:
        return ImageFiles([p], fps)
    if not os.access(p, os.R_OK):
        raise SourceError(f"can't read {p}: permission denied")
    return VideoFile(p)
