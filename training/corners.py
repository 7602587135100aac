"""The dense corner model: the Fig. 3 backbone and feature pyramid run over the whole frame
(a quarter of 1280x720) and predict, at stride 4, where each layer's border-square corners
are (issue 14: candidates the contour and line stages miss under blur, glare, occluders and
fog; the verifier CNN then judges them as any candidate).

Per layer k (3): a corner heatmap, the corner's offset inside its stride-4 cell, and the vector
from the corner to the pad's centre (which groups four corners into one quad). CenterNet's
penalty-reduced focal loss on the heatmaps, L1 on the rest at the true corners; Adam.
``nestedtag.detect.proposals`` decodes the ONNX export on the flight side (no torch there).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from nestedtag.detect.proposals import INPUT_WH, LAYERS, STRIDE, VEC_SCALE, normalise

from .checkpoint import load_checkpoint, load_weights

__all__ = ["CornerNet", "corner_targets", "train_corners", "export_corners", "STRIDE", "VEC_SCALE", "MIN_SIDE",
           "normalise"]

MIN_SIDE = 4.0  # a layer smaller than this (input px, 16 full-resolution px) is not a target
N_LAYERS = LAYERS


def _conv(cin, cout, stride=1):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class CornerNet(nn.Module):
    """(B, 1, 180, 320) frames, each zero-mean unit-deviation -> (B, 15, 45, 80): per layer a
    heatmap logit (channels 0-2), a cell offset (3-8: x, y per layer) and a centre vector
    (9-14, in VEC_SCALE input px). About 120 k parameters at the default widths."""

    def __init__(self, width: int = 12, fpn: int = 24) -> None:
        super().__init__()
        self.width, self.fpn = width, fpn
        w = width
        self.stem = nn.Sequential(_conv(1, w, 2), _conv(w, w))  # stride 2
        self.c2 = nn.Sequential(_conv(w, 2 * w, 2), _conv(2 * w, 2 * w))  # stride 4
        self.c3 = nn.Sequential(_conv(2 * w, 3 * w, 2), _conv(3 * w, 3 * w))  # stride 8
        self.c4 = nn.Sequential(_conv(3 * w, 4 * w, 2), _conv(4 * w, 4 * w))  # stride 16
        self.c5 = nn.Sequential(_conv(4 * w, 4 * w, 2), _conv(4 * w, 4 * w))  # stride 32
        self.lat = nn.ModuleList(nn.Conv2d(c, fpn, 1) for c in (2 * w, 3 * w, 4 * w, 4 * w))
        self.smooth = _conv(fpn, fpn)
        self.head = nn.Sequential(_conv(fpn, fpn), nn.Conv2d(fpn, 5 * N_LAYERS, 1))
        with torch.no_grad():
            self.head[-1].bias[:N_LAYERS].fill_(-4.0)  # CenterNet's prior: few cells are corners

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c2 = self.c2(self.stem(x))
        c3 = self.c3(c2)
        c4 = self.c4(c3)
        c5 = self.c5(c4)
        p = self.lat[3](c5)
        for lat, c in ((self.lat[2], c4), (self.lat[1], c3), (self.lat[0], c2)):
            p = lat(c) + F.interpolate(p, size=c.shape[-2:], mode="bilinear", align_corners=False)
        return self.head(self.smooth(p))


def corner_targets(corners: np.ndarray, seen: np.ndarray, hw: tuple[int, int], sigma: float = 1.0):
    """Targets of one frame at output resolution ``hw``: heatmaps (3, h, w), and per true corner
    (layer, row, col, offset x, y, centre vector x, y in VEC_SCALE units)."""
    h, w = hw
    heat = np.zeros((N_LAYERS, h, w), np.float32)
    rows = []
    yy, xx = np.mgrid[0:h, 0:w]
    for k in range(N_LAYERS):
        c = corners[k]
        side = float(np.mean(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)))
        if side < MIN_SIDE or not seen[k].any():
            continue
        centre = c.mean(axis=0)
        for j in range(4):
            if not seen[k, j]:
                continue
            g = c[j] / STRIDE
            col, row = int(np.floor(g[0] + 0.5)), int(np.floor(g[1] + 0.5))
            if not (0 <= col < w and 0 <= row < h):
                continue
            # the peak (1) on the corner's cell, as CenterNet's: the offset carries the rest
            heat[k] = np.maximum(heat[k], np.exp(-((xx - col) ** 2 + (yy - row) ** 2) / (2 * sigma**2)))
            v = (centre - c[j]) / VEC_SCALE
            rows.append((k, row, col, g[0] - col, g[1] - row, v[0], v[1]))
    return heat, np.array(rows, np.float32).reshape(-1, 7)


def _focal(logits: torch.Tensor, heat: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, summed, per true corner."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = heat >= 0.999
    neg_w = (1 - heat) ** 4
    loss = -(pos * (1 - p) ** 2 * torch.log(p) + (~pos) * neg_w * p**2 * torch.log(1 - p)).sum()
    return loss / pos.sum().clamp(min=1)


def _batch_loss(model, x, heats, rows) -> torch.Tensor:
    out = model(x)
    loss_h = _focal(out[:, :N_LAYERS], heats)
    if len(rows) == 0:
        return loss_h
    b, k, r, c = rows[:, 0].long(), rows[:, 1].long(), rows[:, 2].long(), rows[:, 3].long()
    off = torch.stack([out[b, N_LAYERS + 2 * k, r, c], out[b, N_LAYERS + 2 * k + 1, r, c]], 1)
    vec = torch.stack([out[b, 3 * N_LAYERS + 2 * k, r, c], out[b, 3 * N_LAYERS + 2 * k + 1, r, c]], 1)
    loss_o = F.l1_loss(off, rows[:, 4:6])
    # the centre vector, relative to its length: a small tag's vector matters as much as a large one's
    norm = rows[:, 6:8].norm(dim=1, keepdim=True) + 0.05
    loss_v = (torch.abs(vec - rows[:, 6:8]) / norm).mean()
    return loss_h + loss_o + loss_v


def _corner_model(ck: dict, what: str) -> CornerNet:
    """The CornerNet of a checkpoint read with ``load_checkpoint`` (its widths from its config)."""
    from nestedtag.errors import ConfigError

    cfg = ck["config"]
    if not isinstance(cfg, dict) or "width" not in cfg or "fpn" not in cfg:
        raise ConfigError(f"{what} is not a corner-model checkpoint (a verifier's? its config has no widths); "
                          "give a train-corners run's corners.pt")
    model = CornerNet(int(cfg["width"]), int(cfg["fpn"]))
    load_weights(model, ck, what)
    return model


def train_corners(images: np.ndarray, corners: np.ndarray, seen: np.ndarray, out: str | Path, epochs: int = 12,
                  batch: int = 32, lr: float = 2e-3, val_share: float = 0.1, seed: int = 0,
                  progress: bool = True, width: int = 12, fpn: int = 24, init: str | Path | None = None,
                  stop_after: int | None = None) -> dict:
    """Trains a CornerNet with Adam (one-cycle learning rate), keeps the best validation loss in
    ``out/corners.pt``, and returns the history. init: a corners.pt to start from (fine-tuning;
    its widths are kept).

    Resumable: every whole epoch goes to ``out/checkpoint.pt`` (model, optimiser, schedule, the
    shuffling generator), and a call with the same folder and settings goes on from there (one
    with other settings is refused, naming them). stop_after: leave after this many epochs of
    this call (an interruption, for tests). Both files are written atomically and read with
    ``weights_only=True``."""
    from nestedtag.errors import ConfigError
    from nestedtag.io import atomic_path, remove_temp_files

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    remove_temp_files(out)  # what a killed run left
    n = len(images)
    order = rng.permutation(n)
    n_val = max(1, int(n * val_share))
    val, tr = order[:n_val], order[n_val:]
    if len(tr) == 0:
        raise ConfigError(f"{n} frame(s) leave none to train on after the validation share: make more frames")
    ckpt_path = out / "checkpoint.pt"
    resume = load_checkpoint(ckpt_path, f"{out}: the run's") if ckpt_path.exists() else None
    if resume is None and init is not None:
        model = _corner_model(load_checkpoint(init, "--init"), f"--init {init}")
        width, fpn = model.width, model.fpn
    else:
        if resume is not None and init is not None:  # the widths came from --init: the run's own
            width, fpn = int(resume["config"]["width"]), int(resume["config"]["fpn"])
        model = CornerNet(width, fpn)
    config = {"width": width, "fpn": fpn, "epochs": epochs, "batch": batch, "lr": lr, "val_share": val_share,
              "seed": seed, "frames": n}
    with torch.no_grad():
        hw = tuple(model(torch.zeros(1, 1, *images.shape[1:])).shape[-2:])
    targets = [corner_targets(corners[i], seen[i], hw) for i in range(n)]
    x_all = normalise(images)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    steps = epochs * ((len(tr) + batch - 1) // batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=steps, pct_start=0.1)
    history: list[dict] = []
    best = np.inf
    start = 0
    if resume is not None:
        saved = resume["config"]
        diff = [f"{k} {saved.get(k)} -> {config[k]}" for k in config if saved.get(k) != config[k]]  # --init may differ
        if diff:
            raise ConfigError(f"{out} holds a corner-model run with other settings ({'; '.join(diff)}): resume with "
                              "the same settings and frames, or use another --out")
        load_weights(model, resume, str(ckpt_path))
        opt.load_state_dict(resume["optimizer"])
        sched.load_state_dict(resume["schedule"])
        rng.bit_generator.state = resume["shuffle_rng"]
        history, best, start = list(resume["history"]), float(resume["best"]), int(resume["epoch"])
        if progress:
            print(f"resuming {out} after epoch {start} of {epochs}", flush=True)

    def batches(idx, shuffle):
        idx = rng.permutation(idx) if shuffle else idx
        for s in range(0, len(idx), batch):
            sel = idx[s:s + batch]
            x = x_all[sel][:, None].copy()
            heats = np.stack([targets[i][0] for i in sel])
            rows = [np.column_stack([np.full(len(targets[i][1]), j, np.float32), targets[i][1]])
                    for j, i in enumerate(sel)]
            rows = np.concatenate(rows) if rows else np.zeros((0, 8), np.float32)
            yield torch.from_numpy(x), torch.from_numpy(heats), torch.from_numpy(rows)

    end = epochs if stop_after is None else min(epochs, start + stop_after)
    for epoch in range(start, end):
        t0 = time.time()
        model.train()
        tl = []
        it = batches(tr, True)
        if progress:
            from tqdm import tqdm

            it = tqdm(it, total=(len(tr) + batch - 1) // batch, desc=f"epoch {epoch + 1}/{epochs}", leave=False)
        for x, heats, rows in it:
            loss = _batch_loss(model, x, heats, rows)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            tl.append(loss.item())
        model.eval()
        with torch.no_grad():
            vl = [float(_batch_loss(model, x, h, r)) for x, h, r in batches(val, False)]
        rec = {"epoch": epoch + 1, "train_loss": float(np.mean(tl)), "val_loss": float(np.mean(vl)),
               "seconds": time.time() - t0}
        history.append(rec)
        if progress:
            print(f"epoch {rec['epoch']}: train loss {rec['train_loss']:.4f}, validation {rec['val_loss']:.4f} "
                  f"({rec['seconds']:.0f} s)", flush=True)
        if rec["val_loss"] < best:
            best = rec["val_loss"]
            with atomic_path(out / "corners.pt") as tmp:
                torch.save({"model": model.state_dict(), "config": config, "history": history}, tmp)
        state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "schedule": sched.state_dict(),
                 "config": config, "epoch": epoch + 1, "history": history, "best": best,
                 "shuffle_rng": rng.bit_generator.state}
        with atomic_path(ckpt_path) as tmp:  # an interrupted run resumes from the last whole epoch
            torch.save(state, tmp)
    return {"history": history, "best_val_loss": best}


def export_corners(checkpoint: str | Path, onnx_path: str | Path) -> Path:
    """The checkpoint's CornerNet as ONNX (input ``frame`` (1, 1, 180, 320): INPUT_WH), written atomically."""
    model = _corner_model(load_checkpoint(checkpoint, "corner model"), f"corner model {checkpoint}")
    model.eval()
    onnx_path = Path(onnx_path)
    tmp = onnx_path.with_suffix(".tmp.onnx")
    torch.onnx.export(model, torch.zeros(1, 1, INPUT_WH[1], INPUT_WH[0]), tmp, input_names=["frame"], output_names=["maps"],
                      opset_version=17, dynamo=False)
    tmp.replace(onnx_path)
    return onnx_path
