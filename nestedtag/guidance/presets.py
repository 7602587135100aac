"""Named guidance configurations (gains and limits) for ``--controller``: what both the
simulator (``nestedtag land``) and a real flight (``nestedtag fly``) fly."""

from __future__ import annotations

from dataclasses import dataclass

from nestedtag.errors import ConfigError

from .gains import PAPER_HORIZONTAL, PAPER_VERTICAL, VerticalGains, design_horizontal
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
    "tuned": ControllerPreset("tuned", GuidanceConfig(design_horizontal(bandwidth_rad_s=1.5), VerticalGains(1.2, 6.0),
                                                      max_descent_mps=1.3, touchdown_speed_mps=0.3)),
}


def get_controller(name: str) -> ControllerPreset:
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ConfigError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}") from None
