"""One clock for a flight: every time in the process is ``time.monotonic()`` seconds.

- :class:`ClockSync` maps the autopilot's ``time_boot_ms`` onto it (and back, for messages
  whose time stamps the autopilot reads in its own clock).
- :class:`StateHistory` keeps the last seconds of vehicle states on it, so a camera frame
  is paired with the vehicle's position and attitude *at its capture time* (interpolated),
  not with whatever state arrived last. At 3 m/s and 100 ms of camera latency the latest
  state is 0.30 m off; the interpolated one is off by what the autopilot's own estimate is.
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np

from nestedtag.geometry.so3 import rotation_from_rotvec, rotvec_from_rotation

__all__ = ["ClockSync", "StateSample", "StateHistory"]


class ClockSync:
    """Offset between a remote clock (seconds) and ours: local = remote + offset.

    The offset is the smallest (arrival - remote stamp) seen over the last ``window_s``:
    transport delay only ever adds, so the minimum is the delay-free offset, and the window
    lets it follow a slowly drifting remote clock. A remote clock that jumps back (the
    autopilot rebooted) restarts the estimate.
    """

    def __init__(self, window_s: float = 20.0) -> None:
        self.window_s = window_s
        self._samples: deque[tuple[float, float]] = deque()  # (arrival, arrival - remote)
        self._last_remote: float | None = None
        self.resets = 0

    def observe(self, remote_s: float, arrival_s: float) -> None:
        if self._last_remote is not None and remote_s < self._last_remote - 1.0:
            self._samples.clear()  # the remote clock went back: a reboot
            self.resets += 1
        self._last_remote = remote_s
        self._samples.append((arrival_s, arrival_s - remote_s))
        while self._samples and self._samples[0][0] < arrival_s - self.window_s:
            self._samples.popleft()

    @property
    def ready(self) -> bool:
        return bool(self._samples)

    @property
    def offset(self) -> float:
        if not self._samples:
            raise RuntimeError("no remote time stamp seen yet")
        return min(d for _, d in self._samples)

    def to_local(self, remote_s: float) -> float:
        return remote_s + self.offset

    def to_remote(self, local_s: float) -> float:
        return local_s - self.offset


@dataclass(frozen=True, eq=False)
class StateSample:
    """The vehicle at time t (local monotonic s): position and velocity (world ENU), R_wb."""

    t: float
    q: np.ndarray
    p: np.ndarray
    R_wb: np.ndarray


class StateHistory:
    """Position and attitude samples (they arrive as separate messages) over the last
    ``span_s``; :meth:`at` interpolates both to one time."""

    def __init__(self, span_s: float = 3.0) -> None:
        self.span_s = span_s
        self._pos: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._att: deque[tuple[float, np.ndarray]] = deque()

    def add_position(self, t: float, q: np.ndarray, p: np.ndarray) -> None:
        self._add(self._pos, (t, np.asarray(q, float), np.asarray(p, float)))

    def add_attitude(self, t: float, R_wb: np.ndarray) -> None:
        self._add(self._att, (t, np.asarray(R_wb, float)))

    def _add(self, buf: deque, item: tuple) -> None:
        if buf and item[0] <= buf[-1][0]:
            if item[0] < buf[-1][0] - 1.0:
                buf.clear()  # time went back (the autopilot rebooted): start again
            else:
                return  # a duplicate or reordered sample: keep the series monotonic
        buf.append(item)
        while len(buf) > 2 and buf[0][0] < item[0] - self.span_s:
            buf.popleft()

    @property
    def last_position_t(self) -> float | None:
        return self._pos[-1][0] if self._pos else None

    @property
    def last_attitude_t(self) -> float | None:
        return self._att[-1][0] if self._att else None

    def latest(self) -> StateSample | None:
        if not self._pos or not self._att:
            return None
        t, q, p = self._pos[-1]
        return StateSample(t, q, p, self._att[-1][1])

    def at(self, t: float, max_extrapolate_s: float = 0.1) -> StateSample | None:
        """The state at t: interpolated between the samples around it; past the newest sample
        extrapolated by at most ``max_extrapolate_s`` (position with its velocity, attitude
        held); None before the oldest sample or further out."""
        pos = self._interp_pos(t, max_extrapolate_s)
        att = self._interp_att(t, max_extrapolate_s)
        if pos is None or att is None:
            return None
        return StateSample(t, pos[0], pos[1], att)

    def _interp_pos(self, t: float, ext: float):
        buf = self._pos
        if not buf or t < buf[0][0]:
            return None
        if t >= buf[-1][0]:
            t1, q1, p1 = buf[-1]
            return (q1 + p1 * (t - t1), p1) if t - t1 <= ext else None
        k = bisect.bisect_right([s[0] for s in buf], t)
        (t0, q0, p0), (t1, q1, p1) = buf[k - 1], buf[k]
        a = (t - t0) / (t1 - t0)
        return q0 + a * (q1 - q0), p0 + a * (p1 - p0)

    def _interp_att(self, t: float, ext: float):
        buf = self._att
        if not buf or t < buf[0][0]:
            return None
        if t >= buf[-1][0]:
            return buf[-1][1] if t - buf[-1][0] <= ext else None
        k = bisect.bisect_right([s[0] for s in buf], t)
        (t0, R0), (t1, R1) = buf[k - 1], buf[k]
        a = (t - t0) / (t1 - t0)
        return rotation_from_rotvec(a * rotvec_from_rotation(R1 @ R0.T)) @ R0  # geodesic
