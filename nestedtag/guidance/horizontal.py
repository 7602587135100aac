"""Horizontal tracking, the internal-model law (9)-(10) and its PI form (24).

Translation-invariant form (our change, documented in docs/guidance.md): the
first term uses the error e = q - q_d (7) where (9) has the absolute position q.
The closed loop has the same polynomial s^4 + k2 s^3 + k1 s^2 + k4 s + k3, but
the command no longer depends on where the world origin is (with (9) as
printed the internal model must first integrate away k1 q_d, a huge transient
for a boat far from the origin).

Per axis, with internal-model states (q_hat, p_hat):
    u = -k1 e - k2 p - k3 q_hat - k4 p_hat,   q_hat' = p_hat,  p_hat' = e      (9), (10)
PI form (24): G1 = 0, so q_hat stays 0 and u = -k1 e - k2 p - k4 * integral(e).
Anti-windup: the internal model does not integrate while the acceleration
command is saturated in the direction the integration would push it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gains import GainError, HorizontalGains

__all__ = ["HorizontalController"]


@dataclass
class HorizontalController:
    gains: HorizontalGains
    form: str = "internal-model"  # or "pi" (24)
    max_accel_mps2: float = 4.0

    def __post_init__(self) -> None:
        if self.form not in ("internal-model", "pi"):
            raise GainError(f"form must be 'internal-model' or 'pi', got {self.form!r}")
        if self.form == "pi":
            g = self.gains
            if not g.k2 * g.k1 - g.k4 > 0:
                raise GainError(f"PI form (24) needs k2*k1 - k4 > 0 (s^3 + k2 s^2 + k1 s + k4), got "
                                f"{g.k2 * g.k1 - g.k4:g}")
        self.reset()

    def reset(self) -> None:
        self.q_hat = np.zeros(2)
        self.p_hat = np.zeros(2)

    def step(self, e: np.ndarray, p: np.ndarray, dt: float) -> np.ndarray:
        """Acceleration command (2,) m/s^2 from error e = q - q_d (2,) and UAV velocity p (2,)."""
        g = self.gains
        e = np.asarray(e, float)
        p = np.asarray(p, float)
        u = -g.k1 * e - g.k2 * p - g.k3 * self.q_hat - g.k4 * self.p_hat  # (9)
        norm = float(np.linalg.norm(u))
        saturated = norm > self.max_accel_mps2
        u_out = u * (self.max_accel_mps2 / norm) if saturated else u
        # integrate (10) unless saturated and the integration would push u further out
        d_p_hat = e
        d_q_hat = self.p_hat if self.form == "internal-model" else np.zeros(2)
        if saturated:
            du = -g.k3 * d_q_hat - g.k4 * d_p_hat  # du/dt from the internal model
            if float(du @ u) > 0:
                return u_out
        self.q_hat = self.q_hat + dt * d_q_hat
        self.p_hat = self.p_hat + dt * d_p_hat
        return u_out
