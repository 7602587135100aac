"""The guidance loop shared by the simulator and a real flight (``nestedtag fly``).

Inputs arrive as they happen (each with its capture time): boat GPS fixes, vision
poses of the pad, the UAV's own navigation state. Every control tick (20 Hz)
``tick`` runs the estimator, the procedure (Fig. 1) and the controllers (9), (42),
and returns the acceleration command in the world frame (ENU).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nestedtag.errors import ConfigError, check_choice, check_non_negative, check_positive
from nestedtag.geometry.frames import pad_position_in_world

from .estimator import EstimatorConfig, Measurement, TargetEstimator
from .gains import HorizontalGains, VerticalGains
from .horizontal import HorizontalController
from .navfilter import NavFilter
from .procedure import Mode, Procedure, ProcedureConfig, Setpoint
from .vertical import VerticalController

__all__ = ["GuidanceConfig", "GuidanceLoop", "TickOutput"]


@dataclass(frozen=True)
class GuidanceConfig:
    horizontal: HorizontalGains
    vertical: VerticalGains
    form: str = "internal-model"
    max_accel_mps2: float = 4.0
    max_descent_mps: float = 1.0
    touchdown_speed_mps: float = 0.35
    deck_motion: bool = True  # (42) with the estimated deck velocity; False: the PD form (50)
    procedure: ProcedureConfig = field(default_factory=ProcedureConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    vision_floor_m: float = 0.01  # added to every vision fix's std: calibration, lever arm, timing
    vision_range_frac: float = 0.005  # plus this share of the range (attitude error x range)
    nav_filter_s: float = 1.0  # complementary filter on the UAV's position (navfilter.py); 0 = off

    def __post_init__(self) -> None:
        if not isinstance(self.horizontal, HorizontalGains) or not isinstance(self.vertical, VerticalGains):
            raise ConfigError("GuidanceConfig needs HorizontalGains and VerticalGains (nestedtag.guidance.gains)")
        check_choice("GuidanceConfig", "form", self.form, ("internal-model", "pi"))
        check_positive("GuidanceConfig", max_accel_mps2=self.max_accel_mps2, max_descent_mps=self.max_descent_mps,
                       touchdown_speed_mps=self.touchdown_speed_mps)
        check_non_negative("GuidanceConfig", vision_floor_m=self.vision_floor_m,
                           vision_range_frac=self.vision_range_frac, nav_filter_s=self.nav_filter_s)


@dataclass(frozen=True)
class TickOutput:
    u: np.ndarray  # (3,) acceleration command, world ENU, m/s^2
    mode: Mode
    horiz_err_m: float
    rel_height_m: float
    setpoint: Setpoint | None  # None until the estimator has a first fix


class GuidanceLoop:
    def __init__(self, config: GuidanceConfig, track_height_m: float, deck_altitude_m: float) -> None:
        """track_height_m: relative height of step 1; deck_altitude_m: the deck's altitude
        in the UAV's own altitude reference (step 1 holds its height above it)."""
        self.config = config
        self.estimator = TargetEstimator(config.estimator)
        self.procedure = Procedure(config.procedure, track_height_m=track_height_m)
        self.horizontal = HorizontalController(config.horizontal, config.form, config.max_accel_mps2)
        self.vertical = VerticalController(config.vertical, max_descent_mps=config.max_descent_mps,
                                           touchdown_speed_mps=config.touchdown_speed_mps)
        self.deck_altitude_m = deck_altitude_m
        self.nav = NavFilter(config.nav_filter_s)
        self._fix_this_tick = False

    # -- inputs

    def add_gps(self, t: float, pad_xy_w: np.ndarray, std_m: float) -> bool:
        """A boat GPS fix of the pad (world ENU, horizontal only: a boat GPS's altitude is no use)."""
        z = np.array([pad_xy_w[0], pad_xy_w[1], 0.0])
        return self.estimator.add(Measurement(t, z, np.diag([std_m**2, std_m**2, 100.0**2]), "gps"))  # refuses NaN

    def add_vision(self, t: float, t_cp: np.ndarray, cov_t_c: np.ndarray, q_nav: np.ndarray, R_wb: np.ndarray,
                   R_bc: np.ndarray, t_bc: np.ndarray) -> bool:
        """A pose of the pad in the camera captured at t: q_d = tau_c + q (Algorithm 1 step 4).

        q_nav is the navigation position at capture; the filtered track is used (navfilter.py)."""
        q_nav = np.asarray(q_nav, float) + self.nav.correction_at(t)
        z = pad_position_in_world(q_nav, R_wb, R_bc, t_bc, t_cp)
        R_wc = R_wb @ R_bc
        rng = float(np.linalg.norm(t_cp))
        c = self.config
        cov = R_wc @ cov_t_c @ R_wc.T + np.eye(3) * (c.vision_floor_m**2 + (c.vision_range_frac * rng) ** 2)
        ok = self.estimator.add(Measurement(t, z, cov, "vision"))  # refuses NaN/inf and what is too old
        self._fix_this_tick |= ok  # only a fused fix counts toward "pad locked"
        return ok

    # -- the tick

    def tick(self, t: float, q_nav: np.ndarray, p_nav: np.ndarray, dt: float, contact: bool = False) -> TickOutput:
        fix, self._fix_this_tick = self._fix_this_tick, False
        q_nav = self.nav.update(t, q_nav, p_nav, dt)
        if not self.estimator.initialised:
            return TickOutput(np.zeros(3), self.procedure.mode, float("nan"), float("nan"), None)
        qd, vd = self.estimator.state_at(t)
        e = q_nav - qd
        rel_h = float(q_nav[2] - qd[2])
        horiz = float(np.linalg.norm(e[:2]))
        sp = self.procedure.update(t, horiz, rel_h, fix, self.estimator.last_vision_t, contact)
        u_xy = self.horizontal.step(e[:2], p_nav[:2], dt)  # (9)
        if self.procedure.mode == Mode.TOUCHDOWN:
            return TickOutput(np.zeros(3), self.procedure.mode, horiz, rel_h, sp)
        if sp.hold_altitude:  # step 1: the UAV's own altitude; the deck from GPS is too rough
            u_z = self.vertical.step(float(q_nav[2] - self.deck_altitude_m), float(p_nav[2]), sp.target_e_z)
        else:
            # (42) with e_z' = p_z - qd_z' (41) from the estimated deck velocity; the estimator's
            # constant-velocity model has qd_z'' = 0. deck_motion=False: the PD form (50), qd_z' = 0
            deck_v = float(vd[2]) if self.config.deck_motion else 0.0
            u_z = self.vertical.step(rel_h, float(p_nav[2]) - deck_v, sp.target_e_z, sp.max_descent)
        return TickOutput(np.array([u_xy[0], u_xy[1], u_z]), self.procedure.mode, horiz, rel_h, sp)
