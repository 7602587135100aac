"""The boat's GPS for a real flight: UDP JSON datagrams, another MAVLink system, or the
simulated boat (``sim[:SCENARIO]``, :mod:`nestedtag.flight.sitl`).

Every source's ``poll(link, now, latency_s)`` returns [(capture time on our clock, xy local
ENU)]; a fix with NaN/inf or a latitude/longitude out of range is refused, counted in
``link.refused["boat_nonfinite"]`` and logged once.
"""

from __future__ import annotations

import json
import logging
import math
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
                if "x" in d:
                    xy = _checked(link, np.array([float(d["x"]), float(d["y"])]))
                else:
                    lat, lon = float(d["lat"]), float(d["lon"])
                    xy = _checked(link, link.local_from_global(lat, lon) if _lat_lon_ok(lat, lon) else np.full(2, np.nan))
            except (ValueError, KeyError, TypeError, UnicodeDecodeError):
                if "boat_malformed" not in link.refused:
                    log.warning("boat GPS: ignored a datagram that is not {lat, lon} or {x, y} JSON (logged once)")
                link.refused["boat_malformed"] += 1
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
                lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
                xy = _checked(link, link.local_from_global(lat, lon) if _lat_lon_ok(lat, lon) else np.full(2, np.nan))
                if xy is not None:
                    out.append((now - latency_s, xy))

    def close(self) -> None:
        self.conn.close()


def _lat_lon_ok(lat: float, lon: float) -> bool:
    return math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180


def _checked(link, xy):
    """xy, or None (refused and counted) when it is not finite; None stays None (no own fix yet)."""
    if xy is None:
        return None
    if not np.all(np.isfinite(xy)):
        if "boat_nonfinite" not in link.refused:
            log.warning("boat GPS: refused a fix with NaN/inf or an out-of-range lat/lon (counted; logged once)")
        link.refused["boat_nonfinite"] += 1
        return None
    return xy


def open_boat(spec: str | None, seed: int = 0):
    """``udp:HOST:PORT`` (JSON), ``mavlink:CONNECT[@SYSID]`` or ``sim[:SCENARIO]``; None: no boat GPS."""
    if not spec:
        return None
    if spec == "sim" or spec.startswith("sim:"):
        from .sitl import SimBoat, parse_sim_boat

        return SimBoat(parse_sim_boat(spec), seed)
    if spec.startswith("udp:"):
        try:
            _, host, port_s = spec.split(":")
            port = int(port_s)
        except ValueError:
            raise ConfigError(f"--boat {spec!r}: expected udp:HOST:PORT, e.g. udp:0.0.0.0:5005") from None
        if not 1 <= port <= 65535:
            raise ConfigError(f"--boat {spec!r}: port {port} is not 1..65535")
        try:
            return UdpJsonBoat(host, port)
        except OSError as exc:
            raise ConfigError(f"--boat {spec!r}: can't listen there ({exc.strerror}); is another program on the "
                              "port, or the host not an address of this machine?") from None
    if spec.startswith("mavlink:"):
        conn, _, sysid_s = spec[len("mavlink:"):].partition("@")
        try:
            sysid = int(sysid_s or 2)
        except ValueError:
            raise ConfigError(f"--boat {spec!r}: the system id after @ must be an integer 1..255") from None
        if not 1 <= sysid <= 255:
            raise ConfigError(f"--boat {spec!r}: system id {sysid} is not 1..255")
        try:
            return MavlinkBoat(conn, sysid)
        except Exception as exc:  # pymavlink raises bare exceptions for bad strings
            raise ConfigError(f"--boat {spec!r}: can't open {conn!r} ({exc})") from None
    raise ConfigError(f"--boat {spec!r}: expected udp:HOST:PORT, mavlink:CONNECT[@SYSID] or sim[:SCENARIO]")
