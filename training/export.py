"""Export the verifier to ONNX and check ONNX Runtime against torch on the same patches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .checkpoint import load_checkpoint, load_weights
from .model import VerifierNet

__all__ = ["export_onnx", "load_checkpoint_model", "max_output_difference"]


def load_checkpoint_model(path: str | Path) -> VerifierNet:
    ck = load_checkpoint(path, "checkpoint")
    model = VerifierNet(ck["config"]["n_layers"])
    load_weights(model, ck, str(path))
    return model.eval()


def export_onnx(model: VerifierNet, out: str | Path, any_ids: bool = False) -> Path:
    """ONNX opset 17 with a dynamic batch. The file's metadata says what the classes mean
    (``nestedtag.classes``: "layer" or "layers_inside", see datasets/patches.py), which the
    flight side reads (detect/onnx_verifier.py). any_ids: the model was trained with
    ``TrainConfig.any_ids``."""
    import onnx

    from nestedtag.detect.patch import PATCH
    from nestedtag.io import atomic_path

    model = model.eval()
    dummy = torch.zeros(1, 1, PATCH, PATCH)
    with atomic_path(out, suffix=".onnx") as tmp:
        torch.onnx.export(model, (dummy,), str(tmp), input_names=["patch"], output_names=["cls", "rot", "off"],
                          dynamic_axes={"patch": {0: "batch"}, "cls": {0: "batch"}, "rot": {0: "batch"},
                                        "off": {0: "batch"}}, opset_version=17, dynamo=False)
        m = onnx.load(str(tmp))
        onnx.helper.set_model_props(m, {"nestedtag.classes": "layers_inside" if any_ids else "layer"})
        onnx.save(m, str(tmp))
    return Path(out)


def max_output_difference(model: VerifierNet, onnx_path: str | Path, x: np.ndarray) -> float:
    """Largest absolute difference between torch and ONNX Runtime outputs on x (B, 1, P, P) float32."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {"patch": x.astype(np.float32)})
    with torch.no_grad():
        ref = [t.numpy() for t in model(torch.from_numpy(x.astype(np.float32)))]
    return float(max(np.abs(a - b).max() for a, b in zip(got, ref)))
