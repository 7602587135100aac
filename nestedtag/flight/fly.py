"""``nestedtag fly``: the guidance loop against a real autopilot over MAVLink.

The same :class:`nestedtag.guidance.loop.GuidanceLoop` as the simulator, fed by a camera
(live, a file for dry runs, or the SITL camera), the autopilot's state and the boat's GPS,
commanding the autopilot at the control rate. Every time is on one monotonic clock
(:mod:`nestedtag.flight.clock`). The failsafes (each refusal counted in the summary and
logged once; the table with timings is in docs/guidance.md, "Flying a real autopilot"):

- LOCAL_POSITION_NED or ATTITUDE older than 0.5 s (per message, not "anything heard"): no
  set-point goes out, so the autopilot's own failsafe acts (GUIDED brakes after 3 s, PX4
  leaves OFFBOARD);
- NaN/inf in telemetry, a pose, a boat fix or a set-point: refused at that boundary;
- a frame stamped in the future, older than 0.3 s when handed to the detector, or with no
  vehicle state at its capture time: refused, so it is never a fix and never counts toward
  "pad locked";
- a pose that came back more than ``max_pose_age_s`` (1 s) after its frame was captured:
  refused (counted as ``late``); the estimator fuses a later one at its capture time;
- the autopilot not in GUIDED / OFFBOARD: set-points stream (PX4 needs that to switch) but
  the internal model does not integrate;
- no autopilot within ``--wait`` s, or a required message missing after it was asked
  for: one-line error, exit 2;
- the vehicle disarmed after it was armed (landed by the autopilot's own LAND, a failsafe or
  the pilot): the run ends (``ended_by`` in the summary);
- the run ending with the vehicle in our hands (Ctrl-C, ``--max-time``, an error): a last
  set-point that holds it, or in the descent climbs (:meth:`FlightLoop._last_setpoint`).

The detector runs beside the control loop, never inside it (:meth:`FlightLoop.run`): a frame
with nothing to decode goes through every retry and can take 0.2-1 s on 2 cores, and the
set-points must still go out at the control rate. A frame is handed over only when the
detector is free, so it always reads the newest one; its pose is fused at its capture time.
Stepped by hand (:meth:`FlightLoop.step`: the tests, the simulator) it runs in the tick.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from nestedtag.detect import Detector
from nestedtag.errors import check_non_negative, check_positive, check_range
from nestedtag.geometry.camera import Camera
from nestedtag.guidance.loop import GuidanceLoop
from nestedtag.guidance.procedure import Mode
from nestedtag.pad import PadSpec

from .clock import StateSample
from .mavlink import TELEMETRY, LinkError, MavlinkLink

__all__ = ["FlyConfig", "FlightLoop", "FrameReader"]

log = logging.getLogger("nestedtag.fly")


@dataclass(frozen=True)
class FlyConfig:
    rate_hz: float = 20.0
    setpoint: str = "velaccel"  # the model's velocity with u fed forward; "accel": u alone; "velocity": p + u lead
    velocity_lead_s: float = 0.5
    velocity_leak_s: float = 2.0  # velaccel: the model velocity relaxes to the measured one with this time constant
    max_velocity_lead_mps: float = 2.0  # velaccel: and never leads it by more
    deck_alt_m: float = 0.0  # the deck's altitude in the autopilot's local frame (ENU z)
    boat_gps_std_m: float = 0.4
    boat_latency_s: float = 0.25
    position_timeout_s: float = 0.5
    attitude_timeout_s: float = 0.5
    max_frame_age_s: float = 0.3  # a frame older than this when handed to the detector is no fix
    max_pose_age_s: float = 1.0  # a pose back later than this after its frame's capture is no fix
    future_tolerance_s: float = 0.02  # clocks of one machine: a frame "from the future" is a bug upstream
    telemetry_check_s: float = 3.0  # after asking for telemetry, how long until its rates are judged
    finish_after_touchdown_s: float = 2.0
    exit_climb_mps: float = 0.5  # fly ending mid-descent (Ctrl-C, --max-time, an error): its last set-point
    land_command: bool = True  # at touchdown hand the vehicle to the autopilot's own landing (it disarms)

    def __post_init__(self) -> None:
        from nestedtag.errors import ConfigError

        if self.setpoint not in ("velaccel", "accel", "velocity"):
            raise ConfigError(f"--setpoint must be velaccel, accel or velocity, got {self.setpoint!r}")
        check_positive("FlyConfig", velocity_leak_s=self.velocity_leak_s, max_velocity_lead_mps=self.max_velocity_lead_mps)
        check_range("FlyConfig", "rate_hz (--rate)", self.rate_hz, 1.0, 100.0)
        check_positive("FlyConfig", velocity_lead_s=self.velocity_lead_s, boat_gps_std_m=self.boat_gps_std_m,
                       position_timeout_s=self.position_timeout_s, attitude_timeout_s=self.attitude_timeout_s,
                       max_frame_age_s=self.max_frame_age_s, max_pose_age_s=self.max_pose_age_s,
                       telemetry_check_s=self.telemetry_check_s)
        check_non_negative("FlyConfig", boat_latency_s=self.boat_latency_s, exit_climb_mps=self.exit_climb_mps,
                           future_tolerance_s=self.future_tolerance_s,
                           finish_after_touchdown_s=self.finish_after_touchdown_s)
        if not math.isfinite(self.deck_alt_m):
            raise ConfigError(f"--deck-alt must be a finite number of metres, got {self.deck_alt_m}")


class FrameReader:
    """Reads a frame source on its own thread and keeps only the newest frame.

    :meth:`stop` ends the thread and waits for it, so the caller can release the capture
    only when no ``read()`` is running on it (releasing FFmpeg's capture inside a read
    aborts the process).
    """

    def __init__(self, source) -> None:
        self.source = source
        self._lock = threading.Lock()
        self._latest: tuple[float, np.ndarray] | None = None
        self._stop = threading.Event()
        self.frames = 0
        self.ended = False
        self._thread = threading.Thread(target=self._run, name="nestedtag-fly-frames", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for _, t, frame in self.source:
                with self._lock:
                    self._latest = (t, frame)
                    self.frames += 1
                if self._stop.is_set():
                    return
        finally:
            self.ended = True

    def take(self) -> tuple[float | None, np.ndarray | None]:
        with self._lock:
            latest, self._latest = self._latest, None
        return latest if latest is not None else (None, None)

    def stop(self, timeout_s: float = 5.0) -> bool:
        self._stop.set()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


class FlightLoop:
    """One step per control tick; :meth:`run` paces it and reads the camera."""

    def __init__(self, link: MavlinkLink, pad: PadSpec, camera: Camera, controller, cfg: FlyConfig = FlyConfig(),
                 boat=None, verifier="default", sim_camera=None) -> None:
        self.link, self.pad, self.camera, self.cfg, self.boat = link, pad, camera, cfg, boat
        self.controller = controller
        self.sim_camera = sim_camera
        self.detector = Detector(pad, camera, verifier=verifier)
        self.loop: GuidanceLoop | None = None
        self.refused: Counter = link.refused
        self.events: list[str] = []
        self.finished = False
        self._last_hb = -1e9
        self._fresh_was: bool | None = None
        self._control_was: bool | None = None
        self._n_transitions = 0
        self._asked_at: float | None = None
        self._rates_judged = False
        self._start_q: np.ndarray | None = None
        self._t0: float | None = None
        self._touchdown: dict | None = None
        self._land_sent = False
        self._armed_seen = False
        self.ended_by: str | None = None  # touchdown, disarmed, max_time, camera_ended, interrupted (run)
        self._v_model: np.ndarray | None = None
        self._last_tick: float | None = None
        self._descent: deque = deque()
        self.frames = self.poses = self.fixes = 0
        self.max_stray_m: float | None = None
        self._vision_pool: ThreadPoolExecutor | None = None  # set by run(): the detector's own thread
        self._in_vision: tuple[float, object, Future] | None = None  # (capture t, state then, the detection)

    # -- reporting

    def _event(self, text: str, level: int = logging.WARNING) -> None:
        self.events.append(text)
        log.log(level, text)

    def _refuse(self, reason: str, what: str) -> None:
        self.refused[reason] += 1
        if self.refused[reason] == 1:
            self._event(f"refused {what} (counted as {reason!r}; logged once)")

    # -- telemetry

    def start_telemetry(self, now: float) -> None:
        """Ask for the telemetry the flight needs; its rates are judged telemetry_check_s later."""
        self.link.request_telemetry()
        self._asked_at = now

    def _judge_rates(self, now: float) -> None:
        if self._asked_at is None or self._rates_judged or now - self._asked_at < self.cfg.telemetry_check_s:
            return
        self._rates_judged = True
        low = []
        for r in TELEMETRY:
            if not self.link.heard(r.message):
                if r.required:
                    raise LinkError(f"no {r.message} from the autopilot {self.cfg.telemetry_check_s:g} s after asking "
                                    f"for it at {r.rate_hz:g} Hz: it has no position estimate yet (EKF, GPS) or "
                                    "refuses SET_MESSAGE_INTERVAL; check its GCS")
                self._event(f"no {r.message} after asking for it: flying without it")
                continue
            got = self.link.rate(r.message, now)
            if got < 0.5 * r.rate_hz:
                low.append(f"{r.message} {got:.1f} Hz (asked {r.rate_hz:g})")
        if low:
            self._event("telemetry below the asked rate: " + ", ".join(low) + "; asking again (another GCS may "
                        "have set the stream rates)")
            self.link.request_telemetry()

    # -- one tick

    def step(self, now: float, frame: np.ndarray | None = None, frame_t: float | None = None) -> None:
        link, cfg = self.link, self.cfg
        link.poll(now)
        self._watch_arming(now)
        if now - self._last_hb >= 1.0:
            link.send_heartbeat()
            self._last_hb = now
        self._judge_rates(now)
        fresh = (link.age("LOCAL_POSITION_NED", now) <= cfg.position_timeout_s
                 and link.age("ATTITUDE", now) <= cfg.attitude_timeout_s)
        st = link.history.at(now, max_extrapolate_s=cfg.position_timeout_s) if fresh else None
        fresh = fresh and st is not None
        if self.loop is None:
            if not fresh:
                return
            self._begin(now, st)
        if self.boat is not None:
            for t_fix, xy in self.boat.poll(link, now, cfg.boat_latency_s):
                if t_fix <= now + cfg.future_tolerance_s:
                    self.loop.add_gps(t_fix, xy, cfg.boat_gps_std_m)
                else:
                    self._refuse("future", "a boat fix stamped in the future")
        if self.sim_camera is not None and st is not None and self.vision_idle:
            # drawn where it is detected: close to the deck a frame takes up to 0.4 s to render
            frame, frame_t = self.sim_camera.shot(st), now
        if frame is not None:
            self._vision(now, frame, frame_t)
        if fresh != self._fresh_was:
            if not fresh:
                self._event(f"{now:.2f}: vehicle position or attitude older than {cfg.position_timeout_s:g} s: "
                            "set-points stopped; the autopilot's own failsafe takes over (GUIDED brakes, PX4 "
                            "leaves OFFBOARD)")
            elif self._fresh_was is not None:
                self._event(f"{now:.2f}: vehicle state fresh again: set-points resume", logging.INFO)
            self._fresh_was = fresh
        if not fresh:
            return
        self._control(now, st)

    def _watch_arming(self, now: float) -> None:
        """A vehicle that was armed and is no longer has landed by other means (the autopilot's
        own LAND, a failsafe, the pilot) or after our touchdown: the flight is over. Without this
        `fly` streamed set-points to a disarmed vehicle until --max-time (ArduPilot SITL,
        precision landing in LAND on a moving boat, 2026-12-24)."""
        if self.link.state.armed:
            self._armed_seen = True
        elif self._armed_seen and not self.finished:
            self.finished = True
            self.ended_by = "touchdown" if self._touchdown is not None else "disarmed"
            if self._touchdown is None:
                self._event(f"{now:.2f}: the vehicle disarmed before our touchdown (landed by the autopilot or "
                            "the pilot?): fly ends")

    def _begin(self, now: float, st: StateSample) -> None:
        cfg = self.cfg
        self.loop = GuidanceLoop(self.controller.guidance_config(), track_height_m=float(st.q[2] - cfg.deck_alt_m),
                                 deck_altitude_m=cfg.deck_alt_m)
        self._start_q, self._t0 = st.q.copy(), now
        if self.boat is not None and hasattr(self.boat, "start"):
            self.boat.start(now, st.q, cfg.deck_alt_m)
        self._event(f"{now:.2f}: vehicle state received: guidance starts at {st.q.round(2).tolist()} (ENU), "
                    f"{self.link.profile.name}, {'dry run: nothing is sent' if self.link.dry_run else 'live'}",
                    logging.INFO)

    @property
    def vision_idle(self) -> bool:
        """True when the detector can take a frame (always, stepped by hand)."""
        return self._in_vision is None

    def _vision(self, now: float, frame, frame_t: float | None) -> None:
        """A frame (an image, or the SITL camera's capture to render) to the detector."""
        cfg = self.cfg
        self.frames += 1
        if frame_t is None or not math.isfinite(frame_t):
            self._refuse("no_time", "a frame without a capture time")
            return
        if frame_t > now + cfg.future_tolerance_s:
            self._refuse("future", f"a frame stamped {frame_t - now:.3f} s in the future")
            return
        if now - frame_t > cfg.max_frame_age_s:
            self._refuse("stale", f"a frame {now - frame_t:.3f} s old (limit {cfg.max_frame_age_s:g} s)")
            return
        at = self.link.history.at(frame_t, max_extrapolate_s=cfg.position_timeout_s)
        if at is None:
            self._refuse("no_state", "a frame with no vehicle state at its capture time")
            return
        # the world's up in the camera frame: breaks a planar-twin tie for a far, level pad
        up_c = self.camera.mount.R_bc.T @ (at.R_wb.T @ np.array([0.0, 0.0, 1.0]))
        def detect():
            return self.detector.detect(frame() if callable(frame) else frame, frame_t, up_c=up_c)

        if self._vision_pool is None:
            self._use_pose(now, frame_t, at, detect().pose)
        else:
            self._in_vision = (frame_t, at, self._vision_pool.submit(detect))

    def _collect_vision(self, now: float) -> None:
        """A detection the detector's thread has finished: its pose goes to the loop now."""
        if self._in_vision is None or not self._in_vision[2].done():
            return
        frame_t, at, done = self._in_vision
        self._in_vision = None
        res = done.result()  # an exception in the detector is one here, as it would be stepped by hand
        if now - frame_t > self.cfg.max_pose_age_s:
            self._refuse("late", f"a pose {now - frame_t:.3f} s after its frame's capture (limit "
                                 f"{self.cfg.max_pose_age_s:g} s; the machine is too slow for the detector?)")
            return
        self._use_pose(now, frame_t, at, res.pose)

    def _use_pose(self, now: float, frame_t: float, at, pose) -> None:
        if pose is None:
            return
        self.poses += 1
        if not (np.all(np.isfinite(pose.t_cp)) and np.all(np.isfinite(pose.R_cp)) and np.all(np.isfinite(pose.cov))):
            self._refuse("pose_nonfinite", "a pose with NaN/inf")
            return
        if not getattr(pose, "good", True):
            self._refuse("pose_flagged", "a pose the detector flagged as implausible")
            return
        m = self.camera.mount
        if self.loop.add_vision(frame_t, pose.t_cp, pose.cov[3:, 3:], at.q, at.R_wb, m.R_bc, m.t_bc_m):
            self.fixes += 1
        target_b = m.R_bc @ pose.t_cp + m.t_bc_m  # the pad from the body origin, FRD
        self.link.send_landing_target(now, frame_t, target_b, at.q + at.R_wb @ target_b, self.pad.size_m)

    def _contact(self, st: StateSample) -> bool:
        """Touchdown: the autopilot's land detector says on the ground (EXTENDED_SYS_STATE), or,
        with the simulated boat, the vehicle has reached the simulated deck."""
        if self.loop.procedure.mode != Mode.DESCEND:
            return False
        if self.link.state.landed_state == 1:  # MAV_LANDED_STATE_ON_GROUND
            return True
        truth = self._truth(st.t)
        return truth is not None and st.q[2] - truth[0][2] <= 0.0

    def _truth(self, t: float):
        boat = self.boat
        return boat.pad_pose(t) if boat is not None and hasattr(boat, "pad_pose") and boat.started else None

    def _control(self, now: float, st: StateSample) -> None:
        cfg, link = self.cfg, self.link
        period = 1.0 / cfg.rate_hz
        dt = period if self._last_tick is None else now - self._last_tick
        if dt > 5 * period:
            self._event(f"{now:.2f}: the control loop stalled for {dt:.2f} s (the machine is overloaded?)")
        dt = float(np.clip(dt, 0.2 * period, 5 * period))  # the integrators see the real tick, bounded
        self._last_tick = now
        out = self.loop.tick(now, st.q, st.p, dt, contact=self._contact(st))
        for tr in self.loop.procedure.transitions[self._n_transitions:]:
            self._event(f"{tr.t:.2f}: {tr.frm} -> {tr.to}: {tr.reason}", logging.INFO)
        self._n_transitions = len(self.loop.procedure.transitions)
        self._track(now, st)
        if self.loop.procedure.mode == Mode.TOUCHDOWN:
            if cfg.land_command and not self._land_sent:
                link.send_land(now)
                self._land_sent = True
            if self._touchdown is not None and now - self._touchdown["now"] >= cfg.finish_after_touchdown_s:
                self.finished, self.ended_by = True, "touchdown"
            return
        if not np.all(np.isfinite(out.u)):
            self._refuse("setpoint_nonfinite", "a set-point with NaN/inf (the guidance state is reset)")
            self.loop.horizontal.reset()
            return
        in_control = link.profile.in_control_mode(link.state.custom_mode) if link.state.custom_mode is not None \
            else False
        if in_control != self._control_was:
            name = link.profile.mode_name(link.state.custom_mode) if link.state.custom_mode is not None else "?"
            if link.dry_run:  # nothing is sent, whatever the mode: say so, not "our set-points fly it"
                what = "dry run: our set-points are logged, not sent"
            elif in_control:
                what = "our set-points fly the vehicle"
            else:
                what = f"waiting for {link.profile.control_mode} (set-points stream, the internal model holds)"
            self._event(f"{now:.2f}: autopilot in {name}: {what}", logging.INFO)
            self._control_was = in_control
        if not in_control:
            self.loop.horizontal.reset()
        if cfg.setpoint == "accel":
            link.send_acceleration(out.u, now)
        elif cfg.setpoint == "velocity":
            link.send_velocity(st.p + out.u * cfg.velocity_lead_s, now)
        else:
            link.send_velaccel(self._model_velocity(st.p, out.u, dt), out.u, now)

    def _model_velocity(self, p: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The velocity of the double integrator (1) that the guidance commands: integrated from
        u, relaxed toward the measured velocity (the autopilot's inner loop closes the rest) and
        bounded around it, so it can not wind up when the vehicle does not follow."""
        cfg = self.cfg
        v = p.copy() if self._v_model is None else self._v_model + u * dt
        v += (p - v) * min(dt / cfg.velocity_leak_s, 1.0)
        lead = v - p
        n = float(np.linalg.norm(lead))
        if n > cfg.max_velocity_lead_mps:
            v = p + lead * (cfg.max_velocity_lead_mps / n)
        self._v_model = v
        return v

    def _track(self, now: float, st: StateSample) -> None:
        """The summary's figures: how far the vehicle strays (horizontally) from the straight line
        between where it started and the pad now (the simulated pad with --boat sim, else the
        estimate), and the touchdown against the simulated pad."""
        truth = self._truth(st.t)
        pad_w = truth[0] if truth is not None else (self.loop.estimator.state_at(now)[0]
                                                    if self.loop.estimator.initialised else None)
        if pad_w is not None:  # horizontal: the two-step procedure holds its height, then descends
            a, b, q = self._start_q[:2], np.asarray(pad_w)[:2], st.q[:2]
            ab = b - a
            s = float(np.clip((q - a) @ ab / max(float(ab @ ab), 1e-9), 0.0, 1.0))
            stray = float(np.linalg.norm(q - (a + s * ab)))
            self.max_stray_m = stray if self.max_stray_m is None else max(self.max_stray_m, stray)
        if truth is not None:
            self._descent.append((now, float(truth[1][2] - st.p[2])))  # descent speed relative to the deck
            while self._descent and self._descent[0][0] < now - 0.5:
                self._descent.popleft()
        if self._touchdown is None and self.loop.procedure.mode == Mode.TOUCHDOWN:
            td = {"now": now, "time_s": round(now - self._t0, 3)}
            if truth is not None:  # the error at contact, the fastest descent over its last half second
                td["error_m"] = round(float(np.linalg.norm((st.q - truth[0])[:2])), 4)
                td["speed_mps"] = round(max(v for _, v in self._descent), 3)
            self._touchdown = td

    # -- the run

    def run(self, source=None, max_time_s: float | None = None) -> dict:
        """Pace ``step`` at the control rate until touchdown (+ a moment) or ``max_time_s``;
        ``source``: a frame source read on its own thread (None with the SITL camera)."""
        reader = FrameReader(source) if source is not None else None
        self._vision_pool = ThreadPoolExecutor(1, thread_name_prefix="nestedtag-fly-detector")
        period = 1.0 / self.cfg.rate_hz
        t0 = time.monotonic()
        next_t = t0
        self.start_telemetry(t0)
        try:
            while not self.finished and (max_time_s is None or time.monotonic() - t0 < max_time_s):
                self._collect_vision(time.monotonic())
                # a frame only for a free detector: the newest one waits in the reader until then
                took = reader is not None and self.vision_idle
                ft, frame = reader.take() if took else (None, None)
                try:
                    self.step(time.monotonic(), frame, ft)
                except ConnectionError as exc:  # a send on a link whose far end went away
                    if isinstance(exc, LinkError):
                        raise
                    raise self.link.lost(exc) from None
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    next_t = time.monotonic()  # overran: do not try to catch up with a burst of ticks
                if took and reader.ended and frame is None and not getattr(source, "live", False):
                    self.ended_by = "camera_ended"
                    break  # a file source has run out (and nothing of it is still in the detector)
            if not self.finished and self.ended_by is None:
                self.ended_by = "max_time"
        except KeyboardInterrupt:  # Ctrl-C: the last set-point below, then the summary as on any end
            self.ended_by = "interrupted"
            self._event(f"{time.monotonic():.2f}: interrupted (Ctrl-C)")
        finally:
            self._last_setpoint(time.monotonic())
            # a detection still running finishes on its own; its result is never read
            self._vision_pool.shutdown(wait=False, cancel_futures=True)
            self._vision_pool, self._in_vision = None, None
            if reader is not None and not reader.stop():
                self._event("the camera reader did not stop within 5 s; the capture is left open")
                source.abandoned = True
        return self.summary()

    def _last_setpoint(self, now: float) -> None:
        """fly is ending with the vehicle in our hands (Ctrl-C, --max-time, an error; not after
        touchdown or a disarm): the autopilot would follow our last set-point until its own
        timeout. ArduPilot SITL, Ctrl-C in the descent: the copter went on at about 1 m/s down and
        1.2 m/s sideways for about 4 s (GUID_TIMEOUT 3 s, then its brake), 4.1 m lower. So the last one
        stops it, and in the descent climbs at exit_climb_mps: away from a deck that moves on
        under it, until the autopilot holds."""
        if self.loop is None or self.link.dry_run or self.link.broken or self._touchdown is not None \
                or not self.link.state.armed:  # (a disarm that ended the run is the last one)
            return
        climb = self.loop.procedure.mode == Mode.DESCEND
        v = np.array([0.0, 0.0, self.cfg.exit_climb_mps if climb else 0.0])
        try:
            # sent for 0.3 s, reading the link meanwhile: three sent and the link closed at once
            # never reached ArduPilot SITL (closing a TCP link with its telemetry unread resets it,
            # and the reset took our last bytes with it; a UDP link may lose one anyway)
            start = time.monotonic()
            while True:
                t = now + (time.monotonic() - start)  # on the caller's clock
                self.link.send_velocity(v, t)
                self.link.poll(t)
                if t - now >= 0.3:
                    break
                time.sleep(0.05)
        except Exception as exc:  # the link may be what failed: that error is the one to report
            log.warning("could not send the last set-point (%s)", exc)
            return
        self._event(f"{now:.2f}: fly ends with the vehicle in {self.loop.procedure.mode.value}: last set-point "
                    + (f"climb {self.cfg.exit_climb_mps:g} m/s, no horizontal speed" if climb else "hold (zero velocity)")
                    + ", until the autopilot's own timeout holds it")

    def summary(self) -> dict:
        td = self._touchdown or {}
        link = self.link
        mode = link.profile.mode_name(link.state.custom_mode) if link.profile and link.state.custom_mode is not None \
            else None
        return {
            "landed": self._touchdown is not None, "touchdown_error_m": td.get("error_m"),
            "touchdown_speed_mps": td.get("speed_mps"), "touchdown_time_s": td.get("time_s"),
            "max_stray_m": None if self.max_stray_m is None else round(self.max_stray_m, 3),
            "ended_by": self.ended_by,
            "refused": dict(self.refused), "dry_run": link.dry_run,
            "autopilot": link.profile.name if link.profile else None, "mode": mode,
            "frames": self.frames, "poses": self.poses, "vision_fixes": self.fixes,
            "sent": dict(link.sent), "would_send": dict(link.would_send),
            "transitions": [] if self.loop is None else [tr.__dict__ for tr in self.loop.procedure.transitions],
            "statustext": [t for _, _, t in link.state.statustext],
        }



@dataclass(frozen=True)
class FlightOptions:
    """What ``nestedtag fly`` is asked: where the autopilot is, which camera and boat, how to run."""

    connect: str
    camera: str  # a device, "sim", or a file (a dry run)
    autopilot: str = "auto"
    boat: str | None = None
    dry_run: bool = False
    wait_s: float = 10.0
    max_time_s: float | None = None
    log: str | None = None
    seed: int = 0
    rate_hz: float = 20.0
    setpoint: str = "velaccel"
    deck_alt_m: float = 0.0
    topic: str | None = None  # a bag / MCAP as the camera (a dry run): its image topic
    listen: bool = False  # a network stream pushed to us (RTSP listen)


def fly(opts: FlightOptions, pad: PadSpec, camera: Camera, controller, verifier="default") -> dict:
    """Open everything, wait for the autopilot, fly until touchdown or ``max_time_s``; the summary."""
    import contextlib
    import sys

    from nestedtag.errors import ConfigError
    from nestedtag.sources import Realtime, open_source

    from .autopilot import profile_for
    from .boat import open_boat
    from .sitl import SimBoat, SimCamera

    cfg = FlyConfig(rate_hz=opts.rate_hz, setpoint=opts.setpoint, deck_alt_m=opts.deck_alt_m)
    profile = profile_for(opts.autopilot)
    dry = opts.dry_run
    with contextlib.ExitStack() as stack:
        boat = open_boat(opts.boat, opts.seed)
        if boat is not None:
            stack.callback(boat.close)
        if isinstance(boat, SimBoat):
            boat.check_deck(opts.deck_alt_m)  # before anything flies: a deck out of the vehicle's reach
        sim_camera, source = None, None
        if opts.camera == "sim":
            if not isinstance(boat, SimBoat):
                raise ConfigError("--camera sim renders the pad on the simulated boat: add --boat sim (or "
                                  "sim:SCENARIO)")
            sim_camera = SimCamera(pad, camera, boat, opts.seed)
        else:
            # closed after the reader thread stopped
            src = stack.enter_context(open_source(opts.camera, topic=opts.topic, listen=opts.listen))
            if not src.live:
                if not dry:
                    log.warning("%s is a recording, not a live camera: a dry run (nothing that moves the vehicle is "
                                "sent); fly a vehicle with a live camera or --camera sim", opts.camera)
                dry = True
            source = Realtime(src)
        if opts.log:
            from pathlib import Path

            try:
                log_file = stack.enter_context(open(Path(opts.log), "w", buffering=1))
            except OSError as exc:
                raise ConfigError(f"--log {opts.log}: can't write there ({exc.strerror})") from None
        else:
            log_file = sys.stdout if dry else None
        link = stack.enter_context(MavlinkLink(opts.connect, profile, dry_run=dry, log_file=log_file))
        link.wait_for_autopilot(opts.wait_s)
        loop = FlightLoop(link, pad, camera, controller, cfg, boat, verifier, sim_camera)
        return loop.run(source, opts.max_time_s)
