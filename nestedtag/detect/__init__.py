"""Detection stages, one module each: decode, candidates, verify, layers, refine, pipeline."""

from .candidates import CandidateConfig, find_candidates
from .decode import LayerDetection
from .pipeline import Detector, DetectorConfig, FrameResult, LargeFrames, Pose
from .verify import Verdict, Verifier

__all__ = ["CandidateConfig", "Detector", "DetectorConfig", "FrameResult", "LargeFrames", "LayerDetection", "Pose",
           "Verdict", "Verifier", "find_candidates"]
