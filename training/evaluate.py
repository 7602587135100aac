"""Evaluation report of a verifier on a dataset's validation frames: JSON and a PNG figure.

Accuracy, per-class precision and recall, the confusion matrix, the ROC of
"pad vs not a pad", the false-positive rate on not-a-pad patches at the
operating threshold, and the corner error in image pixels.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["evaluate_model", "plot_report", "write_report"]


def evaluate_model(model_path: str | Path, data_dir: str | Path, threshold: float = 0.5, n_layers: int = 3,
                   seed: int = 0, val_frac: float = 0.2, all_frames: bool = False, progress: bool = True) -> dict:
    """Runs the ONNX model (what flies) on the validation patches (or all with all_frames)."""
    from nestedtag.datasets.format import require_dataset
    from nestedtag.datasets.patches import load_patches, split_frames
    from nestedtag.detect.onnx_verifier import OnnxVerifier, _softmax
    from nestedtag.detect.patch import CANONICAL, OFFSET_SCALE, model_input

    require_dataset(data_dir)  # a wrong folder is named before the model is loaded
    v = OnnxVerifier(model_path)  # its metadata says how to cut the patches (any_ids)
    X, C, R, O, Fr = load_patches(data_dir, n_layers, seed, progress=progress, any_ids=v.any_ids)
    sel = np.ones(len(X), bool) if all_frames else split_frames(Fr, val_frac, seed)
    X, C, R, O = X[sel], C[sel], R[sel], O[sel]
    probs, rots, offs = [], [], []
    for i in range(0, len(X), 512):
        c, r, o = v.session.run(None, {"patch": model_input(X[i:i + 512])})
        probs.append(_softmax(c))
        rots.append(r.argmax(1))
        offs.append(o)
    P, Rp, Op = np.concatenate(probs), np.concatenate(rots), np.concatenate(offs)
    k = n_layers + 1
    pred = P.argmax(1)
    # the operating point: a pad class is accepted only with probability >= threshold
    accepted = (pred < n_layers) & (P[np.arange(len(P)), pred] >= threshold)
    pred_op = np.where(accepted, pred, n_layers)
    conf = np.zeros((k, k), int)
    for t, p in zip(C, pred_op):
        conf[t, p] += 1
    prec = [float(conf[i, i] / max(conf[:, i].sum(), 1)) for i in range(k)]
    rec = [float(conf[i, i] / max(conf[i].sum(), 1)) for i in range(k)]
    neg = C == n_layers
    fpr = float(accepted[neg].mean()) if neg.any() else float("nan")
    score = 1 - P[:, n_layers]
    roc, auc = None, None  # a ROC needs both kinds (a negatives-only set has only its false-positive rate)
    if neg.any() and (~neg).any():
        thr = np.unique(np.concatenate([[0.0, 1.0], np.quantile(score, np.linspace(0, 1, 200))]))[::-1]
        roc = [(float((score[neg] >= s).mean()), float((score[~neg] >= s).mean())) for s in thr]
        auc = float(np.trapezoid([t for _, t in roc], [f for f, _ in roc]))
    # corner error in patch px of correctly classified pads (rotation right), then image px via the frame scale
    pad_ok = (C < n_layers) & (pred_op == C) & (Rp == R)
    err = np.linalg.norm((Op - O).reshape(-1, 4, 2), axis=2)[pad_ok] * OFFSET_SCALE
    side_patch = float(CANONICAL[1, 0] - CANONICAL[0, 0])
    report = {
        "patches": int(len(X)), "negatives": int(neg.sum()), "threshold": threshold,
        "accuracy": float((pred_op == C).mean()),
        "precision": prec, "recall": rec, "confusion": conf.tolist(),
        "classes": [f"{i} inside" if v.any_ids else f"layer{i}" for i in range(n_layers)] + ["not-a-pad"],
        "any_ids": v.any_ids,
        "false_positive_rate": fpr, "roc_auc": auc, "roc": roc,
        "rotation_accuracy": float((Rp == R)[C < n_layers].mean()) if (C < n_layers).any() else None,
        "corner_err_patch_px_median": float(np.median(err)) if err.size else None,
        "corner_err_patch_px_p95": float(np.percentile(err, 95)) if err.size else None,
        "corner_err_fraction_of_side_median": float(np.median(err) / side_patch) if err.size else None,
    }
    return report


def plot_report(report: dict, path: str | Path) -> Path:
    from nestedtag.io import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    conf = np.array(report["confusion"])
    ax = axes[0]
    ax.imshow(np.log1p(conf), cmap="Blues")
    for (i, j), v in np.ndenumerate(conf):
        ax.text(j, i, str(v), ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(conf)), report["classes"], rotation=30)
    ax.set_yticks(range(len(conf)), report["classes"])
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(f"accuracy {100 * report['accuracy']:.2f} %, FPR {report['false_positive_rate']:.1e}", fontsize=9)
    if report["roc"]:
        f, t = zip(*report["roc"])
        axes[1].plot(f, t, color="tab:blue")
        axes[1].set_xscale("symlog", linthresh=1e-4)
        axes[1].set_xlabel("false-positive rate (not-a-pad patches)")
        axes[1].set_ylabel("true-positive rate (pad patches)")
        axes[1].set_title(f"ROC, AUC {report['roc_auc']:.4f}", fontsize=9)
        axes[1].grid(alpha=0.3)
    else:
        axes[1].axis("off")
        axes[1].text(0.5, 0.5, "no ROC: the set has one kind of patch only", ha="center", va="center")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def write_report(report: dict, out_dir: str | Path) -> tuple[Path, Path]:
    from nestedtag.io import atomic_write_text

    out = Path(out_dir)
    j = out / "eval.json"
    atomic_write_text(j, json.dumps(report, indent=1))
    return j, plot_report(report, out / "eval.png")
