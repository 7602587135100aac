"""What the detector returns for a frame: the pad's pose (``Pose``) and everything else it found
(``FrameResult``), both with a ``to_json`` for the JSONL log."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .decode import LayerDetection

__all__ = ["FrameResult", "Pose"]


@dataclass(frozen=True, eq=False)
class Pose:
    """The pad in the camera: x_c = R_cp x_p + t_cp (t_cp in metres: the pad origin in the camera frame).

    cov: (6, 6) over (d [rad], t_cp [m]), d the rotation error in the camera frame
    (R_cp = exp(psi(d)) R_cp_hat), as :class:`~nestedtag.geometry.pnp.PnPResult`.
    layers: indices of the layers used. good: False when ``flags`` says why the pose is
    implausible (guidance refuses it; it is reported all the same).
    ambiguity, twin_prob: the planar twin's error ratio, and the probability that the twin
    (a rotation mirrored about the line of sight, tens of degrees off for a small far layer)
    is the truth; cov covers both. Guidance uses t_cp only, which the twins share closely.
    R_twin: that other planar solution's rotation where the corners cannot rule it out, else None.
    """

    R_cp: np.ndarray
    t_cp: np.ndarray
    reproj_px: float
    cov: np.ndarray
    ambiguity: float
    layers: tuple[int, ...]
    good: bool = True
    flags: tuple[str, ...] = ()
    twin_prob: float = 0.0
    R_twin: np.ndarray | None = None

    @property
    def range_m(self) -> float:
        return float(np.linalg.norm(self.t_cp))

    def to_json(self) -> dict:
        return {"R_cp": np.round(self.R_cp, 6).tolist(), "t_cp": np.round(self.t_cp, 5).tolist(),
                "reproj_px": round(self.reproj_px, 4), "cov": self.cov.tolist(),
                "ambiguity": None if not np.isfinite(self.ambiguity) else round(self.ambiguity, 3),
                "twin_prob": round(self.twin_prob, 4),
                "R_twin": None if self.R_twin is None else np.round(self.R_twin, 6).tolist(),
                "layers": list(self.layers), "good": self.good,
                "flags": list(self.flags)}


@dataclass(frozen=True, eq=False)
class FrameResult:
    """Everything the detector found in one frame. ``t``: capture time (s) if given."""

    t: float | None
    layers: tuple[LayerDetection, ...]
    pose: Pose | None
    candidates: tuple[np.ndarray, ...] = ()
    rejected: tuple[LayerDetection, ...] = ()
    timings_ms: dict = field(default_factory=dict)
    seen_on: str = "captured"  # the frame the layers were found on: "captured", or the copy the
    # fog path made ("normalised") or the motion-blur retry restored ("deblurred")

    def layer(self, index: int) -> LayerDetection | None:
        for d in self.layers:
            if d.layer == index:
                return d
        return None

    def to_json(self, frame: int | None = None) -> dict:
        out = {"frame": frame, "t": self.t, "layers": [d.to_json() for d in self.layers],
               "pose": None if self.pose is None else self.pose.to_json(), "seen_on": self.seen_on}
        return out
