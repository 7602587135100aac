"""The UAV-ASV simulator: vehicles (1)-(2), scenarios, one landing, campaigns."""

from nestedtag.guidance.presets import CONTROLLERS, ControllerPreset, get_controller

from .scenarios import SCENARIOS, Scenario, get_scenario
from .world import SimResult, simulate

__all__ = ["CONTROLLERS", "SCENARIOS", "ControllerPreset", "Scenario", "SimResult", "get_controller",
           "get_scenario", "simulate"]
