"""MCAP files that open in Foxglove with no layout work: Foxglove's published protobuf schemas
(``foxglove-schemas-protobuf``) through the ``mcap`` writer.

``nestedtag detect --mcap`` writes per frame the image (``foxglove.CompressedImage``, JPEG),
the camera (``foxglove.CameraCalibration``), the layers found (``foxglove.ImageAnnotations``),
and the pad's pose as ``foxglove.FrameTransform`` (camera -> pad), ``foxglove.PoseInFrame`` and
``foxglove.Odometry`` (the pose with its 6x6 covariance); ``nestedtag land --sim --mcap`` the
simulated flight: transforms world -> uav and world -> pad, the set-points and the state
machine (JSON channels), and each transition as a ``foxglove.Log``. A run's summary is the
``nestedtag.summary`` metadata record and one message on ``/summary``.

The file is written atomically: it appears when the run ends, also on Ctrl-C with every
finished frame in it.
"""

from __future__ import annotations

import json
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from nestedtag.io import atomic_path

__all__ = ["FoxgloveWriter", "quaternion_from_rotation"]


def quaternion_from_rotation(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method, stable at every angle)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (R[j, i] + R[i, j]) / s
        v[k] = (R[k, i] + R[i, k]) / s
        q = (*v, (R[k, j] - R[j, k]) / s)
    n = float(np.linalg.norm(q))
    return tuple(float(c) / n for c in q)


def _stamp(msg_field, t: float) -> None:
    ns = int(round(t * 1e9))
    msg_field.seconds, msg_field.nanos = ns // 1_000_000_000, ns % 1_000_000_000


class FoxgloveWriter:
    """``with FoxgloveWriter("out.mcap") as fw: fw.image("/camera/image", t, frame)``; times in s."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._stack = ExitStack()
        self._writer = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> FoxgloveWriter:
        from mcap.writer import Writer

        tmp = self._stack.enter_context(atomic_path(self.path, suffix=".mcap", keep_partial=True))
        f = self._stack.enter_context(open(tmp, "wb"))
        self._writer = Writer(f)
        self._writer.start(profile="", library="nestedtag")
        return self

    def __exit__(self, *exc) -> None:
        try:
            self._writer.finish()
        finally:
            self._stack.close()

    # -- channels

    def _proto_channel(self, topic: str, cls) -> int:
        from mcap_protobuf.schema import build_file_descriptor_set

        if topic not in self._channels:
            name = cls.DESCRIPTOR.full_name
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(
                    name, "protobuf", build_file_descriptor_set(cls).SerializeToString())
            self._channels[topic] = self._writer.register_channel(topic, "protobuf", self._schemas[name])
        return self._channels[topic]

    def _json_channel(self, topic: str, schema_name: str, schema: dict) -> int:
        if topic not in self._channels:
            if schema_name not in self._schemas:
                self._schemas[schema_name] = self._writer.register_schema(schema_name, "jsonschema",
                                                                          json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", self._schemas[schema_name])
        return self._channels[topic]

    def _write(self, topic: str, channel: int, t: float, data: bytes) -> None:
        ns = int(round(t * 1e9))
        seq = self._seq.get(topic, 0)
        self._writer.add_message(channel, log_time=ns, data=data, publish_time=ns, sequence=seq)
        self._seq[topic] = seq + 1
        self.counts[topic] = self.counts.get(topic, 0) + 1

    # -- messages

    def image(self, topic: str, t: float, frame: np.ndarray, frame_id: str = "camera", quality: int = 85) -> None:
        import cv2
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
        msg = CompressedImage(frame_id=frame_id, format="jpeg", data=buf.tobytes())
        _stamp(msg.timestamp, t)
        self._write(topic, self._proto_channel(topic, CompressedImage), t, msg.SerializeToString())

    def camera(self, topic: str, t: float, camera, frame_id: str = "camera") -> None:
        from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

        model = "kannala_brandt" if camera.distortion_model == "equidistant" else camera.distortion_model
        P = np.hstack([camera.K, np.zeros((3, 1))])
        msg = CameraCalibration(frame_id=frame_id, width=camera.width, height=camera.height, distortion_model=model,
                                D=camera.dist.tolist(), K=camera.K.reshape(-1).tolist(),
                                R=np.eye(3).reshape(-1).tolist(), P=P.reshape(-1).tolist())
        _stamp(msg.timestamp, t)
        self._write(topic, self._proto_channel(topic, CameraCalibration), t, msg.SerializeToString())

    def annotations(self, topic: str, t: float, polygons: list[tuple[np.ndarray, tuple, str]]) -> None:
        """polygons: [(corners (N, 2) px, (r, g, b) in 0..1, label)] as closed outlines with a text."""
        from foxglove_schemas_protobuf.Color_pb2 import Color
        from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
        from foxglove_schemas_protobuf.Point2_pb2 import Point2
        from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

        msg = ImageAnnotations()
        _stamp_t = t
        for corners, rgb, label in polygons:
            p = msg.points.add(type=PointsAnnotation.LINE_LOOP, outline_color=Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1),
                               thickness=2.0)
            _stamp(p.timestamp, _stamp_t)
            for x, y in np.asarray(corners, float):
                p.points.append(Point2(x=float(x), y=float(y)))
            x0, y0 = np.asarray(corners, float).min(axis=0)
            txt = msg.texts.add(position=Point2(x=float(x0), y=float(y0) - 6), text=label, font_size=14,
                                text_color=Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1),
                                background_color=Color(r=0, g=0, b=0, a=0.5))
            _stamp(txt.timestamp, _stamp_t)
        self._write(topic, self._proto_channel(topic, ImageAnnotations), t, msg.SerializeToString())

    def frame_transform(self, topic: str, t: float, parent: str, child: str, translation, R) -> None:
        """The child frame's pose in the parent: x_parent = R x_child + translation."""
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

        msg = FrameTransform(parent_frame_id=parent, child_frame_id=child)
        _stamp(msg.timestamp, t)
        msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in translation)
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = quaternion_from_rotation(R)
        self._write(topic, self._proto_channel(topic, FrameTransform), t, msg.SerializeToString())

    def pose(self, topic: str, t: float, frame_id: str, translation, R, covariance: np.ndarray | None = None,
             child: str = "pad") -> None:
        """A pose as ``foxglove.PoseInFrame`` on ``topic`` and, with a covariance (6x6 over
        x, y, z, rx, ry, rz), as ``foxglove.Odometry`` on ``topic + "_covariance"``."""
        from foxglove_schemas_protobuf.Odometry_pb2 import Odometry
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

        q = quaternion_from_rotation(R)
        msg = PoseInFrame(frame_id=frame_id)
        _stamp(msg.timestamp, t)
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in translation)
        msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = q
        self._write(topic, self._proto_channel(topic, PoseInFrame), t, msg.SerializeToString())
        if covariance is not None:
            odo = Odometry(frame_id=frame_id, body_frame_id=child)
            _stamp(odo.timestamp, t)
            odo.pose.CopyFrom(msg.pose)
            odo.pose_covariance.extend(np.asarray(covariance, float).reshape(-1).tolist())
            topic_c = topic + "_covariance"
            self._write(topic_c, self._proto_channel(topic_c, Odometry), t, odo.SerializeToString())

    def log(self, topic: str, t: float, text: str, name: str = "nestedtag", level: int = 2) -> None:
        from foxglove_schemas_protobuf.Log_pb2 import Log

        msg = Log(level=level, message=text, name=name)
        _stamp(msg.timestamp, t)
        self._write(topic, self._proto_channel(topic, Log), t, msg.SerializeToString())

    def json(self, topic: str, t: float, obj: dict, schema_name: str, schema: dict | None = None) -> None:
        channel = self._json_channel(topic, schema_name, schema or {"type": "object"})
        self._write(topic, channel, t, json.dumps(obj).encode())

    def metadata(self, name: str, data: dict) -> None:
        self._writer.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in data.items()})
