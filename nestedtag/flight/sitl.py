"""Software in the loop: a simulated boat and camera around a real flight stack.

``nestedtag fly --camera sim --boat sim[:SCENARIO]`` flies the autopilot (ArduPilot or PX4
SITL, or a real vehicle on a field with a virtual pad) while the pad lives on the
simulator's boat (:class:`nestedtag.sim.vehicles.Boat`, the scenario's speed and sea):

- :class:`SimBoat` places the boat ``start_rel_m`` from where the vehicle is when the flight
  starts (as ``nestedtag land --sim`` does), its deck at ``--deck-alt``, and sends its GPS
  fixes (the scenario's rate, noise and latency) in the local frame;
- :class:`SimCamera` renders the pad as the camera of the vehicle *the autopilot reports*
  sees it: its LOCAL_POSITION_NED and ATTITUDE (interpolated to the frame's time) and the
  camera mount from the camera file.

So the autopilot's own estimator and controllers, our renderer, detector and guidance close
the loop together. docs/sitl.md says how to run it against ArduPilot or PX4 SITL.
"""

from __future__ import annotations

import numpy as np

from nestedtag.errors import ConfigError
from nestedtag.geometry.camera import Camera
from nestedtag.geometry.frames import pad_in_camera
from nestedtag.pad import PadSpec
from nestedtag.scene.backgrounds import water_background
from nestedtag.scene.render import render_pad, warm_textures
from nestedtag.sim.scenarios import Scenario, get_scenario
from nestedtag.sim.vehicles import Boat

from .clock import StateSample

__all__ = ["SimBoat", "SimCamera", "parse_sim_boat"]

GROUND_CLEARANCE_M = 0.1  # a heaving deck's troughs stay this far above the ground (check_deck)


def parse_sim_boat(spec: str) -> Scenario:
    """``sim`` or ``sim:SCENARIO`` -> the scenario (default ``paper``)."""
    _, _, name = spec.partition(":")
    return get_scenario(name or "paper")


class SimBoat:
    """The simulator's boat for a real flight; ``start`` places it, then it moves on our clock."""

    def __init__(self, scenario: Scenario, seed: int = 0) -> None:
        self.scenario = scenario
        self.rng = np.random.default_rng(seed)
        self.boat: Boat | None = None
        self.t0: float | None = None
        self._next_fix = 0.0
        self._pending: list[tuple[float, float, np.ndarray]] = []  # (arrival, capture, xy)

    @property
    def started(self) -> bool:
        return self.boat is not None

    def check_deck(self, deck_alt_m: float) -> None:
        """Refuse a deck whose wave troughs reach the ground (ConfigError).

        The autopilot's simulator (or the field under a real vehicle) has its ground flat at the
        home altitude, local z = 0, and knows nothing of our boat. A deck that heaves below it is
        out of the vehicle's reach: the vehicle lands on that ground first, off the deck, while
        the boat sails on. Against ArduPilot SITL with ``sim:rough`` (heave 0.3 m) at
        ``--deck-alt 0`` it hit the ground 0.25 m above a trough, our guidance chased the boat
        along the ground until ArduPilot's land detector spoke 1.5 s later, and the touchdown
        was 1.8 m off the pad; at ``--deck-alt 0.5``, 0.5 cm (docs/sitl.md)."""
        heave = self.scenario.heave_amp_m
        if heave > 0 and deck_alt_m - heave < GROUND_CLEARANCE_M:
            need = np.ceil((heave + GROUND_CLEARANCE_M) * 10 - 1e-9) / 10
            raise ConfigError(
                f"--boat sim:{self.scenario.name} heaves its deck +-{heave:g} m about --deck-alt {deck_alt_m:g} m, "
                "so its troughs reach the ground (the home altitude), which the vehicle would hit first, off the "
                f"deck: raise the deck with --deck-alt {need:g} or more")

    def start(self, t0: float, vehicle_q_enu: np.ndarray, deck_alt_m: float) -> None:
        s = self.scenario
        phase = self.rng.uniform(0, 2 * np.pi, 3) if s.heave_amp_m or s.roll_amp_deg or s.pitch_amp_deg else np.zeros(3)
        boat = Boat(np.zeros(3), np.array(s.boat_velocity_mps, float), s.heave_amp_m, roll_amp_deg=s.roll_amp_deg,
                    pitch_amp_deg=s.pitch_amp_deg, phase=phase)
        pad0 = np.asarray(vehicle_q_enu, float) - np.array(s.start_rel_m, float)
        boat.q0 = np.array([pad0[0], pad0[1], deck_alt_m - boat.deck_height_m])
        self.boat, self.t0 = boat, t0
        self._next_fix = t0

    def pad_pose(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, R_wp) of the pad at ``now`` (our clock), world ENU."""
        return self.boat.pad_pose(now - self.t0)

    def poll(self, link, now: float, latency_s: float) -> list[tuple[float, np.ndarray]]:
        """GPS fixes that have arrived by ``now``: [(capture time, xy)] (the scenario's latency)."""
        if not self.started:
            return []
        s = self.scenario
        while self._next_fix <= now:
            xy = self.pad_pose(self._next_fix)[0][:2] + s.boat_gps_std_m * self.rng.normal(size=2)
            self._pending.append((self._next_fix + s.boat_gps_latency_s, self._next_fix, xy))
            self._next_fix += 1.0 / s.boat_gps_rate_hz
        out = [(tc, xy) for ta, tc, xy in self._pending if ta <= now]
        self._pending = [p for p in self._pending if p[0] > now]
        return out

    def close(self) -> None:
        pass


class SimCamera:
    """Frames of the pad on a :class:`SimBoat`, seen from the reported vehicle pose."""

    def __init__(self, pad: PadSpec, camera: Camera, boat: SimBoat, seed: int = 0) -> None:
        if not isinstance(boat, SimBoat):
            raise ConfigError("--camera sim renders the simulated boat: give --boat sim (or sim:SCENARIO)")
        self.pad, self.camera, self.boat = pad, camera, boat
        self.background = water_background(camera.height, camera.width, np.random.default_rng(seed + 2))
        warm_textures(pad)  # now, not when the camera first comes close to the deck in flight
        self.frames = 0

    def capture(self, state: StateSample) -> np.ndarray | None:
        """The frame at ``state.t``; None while the boat is not placed or the pad is behind the camera."""
        draw = self.shot(state)
        return None if draw is None else draw()

    def shot(self, state: StateSample):
        """The frame at ``state.t`` to draw: a call that renders it (close to the deck that takes
        up to 0.4 s, so ``fly`` draws it on the detector's thread), or None as for ``capture``."""
        if not self.boat.started:
            return None
        pad_w, _, R_wp = self.boat.pad_pose(state.t)
        m = self.camera.mount
        R_cp, t_cp = pad_in_camera(state.q, state.R_wb, m.R_bc, m.t_bc_m, pad_w, R_wp)
        if t_cp[2] <= 0.05:
            return None
        self.frames += 1
        return lambda: render_pad(self.pad, self.camera, R_cp, t_cp, self.background, supersample=1).image
