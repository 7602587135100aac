"""The autopilot link over MAVLink (pymavlink): vehicle state in, set-points and LANDING_TARGET out.

Frames: MAVLink's local frame is NED; the guidance works in ENU. Every
conversion goes through :mod:`nestedtag.geometry.frames` here, at the link.

Sent: HEARTBEAT (1 Hz, MAV_TYPE_ONBOARD_CONTROLLER), SET_POSITION_TARGET_LOCAL_NED
(acceleration or velocity set-points in MAV_FRAME_LOCAL_NED with the matching
type_mask) at the control rate, and LANDING_TARGET (MAVLink 2 fields: x, y, z
in MAV_FRAME_LOCAL_NED, position_valid = 1, type = vision fiducial) for
autopilots that run their own precision landing (PX4 landing_target_estimator,
ArduPilot PLND). Read: LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # LANDING_TARGET's position fields are MAVLink 2 extensions

from nestedtag.errors import NestedtagError  # noqa: E402
from nestedtag.geometry.frames import enu_from_ned, ned_from_enu, rotation_enu_from_frd  # noqa: E402

__all__ = ["MavlinkLink", "VehicleState", "LinkError", "TYPE_MASK_ACCEL", "TYPE_MASK_VELOCITY"]


class LinkError(NestedtagError, ConnectionError):
    """The MAVLink connection string can't be opened."""


def _masks():
    from pymavlink.dialects.v20 import common as m

    ignore_pos = (m.POSITION_TARGET_TYPEMASK_X_IGNORE | m.POSITION_TARGET_TYPEMASK_Y_IGNORE
                  | m.POSITION_TARGET_TYPEMASK_Z_IGNORE)
    ignore_vel = (m.POSITION_TARGET_TYPEMASK_VX_IGNORE | m.POSITION_TARGET_TYPEMASK_VY_IGNORE
                  | m.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    ignore_acc = (m.POSITION_TARGET_TYPEMASK_AX_IGNORE | m.POSITION_TARGET_TYPEMASK_AY_IGNORE
                  | m.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
    ignore_yaw = m.POSITION_TARGET_TYPEMASK_YAW_IGNORE | m.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    return ignore_pos | ignore_vel | ignore_yaw, ignore_pos | ignore_acc | ignore_yaw


TYPE_MASK_ACCEL, TYPE_MASK_VELOCITY = _masks()


@dataclass
class VehicleState:
    """The autopilot's estimate, converted to the guidance frames. Times: local monotonic s."""

    t: float | None = None  # when LOCAL_POSITION_NED last arrived
    q_enu: np.ndarray | None = None
    p_enu: np.ndarray | None = None
    R_wb: np.ndarray | None = None  # body FRD -> world ENU
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None
    global_local_enu: np.ndarray | None = None  # local ENU position when the global fix came

    @property
    def ready(self) -> bool:
        return self.q_enu is not None and self.R_wb is not None


class MavlinkLink:
    """One MAVLink connection to the autopilot. ``with MavlinkLink("udpout:127.0.0.1:14550") as link:``"""

    def __init__(self, connect: str, source_system: int = 1, source_component: int = 191,
                 target_system: int = 1, target_component: int = 1, timeout_s: float = 1.0) -> None:
        self.connect = connect
        self.source_system, self.source_component = source_system, source_component
        self.target_system, self.target_component = target_system, target_component
        self.timeout_s = timeout_s
        self.state = VehicleState()
        self.last_heard: float | None = None
        self.sent = {"SET_POSITION_TARGET_LOCAL_NED": 0, "LANDING_TARGET": 0, "HEARTBEAT": 0}
        self._conn = None
        self._t0 = time.monotonic()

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
            self._conn.close()
            self._conn = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    @property
    def mav(self):
        return self._conn.mav

    def _time_boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    # -- receive

    def poll(self, now: float | None = None) -> int:
        """Read every waiting message; returns how many came from the target system."""
        now = time.monotonic() if now is None else now
        n = 0
        while True:
            msg = self._conn.recv_match(blocking=False)
            if msg is None:
                return n
            if msg.get_srcSystem() != self.target_system:
                continue
            n += 1
            self.last_heard = now
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.state.q_enu = enu_from_ned([msg.x, msg.y, msg.z])
                self.state.p_enu = enu_from_ned([msg.vx, msg.vy, msg.vz])
                self.state.t = now
            elif kind == "ATTITUDE":
                self.state.R_wb = rotation_enu_from_frd(msg.roll, msg.pitch, msg.yaw)
            elif kind == "GLOBAL_POSITION_INT":
                self.state.lat_deg, self.state.lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
                self.state.alt_m = msg.alt * 1e-3
                self.state.global_local_enu = None if self.state.q_enu is None else self.state.q_enu.copy()

    def link_ok(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return self.last_heard is not None and now - self.last_heard <= self.timeout_s

    # -- send

    def send_heartbeat(self) -> None:
        from pymavlink.dialects.v20 import common as m

        self.mav.heartbeat_send(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
        self.sent["HEARTBEAT"] += 1

    def send_acceleration(self, a_enu: np.ndarray) -> None:
        """Acceleration set-point (world ENU, m/s^2) as SET_POSITION_TARGET_LOCAL_NED."""
        from pymavlink.dialects.v20 import common as m

        a = ned_from_enu(a_enu)
        self.mav.set_position_target_local_ned_send(
            self._time_boot_ms(), self.target_system, self.target_component, m.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_ACCEL, 0, 0, 0, 0, 0, 0, float(a[0]), float(a[1]), float(a[2]), 0, 0)
        self.sent["SET_POSITION_TARGET_LOCAL_NED"] += 1

    def send_velocity(self, v_enu: np.ndarray) -> None:
        """Velocity set-point (world ENU, m/s) as SET_POSITION_TARGET_LOCAL_NED."""
        from pymavlink.dialects.v20 import common as m

        v = ned_from_enu(v_enu)
        self.mav.set_position_target_local_ned_send(
            self._time_boot_ms(), self.target_system, self.target_component, m.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_VELOCITY, 0, 0, 0, float(v[0]), float(v[1]), float(v[2]), 0, 0, 0, 0, 0)
        self.sent["SET_POSITION_TARGET_LOCAL_NED"] += 1

    def send_landing_target(self, capture_t: float, pad_enu: np.ndarray, t_cp: np.ndarray,
                            size_m: float) -> None:
        """LANDING_TARGET: the pad centre in MAV_FRAME_LOCAL_NED (MAVLink 2 fields), plus the
        angles and distance in the camera frame for autopilots that use those."""
        from pymavlink.dialects.v20 import common as m

        p = ned_from_enu(pad_enu)
        x, y, z = (float(v) for v in t_cp)
        dist = float(np.linalg.norm(t_cp))
        ang = 2 * np.arctan2(size_m / 2, max(dist, 1e-3))
        self.mav.landing_target_send(
            int(capture_t * 1e6), 0, m.MAV_FRAME_LOCAL_NED, float(np.arctan2(x, z)), float(np.arctan2(y, z)), dist,
            float(ang), float(ang), float(p[0]), float(p[1]), float(p[2]), [1.0, 0.0, 0.0, 0.0],
            m.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)
        self.sent["LANDING_TARGET"] += 1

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
