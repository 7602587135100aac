"""Target estimator: the boat's pad position and velocity from GPS and vision.

A constant-velocity Kalman filter per axis group (x, y, z), fed with
- boat GPS (section III-A: 1 Hz, about 0.4 m), and
- vision, q_d = tau_c + q (Algorithm 1 step 4) at frame rate once the pad is seen.

Every measurement carries its capture time. A measurement older than the
filter's time (latency: a GPS fix that took 300 ms over the radio, a frame the
detector took 30 ms on) is fused where it belongs: the filter rewinds to the
last checkpoint before it and replays the later measurements. Measurements
whose Mahalanobis distance exceeds the gate are rejected and counted.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from nestedtag.errors import ConfigError, check_positive

__all__ = ["TargetEstimator", "EstimatorConfig", "Measurement"]


@dataclass(frozen=True)
class EstimatorConfig:
    """accel_psd: white-acceleration spectral density of the boat (m^2/s^3), horizontal and vertical.
    gate_chi2: Mahalanobis gate (3 dof: 16.3 keeps 99.9 %). history_s: how late a measurement may be."""

    accel_psd_xy: float = 0.05
    accel_psd_z: float = 0.02  # heave: waves move the deck up and down far faster than the boat turns
    init_pos_std_m: float = 5.0
    init_vel_std_mps: float = 3.0
    gate_chi2: float = 16.3
    history_s: float = 2.0
    vision_reset_after: int = 5  # this many vision fixes in a row gated out: trust vision, re-seed

    def __post_init__(self) -> None:
        check_positive("EstimatorConfig", accel_psd_xy=self.accel_psd_xy, accel_psd_z=self.accel_psd_z,
                       init_pos_std_m=self.init_pos_std_m, init_vel_std_mps=self.init_vel_std_mps,
                       gate_chi2=self.gate_chi2, history_s=self.history_s)
        if not (isinstance(self.vision_reset_after, int) and self.vision_reset_after >= 1):
            raise ConfigError(f"EstimatorConfig.vision_reset_after must be an integer >= 1, got "
                              f"{self.vision_reset_after!r}")


@dataclass(frozen=True)
class Measurement:
    """A position of the pad (world, m) taken at time t (s), with covariance (3, 3)."""

    t: float
    z: np.ndarray
    R: np.ndarray
    source: str  # "gps" or "vision"


@dataclass
class _Checkpoint:
    t: float
    x: np.ndarray
    P: np.ndarray


@dataclass
class TargetEstimator:
    config: EstimatorConfig = field(default_factory=EstimatorConfig)

    def __post_init__(self) -> None:
        self.x: np.ndarray | None = None  # (6,) position (3), velocity (3)
        self.P: np.ndarray | None = None
        self.t: float | None = None
        self._log: list[Measurement] = []  # fused measurements in time order, within history_s
        self._checkpoints: list[_Checkpoint] = []  # state just before each logged measurement
        self.rejected = {"gps": 0, "vision": 0}
        self.nonfinite = 0
        self.resets = 0
        self._vision_misses = 0
        self.last_vision_t: float | None = None

    # -- model

    def _Q(self, dt: float) -> np.ndarray:
        Q = np.zeros((6, 6))
        for i, q in ((0, self.config.accel_psd_xy), (1, self.config.accel_psd_xy), (2, self.config.accel_psd_z)):
            Q[i, i] = q * dt**3 / 3
            Q[i, i + 3] = Q[i + 3, i] = q * dt**2 / 2
            Q[i + 3, i + 3] = q * dt
        return Q

    def _predict(self, x, P, dt):
        if dt <= 0:
            return x, P
        F = np.eye(6)
        F[:3, 3:] = dt * np.eye(3)
        return F @ x, F @ P @ F.T + self._Q(dt)

    def _update(self, x, P, m: Measurement):
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        y = m.z - x[:3]
        S = P[:3, :3] + m.R
        d2 = float(y @ np.linalg.solve(S, y))
        if d2 > self.config.gate_chi2:
            return x, P, False
        K = P[:, :3] @ np.linalg.inv(S)
        x = x + K @ y
        P = (np.eye(6) - K @ H) @ P
        return x, 0.5 * (P + P.T), True

    # -- public

    def add(self, m: Measurement) -> bool:
        """Fuse a measurement (in or out of time order). Returns False if gated out, too old, or
        not finite (NaN would pass the gate: ``NaN > gate`` is false)."""
        if not (np.isfinite(m.t) and np.all(np.isfinite(m.z)) and np.all(np.isfinite(m.R))):
            self.nonfinite += 1
            return False
        if self.x is None:
            c = self.config
            self.x = np.concatenate([m.z, np.zeros(3)])
            self.P = np.diag([c.init_pos_std_m**2] * 3 + [c.init_vel_std_mps**2] * 3)
            self.P[:3, :3] = np.maximum(self.P[:3, :3], m.R)
            self.t = m.t
            self._log = [m]
            self._checkpoints = [_Checkpoint(m.t, self.x.copy(), self.P.copy())]
            if m.source == "vision":
                self.last_vision_t = m.t
            return True
        if m.t < self.t - self.config.history_s:
            return False
        k = bisect.bisect_right([q.t for q in self._log], m.t)
        if k == 0:
            return False  # older than anything kept
        # rewind to the state just after log[k-1]'s checkpoint and replay
        cp = self._checkpoints[k - 1]
        x, P, t = cp.x.copy(), cp.P.copy(), cp.t
        replay = [self._log[k - 1]] + [m] + self._log[k:]
        new_log, new_cps = self._log[:k - 1], self._checkpoints[:k - 1]
        accepted_m = False
        for j, q in enumerate(replay):
            x, P = self._predict(x, P, q.t - t)
            t = q.t
            new_cps.append(_Checkpoint(t, x.copy(), P.copy()))
            x2, P2, ok = self._update(x, P, q)
            if q is m:
                accepted_m = ok
                if not ok:
                    new_cps.pop()
                    self.rejected[m.source] += 1
                    continue
            new_log.append(q)
            x, P = x2, P2
        self._log, self._checkpoints = new_log, new_cps
        self.x, self.P, self.t = x, P, max(t, self.t)
        horizon = self.t - self.config.history_s
        while len(self._log) > 1 and self._log[0].t < horizon:
            self._log.pop(0)
            self._checkpoints.pop(0)
        if m.source == "vision":
            self._vision_misses = 0 if accepted_m else self._vision_misses + 1
            if self._vision_misses >= self.config.vision_reset_after:
                # a GPS-only estimate that disagrees with several consistent vision fixes is the
                # one that is wrong (GPS bias, a bad first fix): re-seed the position from vision
                self._reseed(m)
                accepted_m = True
        if accepted_m and m.source == "vision":
            self.last_vision_t = m.t if self.last_vision_t is None else max(self.last_vision_t, m.t)
        return accepted_m

    def _reseed(self, m: Measurement) -> None:
        x, P = self._predict(self.x, self.P, m.t - self.t)
        x[:3] = m.z
        P[:3, :] = 0.0
        P[:, :3] = 0.0
        P[:3, :3] = m.R + np.eye(3) * 0.05**2
        self.x, self.P, self.t = x, P, max(self.t, m.t)
        self._log = [m]
        self._checkpoints = [_Checkpoint(m.t, x.copy(), P.copy())]
        self._vision_misses = 0
        self.resets += 1

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted (position (3,), velocity (3,)) at time t (s)."""
        if self.x is None:
            raise RuntimeError("no measurement fused yet")
        x, _ = self._predict(self.x, self.P, t - self.t)
        return x[:3].copy(), x[3:].copy()

    @property
    def initialised(self) -> bool:
        return self.x is not None

    def position_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.P[:3, :3]))
