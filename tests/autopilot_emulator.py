"""An autopilot emulator on loopback UDP that behaves like ArduPilot Copter or PX4 where
``nestedtag fly`` depends on it (it replaces a permissive peer that accepted anything):

- nothing but HEARTBEAT until telemetry is asked for: SET_MESSAGE_INTERVAL (both; ArduPilot
  older than 4.0 only REQUEST_DATA_STREAM, ``honours_message_interval=False``), then each
  message at the asked rate with ``time_boot_ms`` on the emulator's own boot clock;
- LANDING_TARGET frame rules: ArduPilot takes MAV_FRAME_BODY_FRD / LOCAL_FRD with
  ``distance`` > 0 and answers anything else with one STATUSTEXT "Plnd: Frame not supported";
  PX4 takes MAV_FRAME_LOCAL_NED only;
- mode gating: set-points move the vehicle only in GUIDED (ArduPilot) / OFFBOARD (PX4);
  PX4 enters OFFBOARD only while set-points stream and drops out when they stop; ArduPilot's
  GUIDED brakes after 3 s without one;
- a vehicle: a double integrator (the paper's (1)) with the commanded acceleration or a
  first-order velocity loop, attitude from the acceleration, ground at z = 0.

Faults for tests: ``send_position=False`` (heartbeats go on), ``nan_position=True``.
It runs synchronously (``step(now)``, deterministic: tests drive both ends on one clock)
or on a thread (``start()``) for whole-program tests.
"""

from __future__ import annotations

import math
import os
import threading
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m  # noqa: E402

G = 9.81
ARDUPILOT_MODES = {"STABILIZE": 0, "GUIDED": 4, "LOITER": 5, "LAND": 9}
PX4_MODES = {"POSCTL": 3 << 16, "OFFBOARD": 6 << 16, "AUTO.LOITER": (4 << 16) | (3 << 24),
             "AUTO.LAND": (4 << 16) | (6 << 24)}
STREAM_GROUPS = {m.MAV_DATA_STREAM_POSITION: (32, 33), m.MAV_DATA_STREAM_EXTRA1: (30,),
                 m.MAV_DATA_STREAM_EXTENDED_STATUS: (245,)}


def free_udp_port() -> int:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class AutopilotEmulator:
    def __init__(self, kind: str = "ardupilot", port: int | None = None, mode: str | None = None,
                 start_enu=(0.0, 0.0, 10.0), honours_message_interval: bool = True) -> None:
        assert kind in ("ardupilot", "px4")
        self.kind = kind
        self.port = port or free_udp_port()
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", source_system=1, source_component=1)
        self.mode = mode or ("GUIDED" if kind == "ardupilot" else "POSCTL")
        self.honours_message_interval = honours_message_interval
        self.q = np.array(start_enu, float)
        self.armed = True  # disarms 1 s after landing in LAND / AUTO.LAND (LAND_DISARMDELAY-like)
        self._landed_since: float | None = None
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.cmd: tuple[str, np.ndarray] | None = None
        self.t_boot: float | None = None
        self.t: float | None = None
        self.intervals: dict[int, float] = {}  # message id -> seconds; empty until asked
        self._next: dict[int, float] = {}
        self._next_hb = 0.0
        self.received: list = []
        self.sent_counts: dict[str, int] = {}
        self.statustext: list[str] = []
        self.landing_targets_accepted = 0
        self.last_setpoint_t = -1e9
        self.setpoints_obeyed = 0
        self._frame_msg_sent = False
        self.send_position = True
        self.nan_position = False
        self._thread = None
        self._stop = threading.Event()

    # -- the vehicle

    def custom_mode(self) -> int:
        return ARDUPILOT_MODES[self.mode] if self.kind == "ardupilot" else PX4_MODES[self.mode]

    @property
    def in_control(self) -> bool:
        return self.mode == ("GUIDED" if self.kind == "ardupilot" else "OFFBOARD")

    def request_mode(self, mode: str, now: float) -> bool:
        """A pilot's mode switch; PX4 refuses OFFBOARD unless set-points are streaming."""
        if self.kind == "px4" and mode == "OFFBOARD" and now - self.last_setpoint_t > 0.5:
            return False
        self.mode = mode
        return True

    def _dynamics(self, now: float, dt: float) -> None:
        if self.kind == "ardupilot" and self.mode == "GUIDED" and now - self.last_setpoint_t > 3.0:
            self.cmd = None  # GUID_TIMEOUT: brake
        if self.kind == "px4" and self.mode == "OFFBOARD" and now - self.last_setpoint_t > 1.0:
            self.mode = "AUTO.LOITER"  # COM_OF_LOSS_T: offboard lost
            self.statustext.append("Offboard lost")
        if self.in_control and self.cmd is not None:
            kind, vec = self.cmd
            if kind == "accel":
                a = vec
            elif kind == "velocity":
                a = (vec - self.v) / 0.3
            else:  # velocity tracked with its acceleration fed forward
                a = vec[3:] + (vec[:3] - self.v) / 0.3
        elif self.mode in ("LAND", "AUTO.LAND"):
            a = (np.array([0.0, 0.0, -0.5]) - self.v) / 0.5
        else:
            a = -self.v / 1.0  # hold
        n = np.linalg.norm(a)
        self.a = a * (6.0 / n) if n > 6.0 else a
        self.v = self.v + self.a * dt
        self.q = self.q + self.v * dt
        if self.q[2] <= 0:
            self.q[2], self.v[:] = 0.0, 0.0
        if self.landed() and self.mode in ("LAND", "AUTO.LAND"):
            self._landed_since = now if self._landed_since is None else self._landed_since
            if self.armed and now - self._landed_since >= 1.0:
                self.armed = False
                self.statustext.append("Disarming motors")
        else:
            self._landed_since = None

    def landed(self) -> bool:
        return self.q[2] <= 0.01

    # -- the link

    def _boot_ms(self, now: float) -> int:
        return int((now - self.t_boot) * 1000)

    def _send(self, name: str, fn, *args) -> None:
        fn(*args)
        self.sent_counts[name] = self.sent_counts.get(name, 0) + 1

    def _statustext(self, text: str) -> None:
        self.statustext.append(text)
        self._send("STATUSTEXT", self.conn.mav.statustext_send, m.MAV_SEVERITY_INFO, text.encode())

    def _handle(self, msg, now: float) -> None:
        self.received.append((now, msg))
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            if msg.command == m.MAV_CMD_SET_MESSAGE_INTERVAL and self.honours_message_interval:
                mid, us = int(msg.param1), msg.param2
                if us > 0:
                    self.intervals[mid] = us / 1e6
                    self._next.setdefault(mid, now)
                else:
                    self.intervals.pop(mid, None)
                result = m.MAV_RESULT_ACCEPTED
            elif msg.command == m.MAV_CMD_DO_SET_MODE and self.kind == "ardupilot":
                names = {v: k for k, v in ARDUPILOT_MODES.items()}
                self.mode = names.get(int(msg.param2), self.mode)
                result = m.MAV_RESULT_ACCEPTED
            elif msg.command == m.MAV_CMD_NAV_LAND and self.kind == "px4":
                self.mode = "AUTO.LAND"
                result = m.MAV_RESULT_ACCEPTED
            else:
                result = m.MAV_RESULT_UNSUPPORTED
            self._send("COMMAND_ACK", self.conn.mav.command_ack_send, msg.command, result)
        elif kind == "REQUEST_DATA_STREAM" and self.kind == "ardupilot":
            for mid in STREAM_GROUPS.get(msg.req_stream_id, ()):
                if msg.start_stop and msg.req_message_rate > 0:
                    self.intervals[mid] = 1.0 / msg.req_message_rate
                    self._next.setdefault(mid, now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.last_setpoint_t = now
            if not self.in_control or msg.coordinate_frame != m.MAV_FRAME_LOCAL_NED:
                return
            accel = np.array([msg.afy, msg.afx, -msg.afz])  # NED -> ENU
            vel = np.array([msg.vy, msg.vx, -msg.vz])
            ignore_acc = msg.type_mask & m.POSITION_TARGET_TYPEMASK_AX_IGNORE
            ignore_vel = msg.type_mask & m.POSITION_TARGET_TYPEMASK_VX_IGNORE
            if ignore_acc:
                self.cmd = ("velocity", vel)
            elif ignore_vel:
                self.cmd = ("accel", accel)
            else:
                self.cmd = ("velaccel", np.concatenate([vel, accel]))
            self.setpoints_obeyed += 1
        elif kind == "LANDING_TARGET":
            if self.kind == "ardupilot":
                if msg.position_valid and msg.frame in (m.MAV_FRAME_BODY_FRD, m.MAV_FRAME_LOCAL_FRD) \
                        and msg.distance > 0:
                    self.landing_targets_accepted += 1
                elif msg.position_valid and not self._frame_msg_sent:
                    self._frame_msg_sent = True
                    self._statustext("Plnd: Frame not supported ")
            elif msg.position_valid and msg.frame == m.MAV_FRAME_LOCAL_NED:
                self.landing_targets_accepted += 1

    def _stream(self, mid: int, now: float) -> None:
        mav, ms = self.conn.mav, self._boot_ms(now)
        n = np.array([self.q[1], self.q[0], -self.q[2]])  # ENU -> NED
        vn = np.array([self.v[1], self.v[0], -self.v[2]])
        if mid == 32:
            if not self.send_position:
                return
            x = float("nan") if self.nan_position else float(n[0])
            self._send("LOCAL_POSITION_NED", mav.local_position_ned_send, ms, x, float(n[1]), float(n[2]),
                       *map(float, vn))
        elif mid == 30:
            an = np.array([self.a[1], self.a[0], -self.a[2]])  # small-angle attitude from the acceleration
            roll, pitch = math.atan2(an[1], G), math.atan2(-an[0], G)
            self._send("ATTITUDE", mav.attitude_send, ms, roll, pitch, 0.0, 0.0, 0.0, 0.0)
        elif mid == 33:
            lat = 47.0 + n[0] / 6378137.0 * 180 / math.pi
            lon = 8.0 + n[1] / (6378137.0 * math.cos(math.radians(47.0))) * 180 / math.pi
            self._send("GLOBAL_POSITION_INT", mav.global_position_int_send, ms, int(lat * 1e7), int(lon * 1e7),
                       int(self.q[2] * 1000), int(self.q[2] * 1000), 0, 0, 0, 0)
        elif mid == 245:
            state = m.MAV_LANDED_STATE_ON_GROUND if self.landed() else m.MAV_LANDED_STATE_IN_AIR
            self._send("EXTENDED_SYS_STATE", mav.extended_sys_state_send, 0, state)

    def step(self, now: float) -> None:
        """Receive, move the vehicle to ``now``, and send what is due."""
        if self.t_boot is None:
            self.t_boot, self.t = now - 100.0, now  # booted 100 s ago: its clock is not ours
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                break
            if msg.get_type() != "BAD_DATA":
                self._handle(msg, now)
        dt = now - self.t
        if dt > 0:
            for _ in range(max(1, int(dt / 0.01))):
                self._dynamics(now, dt / max(1, int(dt / 0.01)))
        self.t = now
        if self._peer_known():
            if now >= self._next_hb:
                base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                autopilot = m.MAV_AUTOPILOT_ARDUPILOTMEGA if self.kind == "ardupilot" else m.MAV_AUTOPILOT_PX4
                self._send("HEARTBEAT", self.conn.mav.heartbeat_send, m.MAV_TYPE_QUADROTOR, autopilot, base,
                           self.custom_mode(), m.MAV_STATE_ACTIVE)
                self._next_hb = now + 1.0
            for mid, every in list(self.intervals.items()):
                if now >= self._next.get(mid, now):
                    self._stream(mid, now)
                    self._next[mid] = max(self._next.get(mid, now) + every, now - every)

    def _peer_known(self) -> bool:
        return bool(getattr(self.conn, "clients", None)) or getattr(self.conn, "last_address", None) is not None

    # -- on a thread

    def start(self) -> AutopilotEmulator:
        def loop():
            while not self._stop.is_set():
                self.step(time.monotonic())
                time.sleep(0.005)

        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.conn.close()

    def of(self, kind: str) -> list:
        return [msg for _, msg in self.received if msg.get_type() == kind]
