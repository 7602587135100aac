"""The verifier CNN on the flight side, through ONNX Runtime (no torch).

ONNX Runtime rather than OpenCV's dnn module: on this model it matched torch to
1e-6 and ran faster per batch (``tools/verifier_speed.py`` measures both).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nestedtag.io import DATA_DIR

from .patch import corners_from_patch, cut_patch, model_input
from .verify import Verdict

__all__ = ["OnnxVerifier", "load_default_verifier", "load_any_pad_verifier", "bundled_model_for", "DEFAULT_MODEL",
           "ANY_PAD_MODEL", "BUNDLED_IDS"]

# two bundled models (MODEL_CARD.md says how each was made): one trained on the default pad (it knows
# its codes, so it names the layer and the tag's corner 0 itself), and one trained on random pads
# of 2 and 3 layers, for every other pad (the detector's cell read names the layer and corner 0)
DEFAULT_MODEL = DATA_DIR / "verifier.onnx"
ANY_PAD_MODEL = DATA_DIR / "verifier_any.onnx"
BUNDLED_IDS = (0, 1, 2)  # the pad DEFAULT_MODEL was trained on


def _softmax(z):
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


class OnnxVerifier:
    """``verifier(gray, quads) -> [Verdict]``: the class, rotation and refined corners of each quad."""

    def __init__(self, path: str | Path = DEFAULT_MODEL, threads: int = 1) -> None:
        import onnxruntime as ort

        from nestedtag.errors import ConfigError

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        if not Path(path).is_file():
            raise ConfigError(f"verifier model {path}: no such file; export one with `nestedtag train --export`")
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for unreadable models
            raise ConfigError(f"verifier model {path} is not an ONNX model ONNX Runtime can load "
                              f"({str(exc).splitlines()[0][:120]}); export one with `nestedtag train --export`") from None
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        if [i.name for i in ins] != ["patch"] or [o.name for o in outs] != ["cls", "rot", "off"]:
            raise ConfigError(f"verifier model {path} is not a nestedtag verifier (inputs {[i.name for i in ins]}, "
                              f"outputs {[o.name for o in outs]}; want patch -> cls, rot, off)")
        self.n_layers = outs[0].shape[1] - 1
        # what its classes mean (training/export.py): the pad's layers, or (a model for any pad) how
        # many layers lie inside the tag, with corners in the quad's own order
        meta = self.session.get_modelmeta().custom_metadata_map
        self.any_ids = meta.get("nestedtag.classes", "layer") == "layers_inside"

    def __call__(self, gray: np.ndarray, quads: list[np.ndarray]) -> list[Verdict]:
        if not quads:
            return []
        patches, Hs = zip(*(cut_patch(gray, q) for q in quads))
        cls, rot, off = self.session.run(None, {"patch": model_input(patches)})
        p = _softmax(cls)
        r = rot.argmax(axis=1)
        out = []
        for i, H in enumerate(Hs):
            k = int(p[i].argmax())
            if self.any_ids:
                tag = float(1 - p[i, self.n_layers])
                out.append(Verdict(None, tag, corners_from_patch(H, 0, off[i]) if k < self.n_layers else None,
                                   oriented=False))
            elif k >= self.n_layers:
                out.append(Verdict(None, float(p[i, k])))
            else:
                out.append(Verdict(k, float(p[i, k]), corners_from_patch(H, int(r[i]), off[i])))
        return out


def bundled_model_for(ids) -> Path:
    """The bundled model for a pad with these layer ids (outermost first): the default pad's own
    for ids 0, 1, 2 (or their first layers), the any-pad model otherwise."""
    return DEFAULT_MODEL if tuple(ids) == BUNDLED_IDS[:len(tuple(ids))] else ANY_PAD_MODEL


def load_any_pad_verifier() -> OnnxVerifier | None:
    """The bundled any-pad model, or None when this install has none."""
    return OnnxVerifier(ANY_PAD_MODEL) if ANY_PAD_MODEL.exists() else None


def load_default_verifier(ids=BUNDLED_IDS) -> OnnxVerifier | None:
    """The bundled model for a pad with these ids, or None when this install has none."""
    path = bundled_model_for(ids)
    if not path.exists():
        return None
    return OnnxVerifier(path)
