"""Scenarios for ``nestedtag land --sim``: the world of one simulated landing (boat, sea, wind, sensors)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from nestedtag.errors import ConfigError, check_non_negative, check_positive, check_range

__all__ = ["Scenario", "SCENARIOS", "get_scenario", "randomized"]


@dataclass(frozen=True)
class Scenario:
    """The world of one simulated landing. Positions relative to the boat's pad at t = 0."""

    name: str
    boat_velocity_mps: tuple = (1.2, 0.0, 0.0)  # section IV-B: 1.2 m/s
    start_rel_m: tuple = (-9.0, -6.0, 8.0)  # UAV minus pad at t = 0 (a start like Fig. 5)
    duration_s: float = 60.0
    control_rate_hz: float = 20.0  # section IV-B
    boat_gps_std_m: float = 0.4  # section III-A
    boat_gps_rate_hz: float = 1.0
    boat_gps_latency_s: float = 0.25
    uav_nav_std_m: float = 0.03  # the UAV's own position (GPS/INS) noise per tick
    uav_nav_drift_mps: float = 0.02  # and its slowly wandering bias
    wind_mean_mps: tuple = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0
    heave_amp_m: float = 0.0
    roll_amp_deg: float = 0.0
    pitch_amp_deg: float = 0.0
    drop_frame_prob: float = 0.0
    blur_prob: float = 0.0
    detect_latency_s: float = 0.03
    camera_in_loop: bool = True
    randomize: bool = False  # campaigns: draw wind direction, wave phases and the start per seed
    uav_lag_s: float = 0.08  # commanded -> achieved acceleration (a real autopilot's loops: 0.3-0.5 s)
    uav_max_accel_mps2: float = 6.0

    def __post_init__(self) -> None:
        for name in ("boat_velocity_mps", "start_rel_m", "wind_mean_mps"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ConfigError(f"Scenario.{name} must be 3 finite numbers, got {getattr(self, name)!r}")
        if not self.start_rel_m[2] > 0:
            raise ConfigError(f"Scenario.start_rel_m: the UAV must start above the deck, got height "
                              f"{self.start_rel_m[2]}")
        check_positive("Scenario", duration_s=self.duration_s, control_rate_hz=self.control_rate_hz,
                       uav_lag_s=self.uav_lag_s, uav_max_accel_mps2=self.uav_max_accel_mps2,
                       boat_gps_std_m=self.boat_gps_std_m, boat_gps_rate_hz=self.boat_gps_rate_hz)
        check_non_negative("Scenario", boat_gps_latency_s=self.boat_gps_latency_s, uav_nav_std_m=self.uav_nav_std_m,
                           uav_nav_drift_mps=self.uav_nav_drift_mps, gust_std_mps=self.gust_std_mps,
                           heave_amp_m=self.heave_amp_m, roll_amp_deg=self.roll_amp_deg,
                           pitch_amp_deg=self.pitch_amp_deg, detect_latency_s=self.detect_latency_s)
        for name in ("drop_frame_prob", "blur_prob"):
            check_range("Scenario", name, getattr(self, name), 0.0, 1.0)


SCENARIOS = {
    "paper": Scenario("paper"),
    "calm": Scenario("calm", boat_velocity_mps=(0.0, 0.0, 0.0)),
    # the vehicle as an autopilot flies it (ArduPilot SITL's GUIDED: 0.4 s lag, 2.5 m/s^2), the paper's boat
    "autopilot": Scenario("autopilot", uav_lag_s=0.4, uav_max_accel_mps2=2.5),
    "rough": Scenario("rough", wind_mean_mps=(3.0, 1.0, 0.0), gust_std_mps=2.0, heave_amp_m=0.3,
                      roll_amp_deg=4.0, pitch_amp_deg=3.0, drop_frame_prob=0.10, blur_prob=0.3),
}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}") from None


def randomized(s: Scenario, rng: np.random.Generator) -> Scenario:
    """A campaign draw: wind direction and gust level, start position, wave phases (via the seed)."""
    ang = rng.uniform(0, 2 * np.pi)
    speed = float(np.linalg.norm(s.wind_mean_mps)) * rng.uniform(0.5, 1.2)
    r = rng.uniform(6, 12)
    a = rng.uniform(0, 2 * np.pi)
    return replace(s, wind_mean_mps=(speed * np.cos(ang), speed * np.sin(ang), 0.0),
                   start_rel_m=(r * np.cos(a), r * np.sin(a), rng.uniform(6, 10)))


