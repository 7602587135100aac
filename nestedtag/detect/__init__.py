"""Detection stages, one module each: decode, candidates, verify, layers, refine, pipeline (which
runs them; its settings in config, what it returns in result, faint frames in contrast)."""

from .candidates import CandidateConfig, find_candidates
from .config import DetectorConfig, LargeFrames
from .decode import LayerDetection
from .pipeline import Detector
from .result import FrameResult, Pose
from .verify import Verdict, Verifier

__all__ = ["CandidateConfig", "Detector", "DetectorConfig", "FrameResult", "LargeFrames", "LayerDetection", "Pose",
           "Verdict", "Verifier", "find_candidates"]
