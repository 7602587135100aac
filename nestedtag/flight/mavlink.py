"""The autopilot link over MAVLink (pymavlink): vehicle state in, set-points and LANDING_TARGET out.

Frames: MAVLink's local frame is NED; the guidance works in ENU. Every conversion goes
through :mod:`nestedtag.geometry.frames`, here, at the link. Times: every state sample is
put on this process's monotonic clock from the autopilot's ``time_boot_ms``
(:class:`~nestedtag.flight.clock.ClockSync`) and kept in a short history, so a frame is
paired with the state at its capture time.

What the link guards (each refusal is counted in ``refused`` and logged once):
- telemetry with NaN or inf fields is dropped (``telemetry_nonfinite``);
- staleness is per message: :meth:`age` of LOCAL_POSITION_NED and of ATTITUDE, not of
  "anything heard" (heartbeats go on when a position estimate stops);
- nothing is sent while ``dry_run``: the would-be message is logged instead.

Sent: HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER), SET_MESSAGE_INTERVAL (and for ArduPilot the
legacy REQUEST_DATA_STREAM) for the telemetry the flight needs,
SET_POSITION_TARGET_LOCAL_NED (acceleration or velocity), LANDING_TARGET in the frame the
autopilot's profile accepts (:mod:`nestedtag.flight.autopilot`), and the landing command.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # LANDING_TARGET's position fields are MAVLink 2 extensions

from nestedtag.errors import NestedtagError  # noqa: E402
from nestedtag.geometry.frames import enu_from_ned, ned_from_enu, rotation_enu_from_frd  # noqa: E402

from .autopilot import AutopilotProfile, profile_from_heartbeat  # noqa: E402
from .clock import ClockSync, StateHistory  # noqa: E402

__all__ = ["MavlinkLink", "LinkError", "TelemetryRequest", "TELEMETRY", "TYPE_MASK_ACCEL", "TYPE_MASK_VELOCITY",
           "TYPE_MASK_VELACCEL"]

log = logging.getLogger("nestedtag.fly")


class LinkError(NestedtagError, ConnectionError):
    """The MAVLink connection can't be opened, or the autopilot does not answer."""


def _masks():
    from pymavlink.dialects.v20 import common as m

    ignore_pos = (m.POSITION_TARGET_TYPEMASK_X_IGNORE | m.POSITION_TARGET_TYPEMASK_Y_IGNORE
                  | m.POSITION_TARGET_TYPEMASK_Z_IGNORE)
    ignore_vel = (m.POSITION_TARGET_TYPEMASK_VX_IGNORE | m.POSITION_TARGET_TYPEMASK_VY_IGNORE
                  | m.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    ignore_acc = (m.POSITION_TARGET_TYPEMASK_AX_IGNORE | m.POSITION_TARGET_TYPEMASK_AY_IGNORE
                  | m.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
    ignore_yaw = m.POSITION_TARGET_TYPEMASK_YAW_IGNORE | m.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    return ignore_pos | ignore_vel | ignore_yaw, ignore_pos | ignore_acc | ignore_yaw, ignore_pos | ignore_yaw


TYPE_MASK_ACCEL, TYPE_MASK_VELOCITY, TYPE_MASK_VELACCEL = _masks()


@dataclass(frozen=True)
class TelemetryRequest:
    message: str
    msg_id: int
    rate_hz: float
    required: bool  # the flight can't go on without it
    data_stream: int  # the legacy REQUEST_DATA_STREAM group that carries it (ArduPilot)


# what the flight needs from the autopilot (ids and stream groups from common.xml)
TELEMETRY = (
    TelemetryRequest("LOCAL_POSITION_NED", 32, 25.0, True, 6),  # MAV_DATA_STREAM_POSITION
    TelemetryRequest("ATTITUDE", 30, 25.0, True, 10),  # MAV_DATA_STREAM_EXTRA1
    TelemetryRequest("GLOBAL_POSITION_INT", 33, 5.0, False, 6),  # the boat's lat/lon -> local
    TelemetryRequest("EXTENDED_SYS_STATE", 245, 2.0, False, 2),  # landed state; EXTENDED_STATUS
)

_FIELDS = {"LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"), "ATTITUDE": ("roll", "pitch", "yaw"),
           "GLOBAL_POSITION_INT": ("lat", "lon", "alt")}


@dataclass
class LinkState:
    """The autopilot as last heard. Times: this process's monotonic clock."""

    custom_mode: int | None = None
    armed: bool = False
    landed_state: int | None = None  # MAV_LANDED_STATE (1: on ground, 2: in air, 4: landing)
    lat_deg: float | None = None
    lon_deg: float | None = None
    global_local_enu: np.ndarray | None = None  # local ENU position when the global fix came
    statustext: list = field(default_factory=list)  # (t, severity, text), the autopilot's own words


class MavlinkLink:
    """One MAVLink connection to the autopilot.

    >>> with MavlinkLink("tcp:127.0.0.1:5760") as link:    # doctest: +SKIP
    ...     link.wait_for_autopilot(10.0)
    ...     link.request_telemetry()
    """

    def __init__(self, connect: str, profile: AutopilotProfile | None = None, source_system: int = 1,
                 source_component: int = 191, dry_run: bool = False, log_file=None,
                 refused: Counter | None = None) -> None:
        """profile: None decides from the first HEARTBEAT (``--autopilot auto``). log_file: a
        text stream for one JSON line per message sent (or, dry, that would have been sent)."""
        self.connect = connect
        self.profile = profile
        self.source_system, self.source_component = source_system, source_component
        self.broken = False  # set when the link broke in flight (lost)
        self.target_system: int | None = None
        self.target_component: int = 1
        self.dry_run = dry_run
        self.log_file = log_file
        self.refused = refused if refused is not None else Counter()
        self.state = LinkState()
        self.history = StateHistory()
        self.clock = ClockSync()
        self.sent: Counter = Counter()
        self.would_send: Counter = Counter()
        self._arrivals: dict[str, deque] = {}
        self._last_remote: dict[str, float] = {}
        self._warned: set[str] = set()
        self._conn = None

    # -- connection

    def open(self) -> MavlinkLink:
        from pymavlink import mavutil

        try:
            self._conn = mavutil.mavlink_connection(self.connect, source_system=self.source_system,
                                                    source_component=self.source_component, autoreconnect=True)
        except Exception as exc:  # pymavlink raises bare exceptions for bad strings and ports
            raise LinkError(f"can't open MAVLink connection {self.connect!r}: {exc}; use e.g. "
                            "udpout:127.0.0.1:14550, udpin:0.0.0.0:14550, tcp:127.0.0.1:5760 or /dev/ttyACM0") from None
        return self

    def close(self) -> None:
        if self._conn is not None:
            conn, self._conn = self._conn, None
            try:
                conn.close()
            except Exception:  # noqa: BLE001 - a link that already broke (pymavlink leaves no socket)
                pass

    def lost(self, exc: BaseException) -> LinkError:
        """The error for a link that broke in flight (the autopilot's end closed, a cable pulled)."""
        self.broken = True
        return LinkError(f"lost the MAVLink link to the autopilot ({self.connect}: {exc}); no set-point goes out "
                         "now, so the autopilot's own failsafe has the vehicle (ArduPilot GUIDED brakes after 3 s, "
                         "PX4 leaves OFFBOARD)")

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    @property
    def mav(self):
        return self._conn.mav

    def wait_for_autopilot(self, timeout_s: float) -> None:
        """Block until an autopilot's HEARTBEAT arrives (sending ours each second, so a udpout
        peer learns our address), at most ``timeout_s``; LinkError after that."""
        t0 = time.monotonic()
        last_hb = -1.0
        while self.target_system is None:
            now = time.monotonic()
            if now - t0 > timeout_s:
                raise LinkError(f"no autopilot HEARTBEAT on {self.connect} within {timeout_s:g} s: check that the "
                                "autopilot (or SITL) runs, the connection string and port, and that no other "
                                "program holds the port; --wait S waits longer")
            if now - last_hb >= 1.0:
                self.send_heartbeat()
                last_hb = now
            self.poll(now)
            time.sleep(0.02)

    def request_telemetry(self, requests=TELEMETRY) -> None:
        """Ask for each message at its rate: ArduPilot and PX4 stream nothing but HEARTBEAT until asked."""
        from pymavlink.dialects.v20 import common as m

        for r in requests:
            self.mav.command_long_send(self.target_system, self.target_component, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                       r.msg_id, 1e6 / r.rate_hz, 0, 0, 0, 0, 0)
            self.sent["SET_MESSAGE_INTERVAL"] += 1
        if self.profile is not None and self.profile.request_data_stream:
            for stream, rate in sorted({(r.data_stream, r.rate_hz) for r in requests}):
                self.mav.request_data_stream_send(self.target_system, self.target_component, stream, int(rate), 1)
                self.sent["REQUEST_DATA_STREAM"] += 1

    # -- receive

    def poll(self, now: float | None = None) -> int:
        """Read every waiting message; returns how many came from the autopilot."""
        now = time.monotonic() if now is None else now
        n = 0
        while True:
            try:
                msg = self._conn.recv_match(blocking=False)
            except OSError as exc:  # pymavlink's reconnect refused, a serial port gone
                raise self.lost(exc) from None
            if msg is None:
                return n
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            src = msg.get_srcSystem()
            if self.target_system is None:
                if kind != "HEARTBEAT" or msg.autopilot == 8 or msg.type == 6:  # INVALID autopilot, a GCS
                    continue
                self.target_system, self.target_component = src, msg.get_srcComponent()
                if self.profile is None:
                    self.profile = profile_from_heartbeat(msg.autopilot)
                log.info("autopilot: system %d component %d, %s", src, self.target_component, self.profile.name)
            if src != self.target_system or msg.get_srcComponent() != self.target_component:
                continue
            n += 1
            self._arrivals.setdefault(kind, deque(maxlen=200)).append(now)
            self._handle(kind, msg, now)

    def _handle(self, kind: str, msg, now: float) -> None:
        if kind in _FIELDS and not all(math.isfinite(getattr(msg, f)) for f in _FIELDS[kind]):
            self._refuse("telemetry_nonfinite", f"{kind} with NaN or inf fields")
            return
        if kind == "HEARTBEAT":
            self.state.custom_mode = int(msg.custom_mode)
            self.state.armed = bool(msg.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
        elif kind == "LOCAL_POSITION_NED":
            t = self._sample_time(kind, msg.time_boot_ms, now)
            self.history.add_position(t, enu_from_ned([msg.x, msg.y, msg.z]), enu_from_ned([msg.vx, msg.vy, msg.vz]))
        elif kind == "ATTITUDE":
            t = self._sample_time(kind, msg.time_boot_ms, now)
            self.history.add_attitude(t, rotation_enu_from_frd(msg.roll, msg.pitch, msg.yaw))
        elif kind == "GLOBAL_POSITION_INT":
            self.state.lat_deg, self.state.lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
            latest = self.history.latest()
            self.state.global_local_enu = None if latest is None else latest.q.copy()
        elif kind == "EXTENDED_SYS_STATE":
            self.state.landed_state = int(msg.landed_state)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.state.statustext.append((now, int(msg.severity), text.strip("\x00 ")))
            log.info("autopilot says: %s", text.strip("\x00 "))

    def _sample_time(self, kind: str, time_boot_ms: int, arrival: float) -> float:
        """A sample's time on our clock: its autopilot stamp through the clock offset; the
        arrival time when the stamp is absent (0) or does not advance."""
        remote = time_boot_ms / 1000.0
        last = self._last_remote.get(kind)
        self._last_remote[kind] = remote
        if remote <= 0 or (last is not None and remote <= last):
            return arrival
        self.clock.observe(remote, arrival)
        return self.clock.to_local(remote)

    def _refuse(self, reason: str, what: str) -> None:
        self.refused[reason] += 1
        if reason not in self._warned:
            self._warned.add(reason)
            log.warning("refused %s (counted as %r; logged once)", what, reason)

    def age(self, kind: str, now: float) -> float:
        """Seconds since ``kind`` last arrived (inf if never)."""
        a = self._arrivals.get(kind)
        return now - a[-1] if a else float("inf")

    def rate(self, kind: str, now: float, window_s: float = 2.0) -> float:
        """Arrival rate of ``kind`` over the last window_s (Hz)."""
        a = self._arrivals.get(kind, ())
        return sum(1 for t in a if t >= now - window_s) / window_s

    def heard(self, kind: str) -> bool:
        return bool(self._arrivals.get(kind))

    # -- send

    def _record(self, name: str, now: float, fields: dict) -> bool:
        """Log the message; returns whether to send it (not in a dry run)."""
        (self.would_send if self.dry_run else self.sent)[name] += 1
        if self.log_file is not None:
            self.log_file.write(json.dumps({"t": round(now, 4), "msg": name, "sent": not self.dry_run, **fields})
                                + "\n")
        return not self.dry_run

    def _time_boot_ms(self, now: float) -> int:
        return int(now * 1000) & 0xFFFFFFFF

    def send_heartbeat(self) -> None:
        from pymavlink.dialects.v20 import common as m

        self.mav.heartbeat_send(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
        self.sent["HEARTBEAT"] += 1

    def send_acceleration(self, a_enu: np.ndarray, now: float) -> None:
        """Acceleration set-point (world ENU, m/s^2) as SET_POSITION_TARGET_LOCAL_NED."""
        from pymavlink.dialects.v20 import common as m

        a = ned_from_enu(a_enu)
        if self._record("SET_POSITION_TARGET_LOCAL_NED", now, {"frame": "LOCAL_NED", "accel_ned": a.round(4).tolist()}):
            self.mav.set_position_target_local_ned_send(
                self._time_boot_ms(now), self.target_system, self.target_component, m.MAV_FRAME_LOCAL_NED,
                TYPE_MASK_ACCEL, 0, 0, 0, 0, 0, 0, float(a[0]), float(a[1]), float(a[2]), 0, 0)

    def send_velocity(self, v_enu: np.ndarray, now: float) -> None:
        """Velocity set-point (world ENU, m/s) as SET_POSITION_TARGET_LOCAL_NED."""
        from pymavlink.dialects.v20 import common as m

        v = ned_from_enu(v_enu)
        if self._record("SET_POSITION_TARGET_LOCAL_NED", now, {"frame": "LOCAL_NED", "velocity_ned": v.round(4).tolist()}):
            self.mav.set_position_target_local_ned_send(
                self._time_boot_ms(now), self.target_system, self.target_component, m.MAV_FRAME_LOCAL_NED,
                TYPE_MASK_VELOCITY, 0, 0, 0, float(v[0]), float(v[1]), float(v[2]), 0, 0, 0, 0, 0)

    def send_velaccel(self, v_enu: np.ndarray, a_enu: np.ndarray, now: float) -> None:
        """Velocity set-point with acceleration feed-forward (world ENU) as SET_POSITION_TARGET_LOCAL_NED."""
        from pymavlink.dialects.v20 import common as m

        v, a = ned_from_enu(v_enu), ned_from_enu(a_enu)
        if self._record("SET_POSITION_TARGET_LOCAL_NED", now, {"frame": "LOCAL_NED", "velocity_ned": v.round(4).tolist(),
                                                               "accel_ned": a.round(4).tolist()}):
            self.mav.set_position_target_local_ned_send(
                self._time_boot_ms(now), self.target_system, self.target_component, m.MAV_FRAME_LOCAL_NED,
                TYPE_MASK_VELACCEL, 0, 0, 0, float(v[0]), float(v[1]), float(v[2]), float(a[0]), float(a[1]),
                float(a[2]), 0, 0)

    def send_landing_target(self, now: float, capture_t: float, target_body_frd: np.ndarray, target_enu: np.ndarray,
                            size_m: float) -> None:
        """LANDING_TARGET in the profile's frame: the pad seen at ``capture_t`` (our clock),
        ``target_body_frd`` (m) from the vehicle in its body FRD frame, ``target_enu`` the pad in
        the local frame. Angles and sizes are filled for autopilots that use them."""
        from pymavlink.dialects.v20 import common as m

        p = self.profile
        b = np.asarray(target_body_frd, float)
        dist = float(np.linalg.norm(b))
        if p.landing_target_relative:
            xyz = b
        else:
            xyz = ned_from_enu(target_enu)
        stamp = capture_t if p.landing_target_time == "local" or not self.clock.ready else self.clock.to_remote(capture_t)
        # angles of the line of sight, as a camera looking down the body z axis sees it
        ang_x, ang_y = math.atan2(b[1], b[2]), math.atan2(-b[0], b[2])
        size = 2 * math.atan2(size_m / 2, max(dist, 1e-3))
        frame = {m.MAV_FRAME_BODY_FRD: "BODY_FRD", m.MAV_FRAME_LOCAL_FRD: "LOCAL_FRD",
                 m.MAV_FRAME_LOCAL_NED: "LOCAL_NED"}[p.landing_target_frame]
        if self._record("LANDING_TARGET", now, {"frame": frame, "xyz": np.round(xyz, 4).tolist(),
                                                "distance": round(dist, 4), "capture_t": round(capture_t, 4)}):
            self.mav.landing_target_send(
                max(int(stamp * 1e6), 0), 0, p.landing_target_frame, float(ang_x), float(ang_y), dist, float(size),
                float(size), float(xyz[0]), float(xyz[1]), float(xyz[2]), [1.0, 0.0, 0.0, 0.0],
                m.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)

    def send_land(self, now: float) -> None:
        """Hand the last centimetres to the autopilot: its land detector then disarms."""
        from pymavlink.dialects.v20 import common as m

        if self.profile.name == "ardupilot":
            if self._record("COMMAND_LONG", now, {"command": "MAV_CMD_DO_SET_MODE", "mode": "LAND"}):
                self.mav.command_long_send(self.target_system, self.target_component, m.MAV_CMD_DO_SET_MODE, 0,
                                           m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 9, 0, 0, 0, 0, 0)
        elif self._record("COMMAND_LONG", now, {"command": "MAV_CMD_NAV_LAND"}):
            self.mav.command_long_send(self.target_system, self.target_component, m.MAV_CMD_NAV_LAND, 0,
                                       0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))

    # -- geodesy for the boat's GPS

    def local_from_global(self, lat_deg: float, lon_deg: float) -> np.ndarray | None:
        """(2,) world ENU of a lat/lon, from the UAV's own global and local fixes (flat earth,
        good to centimetres over the few hundred metres of a landing)."""
        s = self.state
        if s.lat_deg is None or s.global_local_enu is None:
            return None
        R = 6378137.0
        d_n = np.radians(lat_deg - s.lat_deg) * R
        d_e = np.radians(lon_deg - s.lon_deg) * R * np.cos(np.radians(s.lat_deg))
        return s.global_local_enu[:2] + np.array([d_e, d_n])
