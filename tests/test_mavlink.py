"""The MAVLink link against a loopback peer that parses with pymavlink: ids, rates, fields, frames."""

import os
import socket

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m  # noqa: E402

from nestedtag import Camera, PadSpec  # noqa: E402
from nestedtag.flight.fly import FlightLoop, FlyConfig  # noqa: E402
from nestedtag.flight.mavlink import TYPE_MASK_ACCEL, TYPE_MASK_VELOCITY, LinkError, MavlinkLink  # noqa: E402
from nestedtag.geometry.frames import ned_from_enu  # noqa: E402
from nestedtag.guidance.presets import get_controller  # noqa: E402
from nestedtag.scene.render import render_pad  # noqa: E402


def _free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Autopilot:
    """A pretend autopilot: sends state as system 1, collects what the onboard computer sends."""

    def __init__(self, port):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
        self.got = []

    def send_state(self, q_ned, v_ned=(0, 0, 0), att=(0.0, 0.0, 0.0)):
        self.conn.mav.local_position_ned_send(0, *[float(x) for x in q_ned], *[float(x) for x in v_ned])
        self.conn.mav.attitude_send(0, *att, 0, 0, 0)
        self.conn.mav.global_position_int_send(0, int(30.0e7), int(114.0e7), 0, 0, 0, 0, 0, 0)
        self.conn.mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0, 0, m.MAV_STATE_ACTIVE)

    def drain(self):
        while True:
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                return
            self.got.append(msg)

    def of(self, kind):
        return [g for g in self.got if g.get_type() == kind]


@pytest.fixture
def pair():
    port = _free_port()
    ap = Autopilot(port)
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", timeout_s=0.5).open()
    link.send_heartbeat()  # udpin learns our address from the first packet
    ap.drain()
    yield ap, link
    link.close()
    ap.conn.close()


def _flight(link, setpoint="accel"):
    cam = Camera.default()
    return FlightLoop(link, PadSpec.nested(), cam, get_controller("tuned"), FlyConfig(setpoint=setpoint)), cam


def _frame_below(cam, spec, h, pad_offset_enu):
    # level UAV, downward camera: pad at (dx, dy) ENU from the UAV, h below
    from nestedtag.geometry.camera import R_BC_DOWNWARD
    from nestedtag.geometry.frames import rotation_enu_from_frd

    R_wb = rotation_enu_from_frd(0, 0, 0)
    R_wc = R_wb @ R_BC_DOWNWARD
    t_cp = R_wc.T @ np.array([pad_offset_enu[0], pad_offset_enu[1], -h])
    R_cp = R_wc.T  # pad frame = world axes
    return render_pad(spec, cam, R_cp, t_cp, 0.45).image


def test_setpoints_heartbeat_and_landing_target(pair):
    ap, link = pair
    flight, cam = _flight(link)
    spec = PadSpec.nested()
    uav_enu = np.array([0.0, 0.0, 5.0])
    frame = _frame_below(cam, spec, 5.0, (0.5, -0.3))
    for k in range(40):  # 2 s at 20 Hz
        now = 100.0 + k * 0.05
        ap.send_state(ned_from_enu(uav_enu))
        flight.step(now, frame if k % 2 == 0 else None, now)
        ap.drain()
    sp = ap.of("SET_POSITION_TARGET_LOCAL_NED")
    assert 38 <= len(sp) <= 40  # one per tick once the state arrived
    assert all(s.type_mask == TYPE_MASK_ACCEL and s.coordinate_frame == m.MAV_FRAME_LOCAL_NED for s in sp)
    assert len(ap.of("HEARTBEAT")) >= 2
    lt = ap.of("LANDING_TARGET")
    assert len(lt) == 20
    last = lt[-1]
    assert last.frame == m.MAV_FRAME_LOCAL_NED and last.position_valid == 1
    assert last.type == m.LANDING_TARGET_TYPE_VISION_FIDUCIAL
    # the pad is 0.5 m east, 0.3 m south, 5 m below: NED (-0.3, 0.5, 5) relative to the UAV at NED z -5
    np.testing.assert_allclose([last.x, last.y, last.z], [-0.3, 0.5, 0.0], atol=0.05)
    # the controller pulls toward the pad: east (NED y) and south (NED x negative)
    assert sp[-1].afy > 0 and sp[-1].afx < 0


def test_velocity_setpoints(pair):
    ap, link = pair
    flight, _ = _flight(link, "velocity")
    for k in range(5):
        ap.send_state(ned_from_enu([0, 0, 5.0]))
        flight.step(10.0 + 0.05 * k)
        ap.drain()
    # no pad fix and no boat GPS yet: the estimator is empty, zero command; still a valid set-point
    sp = ap.of("SET_POSITION_TARGET_LOCAL_NED")
    assert sp and all(s.type_mask == TYPE_MASK_VELOCITY for s in sp)


def test_link_loss_stops_setpoints_and_says_so(pair):
    ap, link = pair
    flight, _ = _flight(link)
    now = 0.0
    for _ in range(10):
        ap.send_state(ned_from_enu([0, 0, 5.0]))
        flight.step(now)
        now += 0.05
    ap.drain()
    before = len(ap.of("SET_POSITION_TARGET_LOCAL_NED"))
    for _ in range(30):  # the autopilot falls silent for 1.5 s
        flight.step(now)
        now += 0.05
    ap.drain()
    after = len(ap.of("SET_POSITION_TARGET_LOCAL_NED"))
    assert after - before <= 11  # only until the 0.5 s timeout
    assert any("offboard-loss failsafe takes over" in e for e in flight.events)


def test_bad_connection_string():
    with pytest.raises(LinkError, match="can't open MAVLink connection"):
        MavlinkLink("bogus:thing").open()
