"""Guidance: gains and (11), horizontal (9)/(24), vertical (42)/(50), estimator, procedure."""

from .estimator import EstimatorConfig, Measurement, TargetEstimator
from .gains import (
           PAPER_HORIZONTAL,
           PAPER_VERTICAL,
           GainError,
           HorizontalGains,
           VerticalGains,
           closed_loop_matrix,
           design_horizontal,
)
from .horizontal import HorizontalController
from .procedure import Mode, Procedure, ProcedureConfig
from .vertical import VerticalController

__all__ = ["PAPER_HORIZONTAL", "PAPER_VERTICAL", "EstimatorConfig", "GainError", "HorizontalController",
           "HorizontalGains", "Measurement", "Mode", "Procedure", "ProcedureConfig", "TargetEstimator",
           "VerticalController", "VerticalGains", "closed_loop_matrix", "design_horizontal"]
