"""The vehicles: a multirotor as the double integrator (1) with drag, lag and limits, and
the boat (2) at constant velocity with wave heave, roll and pitch.

World W: x east, y north, z up (the paper's q_z is height).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nestedtag.geometry.frames import rotation_x, rotation_y, rotation_z

__all__ = ["Multirotor", "Boat", "Wind"]

G = 9.81


@dataclass
class Wind:
    """Mean wind plus gusts (first-order Gauss-Markov per axis), m/s, world frame."""

    mean_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gust_std_mps: float = 0.0
    gust_tau_s: float = 2.0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def __post_init__(self) -> None:
        self.gust = np.zeros(3)

    def step(self, dt: float) -> np.ndarray:
        if self.gust_std_mps > 0:
            a = np.exp(-dt / self.gust_tau_s)
            self.gust = a * self.gust + np.sqrt(1 - a * a) * self.gust_std_mps * self.rng.normal(size=3)
            self.gust[2] *= 0.3  # vertical gusts are weaker
        return np.asarray(self.mean_mps, float) + self.gust


@dataclass
class Multirotor:
    """(1): q' = p, p' = u, with first-order actuator lag, an acceleration limit, and linear
    drag toward the air velocity (what makes wind a disturbance the internal model rejects)."""

    q: np.ndarray
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lag_s: float = 0.08
    max_accel_mps2: float = 6.0
    drag_per_s: float = 0.25
    yaw_rad: float = 0.0  # NED yaw: nose north, so the image's wide axis (body y) lies along an eastward track

    def __post_init__(self) -> None:
        self.q = np.asarray(self.q, float).copy()
        self.p = np.asarray(self.p, float).copy()
        self.a = np.zeros(3)  # achieved acceleration from thrust (without gravity and drag)

    def step(self, u_cmd: np.ndarray, wind: np.ndarray, dt: float) -> None:
        u = np.asarray(u_cmd, float)
        n = np.linalg.norm(u)
        if n > self.max_accel_mps2:
            u = u * self.max_accel_mps2 / n
        self.a += (u - self.a) * (1 - np.exp(-dt / self.lag_s))
        acc = self.a + self.drag_per_s * (wind - self.p)
        self.q = self.q + self.p * dt + 0.5 * acc * dt * dt
        self.p = self.p + acc * dt

    def attitude(self) -> np.ndarray:
        """R_wb (body FRD -> world ENU): thrust along -z_b makes the achieved acceleration."""
        return attitude_from_accel(self.a, self.yaw_rad)


def attitude_from_accel(a_w: np.ndarray, yaw_ned_rad: float) -> np.ndarray:
    """R_wb whose -z_b points along the specific force a + g (world ENU), nose at yaw_ned_rad."""
    f = np.asarray(a_w, float) + np.array([0.0, 0.0, G])
    zb = -f / np.linalg.norm(f)  # body down, in ENU
    # nose direction from NED yaw (0 = north, pi/2 = east), in ENU
    fwd = np.array([np.sin(yaw_ned_rad), np.cos(yaw_ned_rad), 0.0])
    yb = np.cross(zb, fwd)
    yb /= np.linalg.norm(yb)
    xb = np.cross(yb, zb)
    return np.column_stack([xb, yb, zb])


@dataclass
class Boat:
    """(2): constant velocity, plus heave, roll and pitch from waves. The pad sits on the deck
    at ``deck_height_m``, its x along the boat's heading, z up."""

    q0: np.ndarray
    v: np.ndarray
    heave_amp_m: float = 0.0
    heave_period_s: float = 6.0
    roll_amp_deg: float = 0.0
    pitch_amp_deg: float = 0.0
    phase: np.ndarray = field(default_factory=lambda: np.zeros(3))
    deck_height_m: float = 0.5

    def pad_pose(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position (3,), velocity (3,), R_wp) of the pad centre at time t."""
        w = 2 * np.pi / self.heave_period_s
        z = self.heave_amp_m * np.sin(w * t + self.phase[0])
        vz = self.heave_amp_m * w * np.cos(w * t + self.phase[0])
        pos = np.asarray(self.q0, float) + np.asarray(self.v, float) * t + [0, 0, self.deck_height_m + z]
        vel = np.asarray(self.v, float) + [0, 0, vz]
        roll = np.radians(self.roll_amp_deg) * np.sin(w * 0.83 * t + self.phase[1])
        pitch = np.radians(self.pitch_amp_deg) * np.sin(w * 1.17 * t + self.phase[2])
        heading = np.arctan2(self.v[1], self.v[0]) if np.linalg.norm(self.v[:2]) > 1e-6 else 0.0
        return pos, vel, rotation_z(heading) @ rotation_y(pitch) @ rotation_x(roll)
