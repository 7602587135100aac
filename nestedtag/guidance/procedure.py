"""The two-step landing procedure (Fig. 1) with the failsafes a real flight needs.

TRACK: GPS navigation, horizontal tracking (9) at the initial relative height,
  until ||e|| <= sigma (1.5 m, the paper's) and the pad is locked by vision.
DESCEND: visual navigation, (9) plus vertical regulation (42) toward the deck.
  Lost pad: after ``hold_after_s`` stop descending; after ``climb_after_s``
  climb back toward the track height to reacquire; the ``max_losses``-th loss
  aborts to the safe height, back in TRACK. Below ``commit_height_m`` the last
  decimetres continue on the estimator: a camera this close sees only part of
  the pad, and aborting there is worse than finishing.
TOUCHDOWN: contact (relative height at or below zero). Every transition is
logged with its time and reason.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from nestedtag.errors import ConfigError, check_non_negative, check_positive

__all__ = ["Mode", "Procedure", "ProcedureConfig", "Setpoint", "Transition"]


class Mode(str, enum.Enum):
    TRACK = "TRACK"
    DESCEND = "DESCEND"
    TOUCHDOWN = "TOUCHDOWN"
    ABORT = "ABORT"


@dataclass(frozen=True)
class ProcedureConfig:
    sigma_m: float = 1.5  # horizontal error to start descending (section IV-B)
    dwell_s: float = 1.0  # ... held this long (a lightly damped loop passes through sigma and overshoots)
    retrack_m: float = 3.0  # in DESCEND, an error beyond this goes back to TRACK
    lock_frames: int = 5  # vision fixes that make a lock, none more than lost_after_s after the last
    # (not fixes on consecutive ticks: a camera slower than the control rate, or a detector on its
    # own thread, leaves ticks without a new frame, and a 15 frames/s camera never locked at 20 Hz)
    lost_after_s: float = 0.3  # no vision fix for this long: the pad is lost
    hold_after_s: float = 0.5
    climb_after_s: float = 2.0
    max_losses: int = 3
    commit_height_m: float = 0.35
    descend_error_m: float = 0.4  # descend at full rate only inside this horizontal error
    safe_height_m: float = 8.0
    touchdown_push_m: float = 0.15  # aim this far below the deck so contact happens at a finite speed
    final_gate_height_m: float = 0.6  # below this, descend only while centred within final_gate_m
    final_gate_m: float = 0.06

    def __post_init__(self) -> None:
        check_positive("ProcedureConfig", sigma_m=self.sigma_m, retrack_m=self.retrack_m,
                       lost_after_s=self.lost_after_s, hold_after_s=self.hold_after_s,
                       climb_after_s=self.climb_after_s, descend_error_m=self.descend_error_m,
                       safe_height_m=self.safe_height_m, final_gate_m=self.final_gate_m)
        check_non_negative("ProcedureConfig", dwell_s=self.dwell_s, commit_height_m=self.commit_height_m,
                           touchdown_push_m=self.touchdown_push_m, final_gate_height_m=self.final_gate_height_m)
        for name in ("lock_frames", "max_losses"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"ProcedureConfig.{name} must be an integer >= 1, got {v!r}")
        if not self.retrack_m > self.sigma_m:
            raise ConfigError(f"ProcedureConfig.retrack_m ({self.retrack_m}) must exceed sigma_m ({self.sigma_m}), "
                              "or the procedure would switch between tracking and descending every tick")
        if not self.hold_after_s <= self.climb_after_s:
            raise ConfigError(f"ProcedureConfig.hold_after_s ({self.hold_after_s}) must not exceed climb_after_s "
                              f"({self.climb_after_s})")


@dataclass(frozen=True)
class Setpoint:
    """What the procedure asks of the vertical controller this tick.

    target_e_z: relative height (m) to regulate to; max_descent: descent-rate limit (m/s),
    None for the controller's own, 0 holds the height; visual: vision drives the estimate;
    hold_altitude: in TRACK/ABORT the height is held on the UAV's own altimeter, not
    relative to a deck known only from the boat's GPS.
    """

    target_e_z: float
    max_descent: float | None
    visual: bool
    hold_altitude: bool


@dataclass(frozen=True)
class Transition:
    t: float
    frm: str
    to: str
    reason: str


@dataclass
class Procedure:
    config: ProcedureConfig = field(default_factory=ProcedureConfig)
    track_height_m: float = 8.0

    def __post_init__(self) -> None:
        self.mode = Mode.TRACK
        self.transitions: list[Transition] = []
        self.losses = 0
        self._streak = 0
        self._lost = False
        self._inside_since: float | None = None
        self.target_height_m = self.track_height_m

    def _go(self, t: float, mode: Mode, reason: str) -> None:
        self.transitions.append(Transition(round(t, 3), self.mode.value, mode.value, reason))
        self.mode = mode

    def update(self, t: float, horiz_err_m: float, rel_height_m: float, vision_fix: bool,
               last_vision_t: float | None, contact: bool) -> Setpoint:
        """Advance the state machine; returns the vertical set-point for this tick."""
        c = self.config
        since = float("inf") if last_vision_t is None else t - last_vision_t
        if since < -0.05:
            since = float("inf")  # a fix "from the future" is a clock error, never a fresh fix
        if vision_fix:
            self._streak += 1
        elif since > c.lost_after_s:
            self._streak = 0
        if contact and self.mode != Mode.TOUCHDOWN:
            self._go(t, Mode.TOUCHDOWN, f"contact at relative height {rel_height_m:.2f} m")
        if self.mode == Mode.TOUCHDOWN:
            return Setpoint(target_e_z=rel_height_m, max_descent=0.0, visual=True, hold_altitude=False)
        if horiz_err_m <= c.sigma_m:
            self._inside_since = t if self._inside_since is None else self._inside_since
        else:
            self._inside_since = None
        dwelt = self._inside_since is not None and t - self._inside_since >= c.dwell_s
        if self.mode == Mode.DESCEND and horiz_err_m > c.retrack_m and rel_height_m > c.commit_height_m:
            self._go(t, Mode.TRACK, f"||e|| = {horiz_err_m:.2f} m > {c.retrack_m} m: back to tracking")
            self.target_height_m = max(rel_height_m, 1.0)
        if self.mode in (Mode.TRACK, Mode.ABORT):
            if dwelt and self._streak >= c.lock_frames:
                if self.mode == Mode.ABORT:
                    return Setpoint(target_e_z=c.safe_height_m, max_descent=None, visual=True, hold_altitude=True)
                self._go(t, Mode.DESCEND, f"||e|| = {horiz_err_m:.2f} m <= sigma {c.sigma_m} m for "
                                         f"{c.dwell_s} s and pad locked ({self._streak} frames)")
            else:
                return Setpoint(target_e_z=self.target_height_m, max_descent=None, visual=since < c.lost_after_s,
                                hold_altitude=True)
        # DESCEND
        if since > c.lost_after_s and rel_height_m > c.commit_height_m:
            if not self._lost:
                self._lost = True
                self.losses += 1
                self.transitions.append(Transition(round(t, 3), "DESCEND", "DESCEND",
                                                   f"pad lost at {rel_height_m:.2f} m (loss {self.losses})"))
                if self.losses >= c.max_losses:
                    self.target_height_m = c.safe_height_m
                    self._go(t, Mode.ABORT, f"pad lost {self.losses} times: abort to {c.safe_height_m} m")
                    return Setpoint(target_e_z=c.safe_height_m, max_descent=None, visual=False, hold_altitude=True)
            if since > c.climb_after_s:
                return Setpoint(target_e_z=self.track_height_m, max_descent=None, visual=False, hold_altitude=False)
            if since > c.hold_after_s:
                return Setpoint(target_e_z=rel_height_m, max_descent=0.0, visual=False, hold_altitude=False)
        elif since <= c.lost_after_s and self._lost:
            self._lost = False
            self.transitions.append(Transition(round(t, 3), "DESCEND", "DESCEND",
                                               f"pad reacquired at {rel_height_m:.2f} m"))
        # descend faster the better centred; hold while far off (a cone over the pad), and in the
        # last decimetres only while centred: a gust there is better waited out than landed in
        slow = 1.0 if horiz_err_m <= c.descend_error_m else max(0.0, 1.0 - (horiz_err_m - c.descend_error_m))
        if c.commit_height_m < rel_height_m < c.final_gate_height_m and horiz_err_m > c.final_gate_m:
            return Setpoint(target_e_z=rel_height_m, max_descent=0.0, visual=True, hold_altitude=False)
        return Setpoint(target_e_z=-c.touchdown_push_m, max_descent=None if slow >= 1.0 else 1.0 * slow,
                        visual=True, hold_altitude=False)
