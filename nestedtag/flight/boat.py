"""The boat's GPS for a real flight: UDP JSON datagrams or another MAVLink system."""

from __future__ import annotations

import json
import logging
import socket

import numpy as np

from nestedtag.errors import ConfigError

from .mavlink import MavlinkLink

__all__ = ["UdpJsonBoat", "MavlinkBoat", "open_boat"]

log = logging.getLogger("nestedtag.fly")


class UdpJsonBoat:
    """Boat GPS as UDP datagrams of JSON: {"lat": deg, "lon": deg} or {"x": m, "y": m} (local ENU)."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)

    def poll(self, link: MavlinkLink, now: float, latency_s: float):
        out = []
        while True:
            try:
                data, _ = self.sock.recvfrom(4096)
            except BlockingIOError:
                return out
            try:
                d = json.loads(data)
                xy = (np.array([float(d["x"]), float(d["y"])]) if "x" in d
                      else link.local_from_global(float(d["lat"]), float(d["lon"])))
            except (ValueError, KeyError, TypeError):
                log.warning("boat GPS: ignored a datagram that is not {lat, lon} or {x, y} JSON")
                continue
            if xy is not None:
                out.append((now - latency_s, xy))

    def close(self) -> None:
        self.sock.close()


class MavlinkBoat:
    """Boat GPS as GLOBAL_POSITION_INT from another MAVLink system (the boat's autopilot)."""

    def __init__(self, connect: str, system_id: int) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(connect, source_system=255)
        self.system_id = system_id

    def poll(self, link: MavlinkLink, now: float, latency_s: float):
        out = []
        while True:
            msg = self.conn.recv_match(type="GLOBAL_POSITION_INT", blocking=False)
            if msg is None:
                return out
            if msg.get_srcSystem() == self.system_id:
                xy = link.local_from_global(msg.lat * 1e-7, msg.lon * 1e-7)
                if xy is not None:
                    out.append((now - latency_s, xy))

    def close(self) -> None:
        self.conn.close()


def open_boat(spec: str | None):
    """``udp:HOST:PORT`` (JSON) or ``mavlink:CONNECT[@SYSID]``; None: no boat GPS (vision only)."""
    if not spec:
        return None
    if spec.startswith("udp:"):
        try:
            _, host, port = spec.split(":")
            return UdpJsonBoat(host, int(port))
        except ValueError:
            raise ConfigError(f"--boat {spec!r}: expected udp:HOST:PORT, e.g. udp:0.0.0.0:5005") from None
    if spec.startswith("mavlink:"):
        rest = spec[len("mavlink:"):]
        conn, _, sysid = rest.partition("@")
        return MavlinkBoat(conn, int(sysid or 2))
    raise ConfigError(f"--boat {spec!r}: expected udp:HOST:PORT or mavlink:CONNECT[@SYSID]")
