"""Where flight data lives: ROS 1 / ROS 2 bags and MCAP in (rosbags), Foxglove MCAP out (mcap), streams.

Bags are written here with rosbags from rendered frames at known poses; detect's poses are
checked against the rendered truth, its time stamps against the messages', its MCAP against
its JSONL.
"""

import json
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from nestedtag.cli import main
from nestedtag.geometry.camera import Camera
from nestedtag.pad import PadSpec
from nestedtag.scene import look_at, render_pad

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Bag1Writer  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Bag2Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

N = 6
STAMP0 = 1_700_000_000.25


def _camera():
    # not the bundled camera: detect must take the bag's camera_info (with the default K it would be 8 % off)
    base = Camera.default().scaled_to(640, 360)
    K = base.K.copy()
    K[0, 0] *= 1.08
    K[1, 1] *= 1.08
    return Camera(K, 640, 360, np.zeros(5), name="bagcam")


def _views():
    spec, cam = PadSpec.nested(), _camera()
    out = []
    for k in range(N):
        R, t = look_at((0.2 + 0.05 * k, -0.1, 2.5 + 0.2 * k), (0, 0, 0))
        out.append((STAMP0 + 0.1 * k, R, t, render_pad(spec, cam, R, t, 0.4).image))
    return out


def _messages(ts, views, ros1: bool):
    import cv2

    T = ts.types
    cam = _camera()

    def header(t):
        kw = {"stamp": T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t % 1) * 1e9))),
              "frame_id": "cam"}
        if ros1:
            kw["seq"] = 0
        return T["std_msgs/msg/Header"](**kw)

    info_kw = dict(height=cam.height, width=cam.width, distortion_model="plumb_bob")
    mats = dict(d=cam.dist, k=cam.K.reshape(-1), r=np.eye(3).reshape(-1),
                p=np.hstack([cam.K, np.zeros((3, 1))]).reshape(-1))
    Info = T["sensor_msgs/msg/CameraInfo"]
    fields = Info.__dataclass_fields__
    for name, v in mats.items():
        info_kw[name.upper() if name.upper() in fields else name] = np.asarray(v, float)
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    for t, _, _, img in views:
        bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        yield "/cam/image_raw", "sensor_msgs/msg/Image", t, T["sensor_msgs/msg/Image"](
            header=header(t), height=img.shape[0], width=img.shape[1], encoding="bgr8", is_bigendian=0,
            step=img.shape[1] * 3, data=bgr.reshape(-1))
        ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        yield "/cam/image_raw/compressed", "sensor_msgs/msg/CompressedImage", t, \
            T["sensor_msgs/msg/CompressedImage"](header=header(t), format="jpeg", data=jpg.reshape(-1))
        yield "/cam/camera_info", "sensor_msgs/msg/CameraInfo", t, Info(
            header=header(t), binning_x=0, binning_y=0, roi=roi, **info_kw)
        depth = np.zeros((4, 4), np.uint16)
        yield "/depth/image_raw", "sensor_msgs/msg/Image", t, T["sensor_msgs/msg/Image"](
            header=header(t), height=4, width=4, encoding="16UC1", is_bigendian=0, step=8,
            data=depth.view(np.uint8).reshape(-1))


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    views = _views()
    ts1, ts2 = get_typestore(Stores.ROS1_NOETIC), get_typestore(Stores.ROS2_HUMBLE)
    with Bag1Writer(d / "flight.bag") as w:
        conns = {}
        for topic, kind, t, msg in _messages(ts1, views, ros1=True):
            c = conns.get(topic) or conns.setdefault(topic, w.add_connection(topic, kind, typestore=ts1))
            w.write(c, int(t * 1e9), ts1.serialize_ros1(msg, kind))
    for storage in (StoragePlugin.SQLITE3, StoragePlugin.MCAP):
        with Bag2Writer(d / f"ros2_{storage.name.lower()}", version=8, storage_plugin=storage) as w:
            conns = {}
            for topic, kind, t, msg in _messages(ts2, views, ros1=False):
                c = conns.get(topic) or conns.setdefault(topic, w.add_connection(topic, kind, typestore=ts2))
                w.write(c, int(t * 1e9), ts2.serialize_cdr(msg, kind))
    PadSpec.nested().save(d / "pad.yaml")
    return d, views


@pytest.mark.parametrize("bag, topic", [("flight.bag", "/cam/image_raw"),
                                        ("ros2_sqlite3", "/cam/image_raw"),
                                        ("ros2_mcap", "/cam/image_raw/compressed"),
                                        ("ros2_mcap/ros2_mcap.mcap", "/cam/image_raw")])
def test_detect_reads_bags_with_their_camera_and_stamps(bags, tmp_path, capsys, bag, topic):
    d, views = bags
    out = tmp_path / "det.jsonl"
    rc = main(["detect", str(d / bag), "--topic", topic, "--pad", str(d / "pad.yaml"), "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    recs = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(recs) == N
    for rec, (t, _, t_cp, _) in zip(recs, views):
        assert rec["t"] == pytest.approx(t, abs=1e-6)  # the header stamps, not the bag's receive times
        est = np.asarray(rec["pose"]["t_cp"])
        assert np.linalg.norm(est - t_cp) / np.linalg.norm(t_cp) < 0.01  # the bag's camera_info was used


def test_list_topics_and_refusals(bags, capsys):
    d, _ = bags
    assert main(["detect", str(d / "flight.bag"), "--pad", str(d / "pad.yaml"), "--list-topics"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines()}
    assert rows["/cam/image_raw"] == ["sensor_msgs/msg/Image", "6", "messages", "(image)"]
    assert rows["/cam/camera_info"][0] == "sensor_msgs/msg/CameraInfo" and len(rows) == 4
    assert main(["detect", str(d / "flight.bag"), "--pad", str(d / "pad.yaml"), "--quiet"]) == 2
    assert "has 3 image topics" in capsys.readouterr().err  # ambiguous: --topic needed
    assert main(["detect", str(d / "flight.bag"), "--topic", "/depth/image_raw", "--pad", str(d / "pad.yaml"),
                 "--quiet"]) == 2
    assert "encoding '16UC1', a depth-like or 16-bit image" in capsys.readouterr().err
    assert main(["detect", str(d / "flight.bag"), "--topic", "/nope", "--pad", str(d / "pad.yaml")]) == 2
    assert "has no topic '/nope'" in capsys.readouterr().err


def test_bayer_images_are_demosaiced():
    import cv2

    from nestedtag.bags import image_from_message

    class Msg:
        encoding, height, width, step = "bayer_rggb8", 4, 4, 4
        data = np.array([[200, 10] * 2, [10, 10] * 2] * 2, np.uint8).reshape(-1)  # red at even/even

    bgr = image_from_message(Msg, "sensor_msgs/msg/Image", "/t")
    assert bgr.shape == (4, 4, 3) and bgr[..., 2].mean() > bgr[..., 0].mean()  # red wins
    assert cv2.COLOR_BayerBG2BGR is not None


def _read_mcap(path):
    from mcap.reader import make_reader

    counts, schemas, msgs = {}, {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            msgs.setdefault(channel.topic, []).append(message.data)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return counts, schemas, msgs, meta


def test_detect_mcap_matches_its_jsonl(bags, tmp_path):
    from foxglove_schemas_protobuf.Odometry_pb2 import Odometry
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    d, _ = bags
    jl, mc = tmp_path / "d.jsonl", tmp_path / "d.mcap"
    assert main(["detect", str(d / "flight.bag"), "--topic", "/cam/image_raw", "--pad", str(d / "pad.yaml"),
                 "--out", str(jl), "--mcap", str(mc), "--quiet"]) == 0
    recs = [json.loads(x) for x in jl.read_text().splitlines()]
    counts, schemas, msgs, meta = _read_mcap(mc)
    for topic, schema in (("/camera/image", "foxglove.CompressedImage"), ("/camera/calibration",
                          "foxglove.CameraCalibration"), ("/pad/annotations", "foxglove.ImageAnnotations")):
        assert counts[topic] == N and schemas[topic] == (schema, "protobuf", "protobuf")
    poses = [r["pose"] for r in recs if r["pose"]]
    assert counts["/pad/pose"] == counts["/tf"] == counts["/pad/pose_covariance"] == len(poses) == N
    assert schemas["/tf"][0] == "foxglove.FrameTransform" and schemas["/pad/pose"][0] == "foxglove.PoseInFrame"
    assert schemas["/detections"][1:] == ("jsonschema", "json") and counts["/detections"] == N
    for raw, rec in zip(msgs["/pad/pose"], poses):
        p = PoseInFrame.FromString(raw)
        np.testing.assert_allclose([p.pose.position.x, p.pose.position.y, p.pose.position.z], rec["t_cp"], atol=1e-5)
    odo = Odometry.FromString(msgs["/pad/pose_covariance"][0])
    cov = np.asarray(odo.pose_covariance).reshape(6, 6)
    np.testing.assert_allclose(cov[:3, :3], np.asarray(poses[0]["cov"])[3:, 3:])  # translation block first
    assert json.loads(meta["nestedtag.summary"]["frames"]) == N


def test_land_cli_json_and_mcap(tmp_path, capsys):
    """One simulated landing through the CLI (the calm scenario, the paper's gains): the JSON
    summary, and the flight as an MCAP (one run serves both: a landing costs about 40 s)."""
    mc = tmp_path / "land.mcap"
    assert main(["land", "--sim", "--scenario", "calm", "--controller", "paper", "--json", "--mcap", str(mc)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["landed"] and s["scenario"] == "calm" and s["controller"] == "paper"
    assert s["touchdown_error_m"] < 0.1 and s["touchdown_speed_mps"] < 0.7 and s["vision_frames"] > 50
    counts, schemas, _, meta = _read_mcap(mc)
    ticks = json.loads(meta["nestedtag.summary"]["ticks"])
    assert counts["/guidance"] == ticks and counts["/tf"] == 2 * ticks
    assert schemas["/tf"][0] == "foxglove.FrameTransform" and schemas["/transitions"][0] == "foxglove.Log"
    assert counts["/transitions"] == 2  # TRACK -> DESCEND -> TOUCHDOWN


# -- network streams (FFmpeg on loopback)

FFMPEG = shutil.which("ffmpeg")


def _video(path: Path, n=150):
    import cv2

    spec, cam = PadSpec.nested(), Camera.default().scaled_to(640, 360)
    R, t = look_at((0.2, 0.1, 2.5), (0, 0, 0))
    img = cv2.cvtColor(render_pad(spec, cam, R, t, 0.4).image, cv2.COLOR_GRAY2BGR)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (640, 360))
    for _ in range(n):
        w.write(img)
    w.release()


def _serve(video: Path, url: str, fmt: str):
    return subprocess.Popen([FFMPEG, "-loglevel", "error", "-re", "-stream_loop", "-1", "-i", str(video), "-an",
                             "-c:v", "mpeg2video", "-q:v", "3", "-f", fmt, url],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _free_port():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.slow
@pytest.mark.skipif(FFMPEG is None, reason="Debian's ffmpeg is not installed (make install brings it)")
def test_udp_stream_drops_frames_and_reconnects(tmp_path):
    from nestedtag.sources import open_source

    video = tmp_path / "v.mp4"
    _video(video)
    url = f"udp://127.0.0.1:{_free_port()}"
    server = _serve(video, url, "mpegts")
    try:
        src = open_source(url)
        frames, poses = 0, 0
        from nestedtag import Detector

        det = Detector(PadSpec.nested(), Camera.default(), verifier=None)
        t0 = time.monotonic()
        restarted = False
        for _, t, frame in src:
            frames += 1
            poses += det.detect(frame).pose is not None
            if frames != 11:  # (the frame waiting while the sender was down is as old as the outage)
                assert abs(time.monotonic() - t) < 1.0  # fresh frames, not a queue
            time.sleep(0.1)  # a slow consumer: 10 Hz against a 30 Hz stream
            if frames == 10 and not restarted:
                server.terminate()
                server.wait()
                time.sleep(1.0)
                server = _serve(video, url, "mpegts")  # the sender restarts
                restarted = True
            if frames >= 25 or time.monotonic() - t0 > 40:
                break
        src.close()
    finally:
        server.terminate()
        server.wait()
    assert frames >= 25 and poses >= 20
    assert src.dropped > 20  # frames were dropped, not queued
    assert src.reconnects >= 1 or restarted  # the UDP reader resumes on the new sender


@pytest.mark.slow
@pytest.mark.skipif(FFMPEG is None, reason="Debian's ffmpeg is not installed (make install brings it)")
def test_rtsp_listen_receives_a_pushed_stream(tmp_path):
    from nestedtag.sources import open_source

    video = tmp_path / "v.mp4"
    _video(video, 90)
    url = f"rtsp://127.0.0.1:{_free_port()}/live"
    holder = {}

    import threading

    def open_it():
        holder["src"] = open_source(url, listen=True)

    th = threading.Thread(target=open_it)
    th.start()
    time.sleep(1.0)
    sender = _serve(video, url, "rtsp")
    try:
        th.join(20)
        src = holder["src"]
        got = 0
        for _, t, frame in src:
            got += 1
            if got >= 10:
                break
        src.close()
    finally:
        sender.terminate()
        sender.wait()
    assert got >= 10 and frame.shape[:2] == (360, 640)


def test_import_and_fly_dry_run_from_a_bag(bags, tmp_path):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from autopilot_emulator import AutopilotEmulator

    from nestedtag.datasets.real import import_footage
    from nestedtag.flight.fly import FlightOptions, fly
    from nestedtag.guidance.presets import get_controller

    d, _ = bags
    r = import_footage(str(d / "ros2_sqlite3"), PadSpec.nested(), None, tmp_path / "ds", progress=False,
                       topic="/cam/image_raw")
    assert r["labelled"] == N
    lab = json.loads((tmp_path / "ds/labels/000000.json").read_text())
    np.testing.assert_allclose(lab["camera"]["K"], _camera().K)  # the bag's camera_info
    emu = AutopilotEmulator("ardupilot").start()
    try:
        s = fly(FlightOptions(connect=f"udpout:127.0.0.1:{emu.port}", camera=str(d / "flight.bag"),
                              topic="/cam/image_raw", wait_s=5, max_time_s=3, log=str(tmp_path / "l.jsonl")),
                PadSpec.nested(), _camera(), get_controller("autopilot"), verifier=None)
    finally:
        emu.close()
    assert s["dry_run"] and s["frames"] >= 1 and not emu.of("SET_POSITION_TARGET_LOCAL_NED")
