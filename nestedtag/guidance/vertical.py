"""Vertical regulation (42), in the cascade form of its proof (43)-(49), with limits.

(42): u_z = -k5 e_z' - k6 (k5 e_z + p_z - qd_z') + qd_z''. With the relative-velocity
reference v_ref = -k5 e_z, h_z = e_z' - v_ref (43), and since v_ref' = -k5 e_z' it reads
u_z = -k6 (e_z' - v_ref) + v_ref' + qd_z'': identical to (42) while v_ref is not limited
(h_z' = -k6 h_z, (49); poles -k5, -k6), and with v_ref limited (v_ref' = 0) it holds the
limit exactly. That lets a real drone bound its descent rate (a 10 m
start with k5 = 1 would otherwise ask for 10 m/s) and brake along a profile
sqrt(v_td^2 + 2 a e_z) to its touchdown speed.
PD form (50): the deck's vertical motion unknown (qd_z' = qd_z'' = 0); the caller chooses it
by passing e_z_dot = p_z (``GuidanceConfig.deck_motion = False``). The guidance loop passes
deck_acc = 0: its target estimator's model is constant velocity (a caller that measures the
deck's acceleration, a deck IMU say, passes it, and (42) is complete).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gains import VerticalGains

__all__ = ["VerticalController"]


@dataclass
class VerticalController:
    gains: VerticalGains
    max_descent_mps: float = 1.0
    max_climb_mps: float = 1.5
    touchdown_speed_mps: float = 0.35  # descent rate at contact
    brake_mps2: float = 0.8  # descent-rate limit sqrt(v_td^2 + 2 a h): a gentle braking profile
    max_accel_mps2: float = 3.0

    def step(self, e_z: float, e_z_dot: float, target_e_z: float = 0.0, max_descent: float | None = None,
             deck_acc: float = 0.0) -> float:
        """Vertical acceleration command (m/s^2) to bring the relative height e_z (40) to target_e_z.

        e_z_dot: relative vertical velocity p_z - qd_z' (41). max_descent overrides the limit
        (0 holds the height: the procedure uses it when the pad is lost). deck_acc: qd_z''.
        """
        g = self.gains
        v_free = -g.k5 * (e_z - target_e_z)  # (43) with h_z = 0
        limit = self.max_descent_mps if max_descent is None else max_descent
        # brake toward the deck: reach it at touchdown_speed, never faster than the profile
        limit = min(limit, float(np.sqrt(self.touchdown_speed_mps**2 + 2 * self.brake_mps2 * max(e_z, 0.0))))
        v_ref = float(np.clip(v_free, -limit, self.max_climb_mps))
        v_ref_dot = -g.k5 * e_z_dot if v_ref == v_free else 0.0
        u = -g.k6 * (e_z_dot - v_ref) + v_ref_dot + deck_acc  # (42)
        return float(np.clip(u, -self.max_accel_mps2, self.max_accel_mps2))
