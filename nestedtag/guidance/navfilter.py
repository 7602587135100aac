"""A complementary filter on the UAV's own navigation position.

The pad's world position from vision is q_d = tau_c + q (Algorithm 1 step 4), and
the controller's error is e = q - q_d (7): the UAV's position q enters twice, at
the frame's capture time and at the control tick. A slowly wandering navigation
bias cancels between the two; per-sample noise does not, it goes straight into e
and, through the estimator, into the deck's vertical velocity. Measured in the
rough-sea campaign (synthetic vision, 200 runs): with 3 cm of white position noise
per 20 Hz tick, 89 % landed within 10 cm and touchdowns reached 1.03 m/s; with
the noise switched off, 98.5 % and 0.35 m/s.

The filter blends the integrated velocity (smooth) with the position (unbiased):

    q_s <- q_s + dt p + (dt / tau) (q - (q_s + dt p))

so noise above 1/tau is averaged out while the bias, below it, is followed. Both
uses of q (the vision fix at its capture time, and the error now) read the same
filtered track, so what is left of the bias still cancels. An autopilot whose
position output is already smooth loses nothing: the filter then follows it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["NavFilter"]


@dataclass
class NavFilter:
    """tau_s: blend time constant (0 passes the position through); history_s: how far back a
    vision fix's capture time may reach for the filter's correction."""

    tau_s: float = 1.0
    history_s: float = 2.0
    _q: np.ndarray | None = field(default=None, init=False, repr=False)
    _hist: deque = field(default_factory=deque, init=False, repr=False)

    def update(self, t: float, q_nav: np.ndarray, p_nav: np.ndarray, dt: float) -> np.ndarray:
        """The filtered position at tick t from the navigation position and velocity."""
        q_nav = np.asarray(q_nav, float)
        if self._q is None or self.tau_s <= 0:
            self._q = q_nav.copy()
        else:
            pred = self._q + dt * np.asarray(p_nav, float)
            self._q = pred + min(dt / self.tau_s, 1.0) * (q_nav - pred)
        self._hist.append((t, self._q - q_nav))
        while self._hist and self._hist[0][0] < t - self.history_s:
            self._hist.popleft()
        return self._q.copy()

    def correction_at(self, t: float) -> np.ndarray:
        """filtered - raw position at the tick nearest t (zero before the first tick)."""
        if not self._hist:
            return np.zeros(3)
        best = min(self._hist, key=lambda h: abs(h[0] - t))
        return best[1].copy()
