"""Flight recordings as frame sources: ROS 1 bags, ROS 2 bags (sqlite3 or MCAP storage) and MCAP
files, read with ``rosbags`` (pure Python: no ROS install).

- images: ``sensor_msgs/Image`` (mono8, bgr8, rgb8, bgra8, rgba8, bayer_*8) and
  ``sensor_msgs/CompressedImage`` (JPEG, PNG); depth-like encodings (16UC1, 32FC1, mono16, ...)
  are refused with the reason;
- times: each message's ``header.stamp`` (the capture time the driver gave it; the bag's
  receive time only where the stamp is zero);
- the camera: the bag's ``camera_info`` (``--camera-info-topic``, else the one beside the
  image topic, ``/cam/image_raw`` -> ``/cam/camera_info``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nestedtag.errors import SourceError
from nestedtag.framesource import FrameSource

__all__ = ["is_bag", "list_topics", "BagSource", "IMAGE_TYPES", "format_topics"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
BAG_SUFFIXES = (".bag", ".mcap", ".db3")
_BAYER = {"bayer_rggb8": "COLOR_BayerBG2BGR", "bayer_bggr8": "COLOR_BayerRG2BGR",  # cv_bridge's mapping:
          "bayer_gbrg8": "COLOR_BayerGR2BGR", "bayer_grbg8": "COLOR_BayerGB2BGR"}  # OpenCV names row 2


def is_bag(spec: str) -> bool:
    p = Path(spec)
    return p.suffix.lower() in BAG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").is_file())


def _reader(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not path.exists():
        raise SourceError(f"bag {path} does not exist")
    try:
        return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    except Exception as exc:  # rosbags raises its own errors for files it can't read
        raise SourceError(f"can't read {path} as a ROS 1 bag, ROS 2 bag or MCAP file: {exc}") from None


def list_topics(path: str | Path) -> list[tuple[str, str, int]]:
    """(topic, message type, count) of every topic in the bag."""
    with _open(Path(path)) as r:
        return sorted({(c.topic, c.msgtype, c.msgcount) for c in r.connections})


def format_topics(path: str | Path) -> str:
    rows = list_topics(path)
    w = max((len(t) for t, _, _ in rows), default=5)
    return "\n".join(f"{t:<{w}}  {m}  {n} messages" + ("  (image)" if m in IMAGE_TYPES else "")
                     for t, m, n in rows)


class _open:
    def __init__(self, path: Path) -> None:
        self.r = _reader(path)

    def __enter__(self):
        try:
            self.r.open()
        except Exception as exc:
            raise SourceError(f"can't read {self.r.paths[0]}: {exc}") from None
        return self.r

    def __exit__(self, *exc):
        self.r.close()


def _stamp(msg, bag_ns: int) -> float:
    h = getattr(msg, "header", None)
    if h is not None:
        s = h.stamp
        t = s.sec + s.nanosec * 1e-9 if hasattr(s, "sec") else s.secs + s.nsecs * 1e-9
        if t > 0:
            return t
    return bag_ns * 1e-9


def image_from_message(msg, msgtype: str, topic: str) -> np.ndarray:
    """A uint8 gray or BGR frame from an Image or CompressedImage message."""
    import cv2

    if msgtype.endswith("CompressedImage"):
        fmt = str(getattr(msg, "format", ""))
        if "compressedDepth" in fmt:
            raise SourceError(f"{topic} carries compressed depth images ({fmt!r}): give a camera image topic")
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SourceError(f"{topic}: a CompressedImage OpenCV can't decode (format {fmt!r})")
        return img
    enc = msg.encoding.lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(bytes(msg.data), np.uint8)
    channels = {"mono8": 1, "8uc1": 1, "bgr8": 3, "rgb8": 3, "8uc3": 3, "bgra8": 4, "rgba8": 4, "8uc4": 4}
    if enc in channels or enc in _BAYER:
        c = channels.get(enc, 1)
        if data.size < h * step or step < w * c:
            raise SourceError(f"{topic}: an Image of {w}x{h} {enc} with step {step} holds only {data.size} bytes")
        img = data[: h * step].reshape(h, step)[:, : w * c].reshape(h, w, c) if c > 1 else \
            data[: h * step].reshape(h, step)[:, :w]
        if enc in _BAYER:
            return cv2.cvtColor(np.ascontiguousarray(img), getattr(cv2, _BAYER[enc]))
        if enc == "rgb8":
            return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        if enc == "rgba8":
            return cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA)
        return np.ascontiguousarray(img)
    raise SourceError(f"{topic} has encoding {msg.encoding!r}, a depth-like or 16-bit image: give a camera topic "
                      "(mono8, bgr8, rgb8, bayer_*8) or a CompressedImage topic")


class BagSource(FrameSource):
    """Frames of one image topic; ``camera()`` is the bag's calibration for it (or None)."""

    def __init__(self, path: str | Path, topic: str | None = None, camera_info_topic: str | None = None) -> None:
        self.path = Path(path)
        self.bad_frames = 0
        with _open(self.path) as r:
            conns = list(r.connections)
        images = sorted({c.topic for c in conns if c.msgtype in IMAGE_TYPES})
        if topic is None:
            if len(images) != 1:
                raise SourceError(f"{self.path} has {len(images)} image topics ({', '.join(images) or 'none'}): "
                                  "choose one with --topic (--list-topics lists them)")
            topic = images[0]
        by_topic = {c.topic: c for c in conns}
        if topic not in by_topic:
            raise SourceError(f"{self.path} has no topic {topic!r}; image topics: {', '.join(images) or 'none'} "
                              "(--list-topics lists all)")
        if by_topic[topic].msgtype not in IMAGE_TYPES:
            raise SourceError(f"{topic} carries {by_topic[topic].msgtype}, not sensor_msgs/Image or CompressedImage")
        self.topic = topic
        self.count = sum(c.msgcount for c in conns if c.topic == topic)
        if camera_info_topic is None:  # beside the image topic, or beside the image a transport belongs to
            parts = topic.rstrip("/").split("/")  # /cam/image_raw/compressed -> /cam/camera_info
            cands = [("/".join(parts[:n]) or "") + "/camera_info" for n in range(len(parts) - 1, 0, -1)]
            camera_info_topic = next((c for c in cands if by_topic.get(c) is not None
                                      and by_topic[c].msgtype == CAMERA_INFO), None)
        elif camera_info_topic not in by_topic:
            raise SourceError(f"{self.path} has no topic {camera_info_topic!r} (--camera-info-topic)")
        self.camera_info_topic = camera_info_topic

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        with _open(self.path) as r:
            conns = [c for c in r.connections if c.topic == self.topic]
            for i, (conn, bag_ns, raw) in enumerate(r.messages(connections=conns)):
                msg = r.deserialize(raw, conn.msgtype)
                try:
                    img = image_from_message(msg, conn.msgtype, self.topic)
                except SourceError:
                    if msg.__class__.__name__.endswith("CompressedImage"):
                        self.bad_frames += 1  # one corrupt JPEG: skip it, the run goes on
                        continue
                    raise
                yield i, _stamp(msg, bag_ns), img

    def camera(self):
        """The first camera_info of the bag for this topic as a Camera, or None."""
        if self.camera_info_topic is None:
            return None
        from nestedtag.geometry.camera import Camera, CameraError

        with _open(self.path) as r:
            conns = [c for c in r.connections if c.topic == self.camera_info_topic]
            for conn, _, raw in r.messages(connections=conns):
                m = r.deserialize(raw, conn.msgtype)
                K = np.asarray(getattr(m, "k", None) if hasattr(m, "k") else m.K, float).reshape(3, 3)
                D = np.asarray(getattr(m, "d", None) if hasattr(m, "d") else m.D, float)
                model = m.distortion_model or "plumb_bob"
                if D.size == 0:
                    D = np.zeros(5)
                try:
                    return Camera(K, int(m.width), int(m.height), D, model, name=self.camera_info_topic)
                except CameraError as exc:
                    raise CameraError(f"{self.path} {self.camera_info_topic}: {exc}") from None
        return None
