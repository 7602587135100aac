"""``nestedtag fly``: the guidance loop against a real autopilot over MAVLink.

The same :class:`nestedtag.guidance.loop.GuidanceLoop` as the simulator, fed by
a live camera (latest frame, capture-timestamped), the autopilot's state and
the boat's GPS (a second MAVLink source or UDP JSON), commanding the autopilot
at the control rate. When the autopilot falls silent for ``timeout_s`` the loop
stops sending set-points, so the autopilot's own offboard-loss failsafe takes
over, and says so in the log.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from nestedtag.detect import Detector
from nestedtag.errors import ConfigError
from nestedtag.geometry.camera import Camera
from nestedtag.guidance.loop import GuidanceLoop
from nestedtag.pad import PadSpec

from .mavlink import MavlinkLink

__all__ = ["FlyConfig", "FlightLoop"]

log = logging.getLogger("nestedtag.fly")


@dataclass(frozen=True)
class FlyConfig:
    rate_hz: float = 20.0
    setpoint: str = "accel"  # or "velocity": v = p + u * velocity_lead_s
    velocity_lead_s: float = 0.5
    deck_alt_m: float = 0.0  # the deck's altitude in the autopilot's local frame (ENU z)
    boat_gps_std_m: float = 0.4
    boat_latency_s: float = 0.25

    def __post_init__(self) -> None:
        if self.setpoint not in ("accel", "velocity"):
            raise ConfigError(f"--setpoint must be accel or velocity, got {self.setpoint!r}")
        if not 1 <= self.rate_hz <= 100:
            raise ConfigError(f"--rate must be 1..100 Hz, got {self.rate_hz}")


class FlightLoop:
    """One step per control tick; ``run`` paces it and reads the camera."""

    def __init__(self, link: MavlinkLink, pad: PadSpec, camera: Camera, controller, cfg: FlyConfig = FlyConfig(),
                 boat=None, verifier="default") -> None:
        self.link, self.pad, self.camera, self.cfg, self.boat = link, pad, camera, cfg, boat
        self.controller = controller
        self.detector = Detector(pad, camera, verifier=verifier)
        self.loop: GuidanceLoop | None = None
        self._last_hb = -1e9
        self._link_was_ok = False
        self._n_transitions = 0
        self.events: list[str] = []

    def _event(self, text: str) -> None:
        self.events.append(text)
        log.warning(text)

    def step(self, now: float, frame: np.ndarray | None = None, frame_t: float | None = None) -> None:
        link, cfg = self.link, self.cfg
        link.poll(now)
        if now - self._last_hb >= 1.0:
            link.send_heartbeat()
            self._last_hb = now
        st = link.state
        if self.loop is None and st.ready:
            self.loop = GuidanceLoop(self.controller.guidance_config(),
                                     track_height_m=float(st.q_enu[2] - cfg.deck_alt_m), deck_altitude_m=cfg.deck_alt_m)
        if self.loop is None:
            return
        if self.boat is not None:
            for t_fix, xy in self.boat.poll(link, now, cfg.boat_latency_s):
                self.loop.add_gps(t_fix, xy, cfg.boat_gps_std_m)
        if frame is not None:
            res = self.detector.detect(frame, frame_t)
            if res.pose is not None:
                mount = self.camera.mount
                self.loop.add_vision(frame_t, res.pose.t_cp, res.pose.cov[3:, 3:], st.q_enu, st.R_wb, mount.R_bc,
                                     mount.t_bc_m)
                from nestedtag.geometry.frames import pad_position_in_world

                pad_w = pad_position_in_world(st.q_enu, st.R_wb, mount.R_bc, mount.t_bc_m, res.pose.t_cp)
                link.send_landing_target(frame_t, pad_w, res.pose.t_cp, self.pad.size_m)
        ok = link.link_ok(now)
        if not ok:
            if self._link_was_ok:
                self._event(f"{now:.2f}: autopilot silent for over {link.timeout_s:g} s: set-points stopped, "
                            "the autopilot's own offboard-loss failsafe takes over")
            self._link_was_ok = False
            return
        if not self._link_was_ok:
            self._event(f"{now:.2f}: autopilot link up: streaming {cfg.setpoint} set-points at {cfg.rate_hz:g} Hz")
        self._link_was_ok = True
        out = self.loop.tick(now, st.q_enu, st.p_enu, 1.0 / cfg.rate_hz)
        for tr in self.loop.procedure.transitions[self._n_transitions:]:
            self._event(f"{tr.t:.2f}: {tr.frm} -> {tr.to}: {tr.reason}")
        self._n_transitions = len(self.loop.procedure.transitions)
        if cfg.setpoint == "accel":
            link.send_acceleration(out.u)
        else:
            link.send_velocity(st.p_enu + out.u * cfg.velocity_lead_s)

    def run(self, source, max_time_s: float | None = None) -> None:
        """Pace ``step`` at the control rate; ``source`` a FrameSource (a live camera drops frames)."""
        import queue
        import threading

        frames: queue.Queue = queue.Queue(maxsize=1)

        def reader():
            for _, t, frame in source:
                try:
                    frames.get_nowait()  # drop the stale one: only the newest frame matters
                except queue.Empty:
                    pass
                frames.put((t, frame))

        threading.Thread(target=reader, daemon=True).start()
        period = 1.0 / self.cfg.rate_hz
        t0 = time.monotonic()
        next_t = t0
        while max_time_s is None or time.monotonic() - t0 < max_time_s:
            try:
                ft, frame = frames.get_nowait()
            except queue.Empty:
                ft, frame = None, None
            self.step(time.monotonic(), frame, ft)
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
