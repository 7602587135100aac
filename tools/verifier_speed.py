"""ONNX Runtime vs OpenCV's dnn module on the bundled verifier: speed and fidelity to each other.

Usage: python tools/verifier_speed.py [--model nestedtag/data/verifier.onnx] [--batch 8]
(torch is the reference where installed: `--torch CHECKPOINT`.)
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    import cv2
    import onnxruntime as ort

    from nestedtag.detect.onnx_verifier import DEFAULT_MODEL

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(DEFAULT_MODEL))
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--reps", type=int, default=200)
    a = ap.parse_args()
    x = np.random.default_rng(0).normal(size=(a.batch, 1, 48, 48)).astype(np.float32)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(a.model, opts, providers=["CPUExecutionProvider"])
    net = cv2.dnn.readNetFromONNX(a.model)
    cv2.setNumThreads(1)

    def t_ort():
        return sess.run(None, {"patch": x})

    names = [o.name for o in sess.get_outputs()]  # cls, rot, off

    def t_cv():
        net.setInput(x)
        return net.forward(names)

    for fn in (t_ort, t_cv):
        fn()
    res = {}
    for name, fn in (("onnxruntime", t_ort), ("cv2.dnn", t_cv)):
        t0 = time.perf_counter()
        for _ in range(a.reps):
            out = fn()
        res[name] = ((time.perf_counter() - t0) / a.reps / a.batch * 1e3, out)
    diff = max(float(np.abs(a - b).max()) for a, b in zip(res["onnxruntime"][1], res["cv2.dnn"][1]))
    print(f"batch {a.batch}, one thread: onnxruntime {res['onnxruntime'][0]:.3f} ms/candidate, "
          f"cv2.dnn {res['cv2.dnn'][0]:.3f} ms/candidate; max output difference {diff:.2e}")


if __name__ == "__main__":
    main()
