"""Named guidance configurations (gains and limits) for ``--controller``: what both the
simulator (``nestedtag land``) and a real flight (``nestedtag fly``) fly."""

from __future__ import annotations

from dataclasses import dataclass

from nestedtag.errors import ConfigError

from .gains import PAPER_HORIZONTAL, PAPER_VERTICAL, HorizontalGains, VerticalGains, design_horizontal
from .loop import GuidanceConfig

__all__ = ["ControllerPreset", "CONTROLLERS", "get_controller"]


@dataclass(frozen=True)
class ControllerPreset:
    """A named guidance configuration (gains and limits) for ``--controller``."""

    name: str
    config: GuidanceConfig

    def guidance_config(self) -> GuidanceConfig:
        return self.config


CONTROLLERS = {
    # k1..k6 as published, in the PI form (24) that Remark 2 gives for a slow boat and real flights
    # (poles -1, -0.5 +/- 0.87j); the limits are a real airframe's, the paper gives none
    "paper": ControllerPreset("paper", GuidanceConfig(PAPER_HORIZONTAL, PAPER_VERTICAL, form="pi",
                                                      max_descent_mps=1.0)),
    # the same gains in the full internal-model law (9)-(10): a lightly damped pair at -0.107 +/- 0.636j
    "paper-im": ControllerPreset("paper-im", GuidanceConfig(PAPER_HORIZONTAL, PAPER_VERTICAL, max_descent_mps=1.0)),
    # four poles at -1.5 rad/s: critically damped, far faster than the paper's slow pair at -0.11
    # for a real autopilot's inner loops (GUIDED / OFFBOARD): the achieved acceleration follows the
    # command some 0.3-0.4 s late (ArduPilot 4.6 SITL: 0.35-0.5 s, measured with a step) and at most
    # ~2.5 m/s^2 (WPNAV_ACCEL). "tuned" then oscillates +/- 8 m about the boat; these gains keep the
    # 5th-order loop tau s^5 + s^4 + k2 s^3 + k1 s^2 + k4 s + k3 (tau = 0.3 s) at poles
    # -0.70 +/- 0.27j (twice) and -0.52 (tools/design_autopilot_gains.py designs them)
    "autopilot": ControllerPreset("autopilot", GuidanceConfig(HorizontalGains(0.9652, 1.3733, 0.0503, 0.346),
                                                              VerticalGains(0.37, 1.111), max_accel_mps2=2.2,
                                                              max_descent_mps=1.0, touchdown_speed_mps=0.3)),
    "tuned": ControllerPreset("tuned", GuidanceConfig(design_horizontal(bandwidth_rad_s=1.5), VerticalGains(1.2, 6.0),
                                                      max_descent_mps=1.3, touchdown_speed_mps=0.3)),
}


def get_controller(name: str) -> ControllerPreset:
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ConfigError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}") from None
