"""Controller gains, the stability conditions (11), and a small gain designer.

Horizontal law (9)-(10) closes the loop (18) with characteristic polynomial
s^4 + k2 s^3 + k1 s^2 + k4 s + k3 (its companion form is (19)); Routh's
criterion gives (11). The vertical law (42) has poles -k5 and -k6 (proof (43)-(49)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nestedtag.errors import ConfigError

__all__ = ["GainError", "HorizontalGains", "VerticalGains", "design_horizontal", "closed_loop_matrix",
           "PAPER_HORIZONTAL", "PAPER_VERTICAL"]


class GainError(ConfigError):
    """Gains that make the closed loop unstable; the message names the failing inequality."""


@dataclass(frozen=True)
class HorizontalGains:
    """k1..k4 of (9). Refused at construction unless (11) holds."""

    k1: float
    k2: float
    k3: float
    k4: float

    def __post_init__(self) -> None:
        k1, k2, k3, k4 = self.k1, self.k2, self.k3, self.k4
        for name, v in (("k1", k1), ("k2", k2), ("k3", k3), ("k4", k4)):
            if not v > 0:
                raise GainError(f"{name} must be > 0 (Theorem 1 needs k1..k4 in R+), got {v}")
        a = k2 * k1 - k4
        if not a > 0:
            raise GainError(f"gains violate (11): k2*k1 - k4 = {k2:g}*{k1:g} - {k4:g} = {a:g} must be > 0")
        b = a * k4 - k2**2 * k3
        if not b > 0:
            raise GainError(
                f"gains violate (11): (k2*k1 - k4)*k4 - k2^2*k3 = {a:g}*{k4:g} - {k2:g}^2*{k3:g} = {b:g} "
                "must be > 0"
            )

    @property
    def poles(self) -> np.ndarray:
        return np.roots([1.0, self.k2, self.k1, self.k4, self.k3])


@dataclass(frozen=True)
class VerticalGains:
    """k5, k6 of (42): closed-loop poles -k5 (height) and -k6 (the h_z loop (49))."""

    k5: float
    k6: float

    def __post_init__(self) -> None:
        for name, v in (("k5", self.k5), ("k6", self.k6)):
            if not v > 0:
                raise GainError(f"{name} must be > 0 (Theorem 2 needs k5, k6 in R+), got {v}")


PAPER_HORIZONTAL = HorizontalGains(2.0, 2.0, 0.5, 1.0)  # section IV-B
PAPER_VERTICAL = VerticalGains(1.0, 10.0)


def closed_loop_matrix(g: HorizontalGains) -> np.ndarray:
    """A_c of (18), state (q, p, q_hat, p_hat) of one axis."""
    return np.array([[0, 1, 0, 0], [-g.k1, -g.k2, -g.k3, -g.k4], [0, 0, 0, 1], [1, 0, 0, 0]], float)


def design_horizontal(poles=None, bandwidth_rad_s: float | None = None) -> HorizontalGains:
    """Gains whose closed loop (18) has the given poles (conjugate pairs, negative real parts),
    or four poles at -bandwidth (critically damped). Returns gains that satisfy (11)."""
    if poles is None:
        if bandwidth_rad_s is None or bandwidth_rad_s <= 0:
            raise GainError("give four poles or a bandwidth > 0 rad/s")
        poles = [-bandwidth_rad_s] * 4
    poles = np.asarray(poles, complex)
    if poles.size != 4 or np.any(poles.real >= 0):
        raise GainError(f"need 4 poles with negative real parts, got {poles.tolist()}")
    c = np.poly(poles)
    if np.abs(c.imag).max() > 1e-9:
        raise GainError("complex poles must come in conjugate pairs")
    _, a3, a2, a1, a0 = c.real  # s^4 + k2 s^3 + k1 s^2 + k4 s + k3
    return HorizontalGains(k1=a2, k2=a3, k3=a0, k4=a1)
