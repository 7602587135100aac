"""`nestedtag fly` against an emulator that behaves like ArduPilot and like PX4 (tests/autopilot_emulator.py).

One test per defect found against a real ArduPilot SITL and in the bad-input review; each
fails on the code before the fix. Both ends are stepped on one fake clock (deterministic).
"""

import json
import logging
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest
from autopilot_emulator import AutopilotEmulator, free_udp_port

from nestedtag import Camera, PadSpec
from nestedtag.errors import ConfigError
from nestedtag.flight.autopilot import ARDUPILOT, PX4
from nestedtag.flight.clock import ClockSync, StateHistory
from nestedtag.flight.fly import FlightLoop, FlyConfig
from nestedtag.flight.mavlink import LinkError, MavlinkLink
from nestedtag.geometry.camera import R_BC_DOWNWARD, CameraError, Mount
from nestedtag.geometry.frames import pad_in_camera, rotation_enu_from_frd
from nestedtag.guidance.presets import get_controller
from nestedtag.scene.render import render_pad

DT = 0.05
T0 = 1000.0


@pytest.fixture
def cam():
    return Camera.default()


def _connect(kind="ardupilot", profile=None, dry_run=False, log_file=None, **emu_kw):
    emu = AutopilotEmulator(kind, **emu_kw)
    link = MavlinkLink(f"udpout:127.0.0.1:{emu.port}", profile, dry_run=dry_run, log_file=log_file).open()
    now = T0
    for _ in range(20):  # the autopilot learns our address from our first packet
        link.send_heartbeat()
        emu.step(now)
        link.poll(now)
        if link.target_system is not None:
            break
        now += DT
    assert link.target_system == 1
    return emu, link, now


def _flight(link, cam, boat=None, sim_camera=None, **cfg):
    return FlightLoop(link, PadSpec.nested(), cam, get_controller("tuned"), FlyConfig(**cfg), boat,
                      verifier=None, sim_camera=sim_camera)


def _run(flight, emu, now, seconds, frames=None):
    """Step both ends for ``seconds``; frames(now) -> (frame, capture t) or (None, None)."""
    for _ in range(int(round(seconds / DT))):
        now += DT
        emu.step(now)
        f, ft = frames(now) if frames else (None, None)
        flight.step(now, f, ft)
    return now


def _frame_of_pad(cam, spec, q_enu, pad_enu):
    """What a level UAV at q_enu (nose north, camera down) sees of a pad lying at pad_enu."""
    R_wb = rotation_enu_from_frd(0, 0, 0)
    R_cp, t_cp = pad_in_camera(q_enu, R_wb, R_BC_DOWNWARD, np.zeros(3), pad_enu, np.eye(3))
    return render_pad(spec, cam, R_cp, t_cp, 0.45).image


# -- the ArduPilot SITL findings


def test_telemetry_is_requested_and_its_rate_checked(cam):
    """Defect 1: ArduPilot streams nothing but HEARTBEAT until asked; fly never asked."""
    emu, link, now = _connect()
    for _ in range(10):
        now += DT
        emu.step(now)
        link.poll(now)
    assert not link.heard("LOCAL_POSITION_NED")  # the emulator is as silent as ArduPilot
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 4.0)
    assert link.rate("LOCAL_POSITION_NED", now) > 15 and link.rate("ATTITUDE", now) > 15
    assert flight.loop is not None  # guidance started on the requested state
    assert emu.of("COMMAND_LONG") and all(c.command == 511 for c in emu.of("COMMAND_LONG"))


def test_old_firmware_gets_request_data_stream(cam):
    emu, link, now = _connect(honours_message_interval=False)
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 4.0)
    assert emu.of("REQUEST_DATA_STREAM") and link.rate("LOCAL_POSITION_NED", now) > 15


def test_missing_position_after_asking_is_one_line(cam):
    emu, link, now = _connect()
    emu.send_position = False
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    with pytest.raises(LinkError, match="no LOCAL_POSITION_NED from the autopilot 3 s after asking"):
        _run(flight, emu, now, 4.0)


@pytest.mark.parametrize("kind, frame", [("ardupilot", 12), ("px4", 1)])  # BODY_FRD, LOCAL_NED
def test_landing_target_in_the_frame_the_autopilot_accepts(cam, kind, frame):
    """Defect 3: ArduPilot drops LOCAL_NED with "Plnd: Frame not supported"; PX4 wants LOCAL_NED."""
    spec = PadSpec.nested()
    # a hovering vehicle (LOITER / POSCTL: our set-points do not move it, LANDING_TARGET is still taken)
    emu, link, now = _connect(kind, mode="LOITER" if kind == "ardupilot" else "POSCTL")
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    pad = np.array([0.5, -0.3, 0.0])
    now = _run(flight, emu, now, 1.0, frames=lambda t: (_frame_of_pad(cam, spec, emu.q, pad), t))
    lt = emu.of("LANDING_TARGET")
    assert lt and {x.frame for x in lt} == {frame} and emu.landing_targets_accepted == len(lt)
    assert not any("Frame not supported" in s for s in emu.statustext)
    last = lt[-1]
    if kind == "ardupilot":  # the pad from the vehicle, body FRD: 0.3 m back (south), 0.5 m right (east), 10 m down
        np.testing.assert_allclose([last.x, last.y, last.z], [-0.3, 0.5, emu.q[2]], atol=0.05)
        assert last.distance == pytest.approx(np.linalg.norm([last.x, last.y, last.z]), rel=1e-5)
    else:  # the pad's local position, NED
        np.testing.assert_allclose([last.x, last.y, last.z], [-0.3, 0.5, 0.0], atol=0.05)


def test_the_emulator_refuses_local_ned_like_ardupilot():
    """The emulator's rule itself, with the message the old code sent."""
    emu, link, now = _connect()
    link.mav.landing_target_send(0, 0, 1, 0, 0, 5.0, 0.1, 0.1, 1.0, 2.0, 3.0, [1, 0, 0, 0], 2, 1)
    emu.step(now + DT)
    assert emu.landing_targets_accepted == 0 and emu.statustext == ["Plnd: Frame not supported "]


# -- the bad-input review


def test_position_stale_while_heartbeats_go_on_stops_setpoints(cam):
    """Defect 4: the watchdog counted any message; set-points went on from a frozen state."""
    emu, link, now = _connect()
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 2.0)
    before = len(emu.of("SET_POSITION_TARGET_LOCAL_NED"))
    assert before > 20
    emu.send_position = False  # the EKF stops publishing; heartbeats and attitude go on
    now = _run(flight, emu, now, 2.0)
    after = len(emu.of("SET_POSITION_TARGET_LOCAL_NED"))
    assert after - before <= int(0.5 / DT) + 1  # until the 0.5 s position timeout, then nothing
    assert any("set-points stopped" in e for e in flight.events)
    emu.send_position = True
    now = _run(flight, emu, now, 1.0)
    assert len(emu.of("SET_POSITION_TARGET_LOCAL_NED")) > after  # and they resume


def test_nan_telemetry_is_refused_and_never_reaches_a_setpoint(cam):
    """Defect 5: one NaN poisoned every later set-point (NaN passes the Mahalanobis gate)."""
    emu, link, now = _connect()
    flight = _flight(link, cam, boat=None)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 1.0)
    emu.nan_position = True
    now = _run(flight, emu, now, 0.3)
    emu.nan_position = False
    now = _run(flight, emu, now, 1.0)
    assert link.refused["telemetry_nonfinite"] > 0
    sp = emu.of("SET_POSITION_TARGET_LOCAL_NED")
    assert sp and all(np.isfinite([s.afx, s.afy, s.afz]).all() for s in sp)


def test_nan_in_the_estimator_is_refused():
    from nestedtag.guidance.estimator import Measurement, TargetEstimator

    est = TargetEstimator()
    assert est.add(Measurement(0.0, np.zeros(3), np.eye(3), "gps"))
    assert not est.add(Measurement(0.1, np.array([np.nan, 0, 0]), np.eye(3), "vision"))
    assert est.nonfinite == 1 and np.all(np.isfinite(est.state_at(0.2)[0]))


@pytest.mark.parametrize("mount", [dict(t_bc_m=[0, np.nan, 0]), dict(R_bc=np.full((3, 3), np.nan))])
def test_nan_mount_is_refused_at_load(mount):
    with pytest.raises(CameraError, match="mount"):
        Mount(**mount)


def test_nan_camera_file_is_refused(tmp_path):
    bad = Camera.default().to_camera_info()
    bad["mount"]["t_bc_m"] = [0.0, float("nan"), 0.0]
    import yaml

    (tmp_path / "cam.yaml").write_text(yaml.safe_dump(bad))
    with pytest.raises(CameraError, match="finite"):
        Camera.load(tmp_path / "cam.yaml")


def test_frame_from_the_future_is_refused(cam):
    """Defect 6: a pose stamped in the future kept vision "fresh" after the camera went dark."""
    spec = PadSpec.nested()
    emu, link, now = _connect()
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 1.0)
    img = _frame_of_pad(cam, spec, emu.q, np.zeros(3))
    now = _run(flight, emu, now, DT, frames=lambda t: (img, t + 5.0))
    assert flight.refused["future"] == 1 and flight.fixes == 0
    assert flight.loop.estimator.last_vision_t is None


def test_old_frames_never_count_toward_pad_locked(cam):
    """Defect 10: a 10 s old pose still counted toward "pad locked"."""
    spec = PadSpec.nested()
    emu, link, now = _connect()
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 1.0)
    img = _frame_of_pad(cam, spec, emu.q, np.zeros(3))
    now = _run(flight, emu, now, 1.0, frames=lambda t: (img, t - 10.0))
    assert flight.refused["stale"] == 20 and flight.fixes == 0 and flight.loop.procedure._streak == 0


def test_pose_is_paired_with_the_state_at_its_capture_time(cam):
    """Defect 7: paired with the latest state, a pose was 0.30 m off at 3 m/s and 100 ms latency."""
    spec = PadSpec.nested()
    emu, link, now = _connect(dry_run=True)  # dry: the emulator keeps its own velocity
    emu.cmd, emu.last_setpoint_t = ("velocity", np.array([3.0, 0.0, 0.0])), 1e12
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 2.0)
    pad = emu.q + np.array([1.0, 0.5, -emu.q[2]])
    pending = []

    def frames(t):  # the camera sees the pad at t and delivers the frame 0.1 s later
        pending.append((t, _frame_of_pad(cam, spec, emu.q.copy(), pad)))
        if pending[0][0] <= t - 0.1 + 1e-9:
            tc, img = pending.pop(0)
            return img, tc
        return None, None

    now = _run(flight, emu, now, 0.15, frames=frames)
    assert flight.fixes == 1
    fused = flight.loop.estimator._log[-1].z
    assert np.linalg.norm(fused[:2] - pad[:2]) < 0.05  # the latest state would give 0.30 m


def test_the_vehicle_attitude_reaches_the_detector(cam):
    """Each frame goes to the detector with the world's up in the camera frame at its capture
    time (it breaks planar-twin ties for far pads): hovering level with the camera down that is
    the camera's -z, and the detector's pose of the level pad has its normal there too."""
    spec = PadSpec.nested()
    emu, link, now = _connect(dry_run=True)
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 2.0)
    seen = []
    real = flight.detector.detect

    def spy(img, t=None, up_c=None):
        seen.append((up_c, real(img, t, up_c=up_c)))
        return seen[-1][1]

    flight.detector.detect = spy
    pad = emu.q + np.array([0.3, 0.2, -emu.q[2]])
    _run(flight, emu, now, 0.1, frames=lambda t: (_frame_of_pad(cam, spec, emu.q.copy(), pad), t))
    assert seen
    up, res = seen[-1]
    np.testing.assert_allclose(up, [0.0, 0.0, -1.0], atol=0.02)
    assert res.pose is not None and np.degrees(np.arccos(np.clip(res.pose.R_cp[:, 2] @ up, -1, 1))) < 2.0


def test_clock_sync_and_state_history():
    c = ClockSync()
    for k, lag in enumerate([0.03, 0.01, 0.05, 0.02]):
        c.observe(k * 0.1, 500.0 + k * 0.1 + lag)
    assert c.offset == pytest.approx(500.01)
    h = StateHistory()
    h.add_position(0.0, np.zeros(3), np.array([3.0, 0, 0]))
    h.add_position(0.1, np.array([0.3, 0, 0]), np.array([3.0, 0, 0]))
    h.add_attitude(0.0, rotation_enu_from_frd(0, 0, 0))
    h.add_attitude(0.1, rotation_enu_from_frd(0.2, 0, 0))
    s = h.at(0.05)
    np.testing.assert_allclose(s.q, [0.15, 0, 0])
    np.testing.assert_allclose(s.R_wb, rotation_enu_from_frd(0.1, 0, 0), atol=1e-12)
    assert h.at(-0.01) is None and h.at(0.3) is None  # before the history, past the extrapolation


def test_dry_run_sends_nothing_that_moves_the_vehicle(cam, tmp_path):
    """--dry-run: no set-point, no LANDING_TARGET, no landing command; every one logged as JSONL."""
    spec = PadSpec.nested()
    log_path = tmp_path / "dry.jsonl"
    with open(log_path, "w") as f:
        emu, link, now = _connect(dry_run=True, log_file=f)
        flight = _flight(link, cam)
        flight.start_telemetry(now)
        q0 = emu.q.copy()
        now = _run(flight, emu, now, 2.0, frames=lambda t: (_frame_of_pad(cam, spec, emu.q, np.zeros(3)), t))
    assert not emu.of("SET_POSITION_TARGET_LOCAL_NED") and not emu.of("LANDING_TARGET")
    np.testing.assert_allclose(emu.q, q0)
    rec = [json.loads(x) for x in log_path.read_text().splitlines()]
    kinds = Counter(r["msg"] for r in rec)
    assert kinds["SET_POSITION_TARGET_LOCAL_NED"] >= 30 and kinds["LANDING_TARGET"] >= 30
    assert not any(r["sent"] for r in rec)
    # and the log does not tell the user otherwise (it said "our set-points fly the vehicle" on a
    # dry run against ArduPilot SITL, 2026-12-24)
    assert any("GUIDED: dry run: our set-points are logged, not sent" in e for e in flight.events)
    assert not any("fly the vehicle" in e for e in flight.events)


def test_mode_gating_and_px4_offboard_needs_a_stream(cam):
    emu, link, now = _connect("px4")
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    assert not emu.request_mode("OFFBOARD", now)  # no stream yet: PX4 refuses
    now = _run(flight, emu, now, 1.0)
    assert emu.setpoints_obeyed == 0 and np.all(flight.loop.horizontal.p_hat == 0)  # POSCTL: no integration
    assert emu.request_mode("OFFBOARD", now)  # our stream makes the switch possible
    now = _run(flight, emu, now, 1.0)
    assert emu.setpoints_obeyed > 10
    assert any("waiting for OFFBOARD" in e for e in flight.events)


def test_video_file_reader_stops_before_the_capture_is_released(tmp_path, cam):
    """Defect 8: fly aborted (SIGABRT in FFmpeg) or hung at exit when a file was the camera."""
    import cv2

    video = tmp_path / "v.mp4"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30, (320, 240))
    for k in range(60):
        w.write(np.full((240, 320, 3), k * 4, np.uint8))
    w.release()
    code = f"""
import time
from nestedtag.sources import Realtime, open_source
from nestedtag.flight.fly import FrameReader
for _ in range(15):
    src = open_source({str(video)!r})
    r = FrameReader(Realtime(src))
    time.sleep(0.05)
    assert r.stop(), "reader did not stop"
    src.close()
print("ok")
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-2000:]


def test_realtime_rebases_media_time_onto_the_monotonic_clock(tmp_path):
    """Defect 2: frame times were video time (0-2 s) against a monotonic loop clock."""
    import cv2

    from nestedtag.sources import Realtime, open_source

    folder = tmp_path / "imgs"
    folder.mkdir()
    for k in range(4):
        cv2.imwrite(str(folder / f"{k}.png"), np.zeros((32, 32), np.uint8))
    with open_source(str(folder), fps=20) as src:
        for _, t, _ in Realtime(src):
            assert abs(t - time.monotonic()) < 0.02


# -- whole program


def test_fly_without_an_autopilot_is_a_bounded_one_line_error(tmp_path, capsys):
    """Defect 9: `--connect udpout:...` with no autopilot waited silently forever."""
    from nestedtag.cli import main

    PadSpec.nested().save(tmp_path / "pad.yaml")
    rc = main(["fly", "--connect", f"udpout:127.0.0.1:{free_udp_port()}", "--camera", "sim", "--boat", "sim",
               "--pad", str(tmp_path / "pad.yaml"), "--wait", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith("nestedtag fly: error: no autopilot HEARTBEAT on udpout:127.0.0.1:")


def test_file_camera_implies_a_dry_run(tmp_path):
    import cv2

    from nestedtag.flight.fly import FlightOptions, fly

    spec = PadSpec.nested()
    cam = Camera.default()
    folder = tmp_path / "frames"
    folder.mkdir()
    for k in range(10):
        cv2.imwrite(str(folder / f"{k:03d}.png"), _frame_of_pad(cam, spec, np.array([0, 0, 5.0]), np.zeros(3)))
    emu = AutopilotEmulator("ardupilot").start()
    try:
        opts = FlightOptions(connect=f"udpout:127.0.0.1:{emu.port}", camera=str(folder), wait_s=5, max_time_s=3,
                             log=str(tmp_path / "log.jsonl"))
        s = fly(opts, spec, cam, get_controller("tuned"), verifier=None)
    finally:
        emu.close()
    assert s["dry_run"] and s["poses"] > 0
    assert not emu.of("SET_POSITION_TARGET_LOCAL_NED") and not emu.of("LANDING_TARGET")
    assert s["would_send"].get("SET_POSITION_TARGET_LOCAL_NED", 0) > 0


@pytest.mark.parametrize("detect_s", [0.4, 1.3])
def test_a_slow_detector_never_holds_up_the_set_points(tmp_path, monkeypatch, detect_s):
    """A frame with nothing to decode goes through every retry: 0.2-1 s on 2 cores. The detector
    ran inside the control tick, so such frames cut the set-point stream to 1-5 Hz. It runs on
    its own thread now: the stream keeps the control rate (20 Hz), each pose is fused at its
    frame's capture time, and a pose back more than max_pose_age_s (1 s) late is refused."""
    import cv2

    from nestedtag.detect import Detector
    from nestedtag.flight.fly import FlightOptions, fly

    spec, cam = PadSpec.nested(), Camera.default()
    video = tmp_path / "pad.mp4"  # 5 s at 30 frames/s: the flight (3 s) ends before the file
    frame = cv2.cvtColor(_frame_of_pad(cam, spec, np.array([0, 0, 5.0]), np.zeros(3)), cv2.COLOR_GRAY2BGR)
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30, (cam.width, cam.height))
    for _ in range(150):
        w.write(frame)
    w.release()
    plain = Detector.detect

    def slow(self, *a, **kw):
        time.sleep(detect_s)
        return plain(self, *a, **kw)

    monkeypatch.setattr(Detector, "detect", slow)
    emu = AutopilotEmulator("ardupilot").start()
    try:
        s = fly(FlightOptions(connect=f"udpout:127.0.0.1:{emu.port}", camera=str(video), wait_s=5, max_time_s=3,
                              log=str(tmp_path / "log.jsonl")), spec, cam, get_controller("tuned"), verifier=None)
    finally:
        emu.close()
    rate = s["would_send"].get("SET_POSITION_TARGET_LOCAL_NED", 0) / 3.0
    assert rate >= 12, s  # inside the tick: 1 / detect_s at most (2.5 and 0.8 Hz)
    if detect_s < FlyConfig().max_pose_age_s:
        assert s["vision_fixes"] > 0 and "late" not in s["refused"], s
    else:
        assert s["vision_fixes"] == 0 and s["refused"]["late"] >= 1, s


@pytest.mark.slow
def test_fly_lands_in_real_time_with_the_sim_camera(cam):
    """`fly --camera sim --boat sim:paper` on the clock, against the emulator on its own thread:
    the whole program as a user runs it against SITL. With the detector inside the control tick
    (until 2026-12-24) this flight did not land in 90 s on 2 cores: set-points at 2.5 Hz, 16
    fixes, 20 m of stray. With it on its own thread: touchdown at about 15 s, within 4 cm."""
    from nestedtag.flight.fly import FlightOptions, fly

    emu = AutopilotEmulator("ardupilot").start()
    try:
        s = fly(FlightOptions(connect=f"udpout:127.0.0.1:{emu.port}", camera="sim", boat="sim:paper", wait_s=5,
                              max_time_s=60), PadSpec.nested(), cam, get_controller("tuned"))
    finally:
        emu.close()
    assert s["landed"] and s["ended_by"] == "touchdown", s
    assert s["touchdown_error_m"] < 0.2 and s["touchdown_speed_mps"] < 0.7 and s["max_stray_m"] < 5.0, s
    assert emu.mode == "LAND"


def test_fly_leaves_the_vehicle_stopped_or_climbing_when_it_ends(cam):
    """Ctrl-C in the descent against ArduPilot SITL: GUIDED followed the last set-point, 1.1 m/s
    down and 1.2 m/s sideways for about 4 s (GUID_TIMEOUT 3 s), 4.1 m lower. fly's last set-point now
    holds the vehicle, or in the descent climbs; none after touchdown or on a dry run. Wired into
    run(): --max-time ends a real-time flight with it."""
    from nestedtag.flight.fly import FlightOptions, fly
    from nestedtag.guidance.procedure import Mode

    emu = AutopilotEmulator("ardupilot").start()
    try:
        s = fly(FlightOptions(connect=f"udpout:127.0.0.1:{emu.port}", camera="sim", boat="sim:paper", wait_s=5,
                              max_time_s=2.0), PadSpec.nested(), cam, get_controller("tuned"))
        time.sleep(0.3)
    finally:
        emu.close()
    assert s["ended_by"] == "max_time" and s["transitions"] == [], s  # still tracking
    assert emu.cmd[0] == "velocity" and np.allclose(emu.cmd[1], 0.0), emu.cmd
    # Ctrl-C: the same last set-point, and the summary still comes back (the CLI prints it, exit 130)
    emu = AutopilotEmulator("ardupilot").start()
    ticks = []
    real_step = FlightLoop.step

    def step(self, *a, **k):
        ticks.append(1)
        if len(ticks) == 10:
            raise KeyboardInterrupt
        return real_step(self, *a, **k)

    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(FlightLoop, "step", step)
            s = fly(FlightOptions(connect=f"udpout:127.0.0.1:{emu.port}", camera="sim", boat="sim:paper", wait_s=5,
                                  max_time_s=10.0), PadSpec.nested(), cam, get_controller("tuned"))
        time.sleep(0.3)
    finally:
        emu.close()
    assert s["ended_by"] == "interrupted" and len(ticks) == 10, s
    assert emu.cmd[0] == "velocity" and np.allclose(emu.cmd[1], 0.0), emu.cmd

    emu, link, now = _connect()
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 1.0)
    flight.loop.procedure.mode = Mode.DESCEND
    flight._last_setpoint(now)
    now = _run(flight, emu, now, DT)
    assert emu.cmd[0] == "velocity" and np.allclose(emu.cmd[1], [0.0, 0.0, 0.5]), emu.cmd  # ENU: up
    assert any("last set-point climb 0.5 m/s" in e for e in flight.events)
    n = emu.setpoints_obeyed
    flight._touchdown = {"now": now}
    flight._last_setpoint(now)
    _run(flight, emu, now, DT)
    assert emu.setpoints_obeyed == n + 1  # the tick's own set-point only: nothing after a touchdown


def test_fly_ends_when_the_vehicle_disarms(cam):
    """The pilot (or a failsafe) lands the vehicle in LAND: once it disarms, fly stops. Before,
    it streamed set-points to the disarmed vehicle until --max-time (ArduPilot SITL, 2026-12-24:
    75 s of them after ArduPilot's own precision landing put the copter down beside the boat)."""
    emu, link, now = _connect()
    flight = _flight(link, cam)
    flight.start_telemetry(now)
    now = _run(flight, emu, now, 1.0)
    assert not flight.finished and flight.loop is not None
    assert emu.request_mode("LAND", now)
    for _ in range(int(40 / DT)):
        now = _run(flight, emu, now, DT)
        if flight.finished:
            break
    s = flight.summary()
    assert flight.finished and s["ended_by"] == "disarmed" and not s["landed"], s
    assert not emu.armed and emu.q[2] == 0.0
    assert any("disarmed before our touchdown" in e for e in flight.events)


@pytest.mark.parametrize("deck_alt, refused", [(0.0, True), (0.35, True), (0.4, False)])
def test_a_heaving_sim_deck_must_clear_the_ground(deck_alt, refused):
    """sim:rough heaves 0.3 m: at --deck-alt 0 its troughs lie under the ground of the autopilot's
    simulator, which the vehicle hits first (ArduPilot SITL, 2026-12-24: 1.8 m off the pad). Refused
    before anything connects; 0.1 m of clearance (0.4 m) is let through to the link."""
    from nestedtag.flight.fly import FlightOptions, fly

    opts = FlightOptions(connect="udpout:127.0.0.1:9", camera="sim", boat="sim:rough", deck_alt_m=deck_alt, wait_s=0.2)
    if refused:
        with pytest.raises(ConfigError, match=r"sim:rough heaves its deck \+-0.3 m .* --deck-alt 0.4 or more"):
            fly(opts, PadSpec.nested(), Camera.default(), get_controller("tuned"))
    else:
        with pytest.raises(LinkError):  # past the check: no autopilot on that port
            fly(opts, PadSpec.nested(), Camera.default(), get_controller("tuned"))


def test_sim_camera_needs_the_sim_boat(tmp_path):
    from nestedtag.flight.fly import FlightOptions, fly

    with pytest.raises(ConfigError, match="--camera sim renders the pad on the simulated boat"):
        fly(FlightOptions(connect="udpout:127.0.0.1:9", camera="sim"), PadSpec.nested(), Camera.default(),
            get_controller("tuned"))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ardupilot", "px4"])
def test_software_in_the_loop_lands_on_the_moving_boat(kind, cam, caplog):
    """--camera sim --boat sim:paper against the emulator in its control mode: the whole loop
    (reported pose -> our renderer -> detector -> guidance -> the autopilot's set-points)."""
    from nestedtag.flight.boat import open_boat
    from nestedtag.flight.sitl import SimCamera

    caplog.set_level(logging.INFO)
    spec = PadSpec.nested()
    emu, link, now = _connect(kind, mode="GUIDED" if kind == "ardupilot" else "POSCTL")
    emu.q = np.array([0.0, 0.0, 10.0])
    boat = open_boat("sim:paper")
    flight = FlightLoop(link, spec, cam, get_controller("tuned"), FlyConfig(), boat, verifier="default",
                        sim_camera=SimCamera(spec, cam, boat))
    flight.start_telemetry(now)
    for k in range(int(60 / DT)):
        if flight.finished:
            break
        now = _run(flight, emu, now, DT)
        if kind == "px4" and k == 20:
            assert emu.request_mode("OFFBOARD", now)  # the pilot switches once our stream runs
    s = flight.summary()
    assert s["landed"] and s["ended_by"] == "touchdown", s
    assert s["touchdown_error_m"] < 0.2 and s["touchdown_speed_mps"] < 0.7 and s["max_stray_m"] < 5.0
    assert not any("Frame not supported" in t for t in s["statustext"])
    assert emu.mode == ("LAND" if kind == "ardupilot" else "AUTO.LAND")  # handed to its own land detector


def test_profiles_pinned():
    assert ARDUPILOT.control_mode == "GUIDED" and ARDUPILOT.landing_target_frame == 12
    assert PX4.control_mode == "OFFBOARD" and PX4.landing_target_frame == 1
    assert ARDUPILOT.mode_name(4) == "GUIDED" and PX4.mode_name(6 << 16) == "OFFBOARD"
    assert PX4.mode_name((4 << 16) | (6 << 24)) == "AUTO.LAND"


def test_a_tcp_link_whose_autopilot_goes_away_is_a_one_line_error():
    """ArduPilot SITL killed mid-flight: pymavlink's reconnect raised ConnectionRefusedError out of
    poll, and closing the link then raised AttributeError: two tracebacks. Now a LinkError that
    says the autopilot's failsafe has the vehicle, and close() is quiet."""
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    link = MavlinkLink(f"tcp:127.0.0.1:{port}").open()
    conn, _ = srv.accept()
    conn.close()
    srv.close()  # the far end is gone, and nothing listens any more: the reconnect is refused
    with pytest.raises(LinkError, match="lost the MAVLink link to the autopilot .* own failsafe has the vehicle"):
        for _ in range(50):
            link.poll()
            time.sleep(0.02)
    link.close()


def test_bad_connection_string():
    with pytest.raises(LinkError, match="can't open MAVLink connection"):
        MavlinkLink("bogus:thing").open()
