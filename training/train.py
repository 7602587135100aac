"""Training of the verifier, in torchvision's reference shape: train_one_epoch, evaluate, main(cfg).

Loss (25), the default: squared error between the outputs (class and rotation
probabilities, corner offsets) and their targets, summed over output neurons and
averaged over patterns; ``loss="ce"`` uses cross-entropy for the two classifiers
instead. Optimiser: torch's Adam, whose update is (26) with bias-corrected
moments (``tests/test_training.py`` checks it against (26) step by step).
Deterministic: seeded, ``torch.use_deterministic_algorithms``. Resumable: the
checkpoint holds the model, the optimiser, the epoch, the config and the RNG
state. Under ``torchrun`` it trains with DistributedDataParallel (gloo on CPU).
"""

from __future__ import annotations

import itertools
import json
import os
import time
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from nestedtag.errors import ConfigError
from nestedtag.io import atomic_path, remove_temp_files

from .checkpoint import load_checkpoint, load_onnx_weights, load_weights, recentre_batchnorm, rng_state, set_rng_state
from .model import VerifierNet

__all__ = ["TrainConfig", "train_one_epoch", "evaluate", "main", "loss_fn", "learning_rate"]


@dataclass(frozen=True)
class TrainConfig:
    data: str | tuple  # a dataset folder, or several (each split 80/20 on its own frames)
    out: str
    epochs: int = 30
    batch_size: int = 128
    lr: float = 2e-3  # alpha of (26)
    betas: tuple = (0.9, 0.999)  # beta1, beta2 of (26)
    eps: float = 1e-8  # epsilon of (26)
    weight_decay: float = 0.0
    loss: str = "mse"  # (25); or "ce"
    offset_weight: float = 1.0
    n_layers: int = 3
    seed: int = 0
    val_frac: float = 0.2
    workers: int = 0
    device: str = "auto"
    # start the weights from this checkpoint, an exported .onnx, or "bundled" (the package's model of this
    # kind: verifier.onnx, or verifier_any.onnx with any_ids); fine-tuning; a resume ignores it
    init: str | None = None
    # a model for any pad (datasets/patches.py): classes count the layers inside a tag, corners come
    # in the quad's own order, and the detector's cell read names the id and its corner 0
    any_ids: bool = False

    def __post_init__(self) -> None:
        if self.loss not in ("mse", "ce"):
            raise ConfigError(f"loss must be 'mse' (25) or 'ce', got {self.loss!r}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ConfigError("epochs and batch_size must be >= 1")


def learning_rate(epoch: int, cfg: TrainConfig) -> float:
    """Cosine decay from cfg.lr to cfg.lr / 20 over the run (a pure function of the epoch)."""
    frac = epoch / max(cfg.epochs - 1, 1)
    return float(cfg.lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * frac))))  # a plain float: checkpoints hold no numpy


def loss_fn(outputs, targets, cfg: TrainConfig) -> torch.Tensor:
    cls_logit, rot_logit, off = outputs
    cls, rot, off_t = targets
    pad = cls < cfg.n_layers  # rotation and offsets only mean something for the pad
    if cfg.loss == "mse":  # (25): sum over output neurons of (o - y)^2, mean over patterns
        e = ((F.softmax(cls_logit, 1) - F.one_hot(cls, cfg.n_layers + 1).float()) ** 2).sum(1)
        e = e + pad * ((F.softmax(rot_logit, 1) - F.one_hot(rot, 4).float()) ** 2).sum(1)
    else:
        e = F.cross_entropy(cls_logit, cls, reduction="none")
        e = e + pad * F.cross_entropy(rot_logit, rot, reduction="none")
    e = e + cfg.offset_weight * pad * ((off - off_t) ** 2).sum(1)
    return e.mean()


def _device(cfg: TrainConfig, local_rank: int | None = None) -> torch.device:
    """The device of this process; under torchrun each rank its own GPU (LOCAL_RANK), as
    torchvision's references do."""
    kind = ("cuda" if torch.cuda.is_available() else "cpu") if cfg.device == "auto" else cfg.device
    if kind == "cuda" and local_rank is not None:
        torch.cuda.set_device(local_rank)
        return torch.device("cuda", local_rank)
    return torch.device(kind)


def train_one_epoch(model, optimizer, loader, device, epoch, cfg: TrainConfig) -> dict:
    model.train()
    for g in optimizer.param_groups:
        g["lr"] = learning_rate(epoch, cfg)
    total, n = 0.0, 0
    for x, cls, rot, off in loader:
        x, cls, rot, off = x.to(device), cls.to(device), rot.to(device), off.to(device)
        loss = loss_fn(model(x), (cls, rot, off), cfg)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        total += loss.item() * len(x)
        n += len(x)
    return {"epoch": epoch, "train_loss": total / max(n, 1), "lr": learning_rate(epoch, cfg)}


@torch.no_grad()
def evaluate(model, loader, device, cfg: TrainConfig) -> dict:
    model.eval()
    total, n, correct, rot_ok, pads, off_err = 0.0, 0, 0, 0, 0, []
    for x, cls, rot, off in loader:
        x, cls, rot, off = x.to(device), cls.to(device), rot.to(device), off.to(device)
        out = model(x)
        total += float(loss_fn(out, (cls, rot, off), cfg)) * len(x)
        n += len(x)
        correct += int((out[0].argmax(1) == cls).sum())
        pad = cls < cfg.n_layers
        pads += int(pad.sum())
        rot_ok += int(((out[1].argmax(1) == rot) & pad).sum())
        if pad.any():
            off_err.append(((out[2] - off)[pad].reshape(-1, 4, 2).norm(dim=2)).cpu().numpy().ravel())
    e = np.concatenate(off_err) if off_err else np.zeros(1)
    from nestedtag.detect.patch import OFFSET_SCALE

    return {"val_loss": total / max(n, 1), "val_accuracy": correct / max(n, 1),
            "val_rotation_accuracy": rot_ok / max(pads, 1),
            "val_corner_err_patch_px_median": float(np.median(e) * OFFSET_SCALE)}


RESUMABLE_CHANGES = ("epochs", "init", "workers", "device", "out")  # a resume may change these, nothing else


def _same_settings(saved: dict, cfg: TrainConfig, out: Path) -> None:
    """A resume with other settings would silently mix two runs: refuse it, naming the difference."""
    now = asdict(cfg)
    defaults = {f.name: f.default for f in fields(TrainConfig)}  # settings added since the run was saved
    saved = {**{k: v for k, v in defaults.items() if v is not MISSING}, **saved}
    diff = [f"{k} {_show(saved.get(k))} -> {_show(now.get(k))}" for k in sorted(set(saved) | set(now))
            if k not in RESUMABLE_CHANGES and _show(saved.get(k)) != _show(now.get(k))]
    if diff:
        raise ConfigError(f"{out} holds a run with other settings ({'; '.join(diff)}): resume with the same settings "
                          f"(only {', '.join(RESUMABLE_CHANGES[:1])} may change) or use another --out")


def _show(v):
    return list(v) if isinstance(v, (tuple, list)) else v


def main(cfg: TrainConfig, progress: bool = True, stop_after: int | None = None) -> dict:
    """Train (or resume) into cfg.out; returns the last epoch's metrics.

    stop_after: leave after this many epochs of this call (an interruption, for tests and
    for sharing a machine); calling again resumes where it stopped.
    """
    from torch.utils.data import DataLoader

    from nestedtag.datasets.format import DatasetError
    from nestedtag.datasets.patches import PatchDataset, load_patches, split_frames

    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    rank, local_rank = 0, None
    if distributed:
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        use_cuda = torch.cuda.is_available() and cfg.device != "cpu"
        torch.distributed.init_process_group("nccl" if use_cuda else "gloo")
        rank = torch.distributed.get_rank()
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // (torch.distributed.get_world_size() if distributed else 1)))
    device = _device(cfg, local_rank)
    folders = (cfg.data,) if isinstance(cfg.data, str) else tuple(cfg.data)
    parts = []
    for d in folders:
        X, C, R, O, Fr = load_patches(d, cfg.n_layers, cfg.seed, progress=progress and rank == 0, any_ids=cfg.any_ids)
        if len(X) == 0:
            raise DatasetError(f"{d} gave no patches: no labelled layer is large enough and in view, and no "
                               "candidate quads; add frames (nestedtag dataset synth --count N)")
        parts.append((X, C, R, O, split_frames(Fr, cfg.val_frac, cfg.seed)))  # each folder's own frames
    X, C, R, O, val = (np.concatenate(a) for a in zip(*parts))
    if not (C < cfg.n_layers).any():
        raise DatasetError(f"{', '.join(map(str, folders))} has no pad patches: a negatives-only set "
                           "(--background-only 1) is for `nestedtag eval --all`, or for training beside a "
                           "dataset with the pad")
    train_ds = PatchDataset(X[~val], C[~val], R[~val], O[~val], train=True, seed=cfg.seed)
    val_ds = PatchDataset(X[val], C[val], R[val], O[val], train=False)
    sampler = torch.utils.data.DistributedSampler(train_ds, seed=cfg.seed) if distributed else None
    g = torch.Generator().manual_seed(cfg.seed)
    train_dl = DataLoader(train_ds, cfg.batch_size, shuffle=sampler is None, sampler=sampler, generator=g,
                          num_workers=cfg.workers)
    val_dl = DataLoader(val_ds, 512, shuffle=False)
    model = VerifierNet(cfg.n_layers).to(device)
    if distributed:
        ids = [local_rank] if device.type == "cuda" else None
        model = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids, output_device=local_rank if ids else None)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=cfg.betas, eps=cfg.eps,
                                 weight_decay=cfg.weight_decay)  # (26)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    start = 0
    remove_temp_files(out)  # what a killed run left
    if ckpt_path.exists():
        ck = load_checkpoint(ckpt_path, f"{out}: the run's", device)
        _same_settings(ck["config"], cfg, out)
        load_weights(model.module if distributed else model, ck, f"{ckpt_path}")
        optimizer.load_state_dict(ck["optimizer"])
        set_rng_state(ck["rng"])
        g.set_state(ck["loader_rng"])
        start = ck["epoch"] + 1
    elif cfg.init and (cfg.init == "bundled" or Path(cfg.init).suffix.lower() == ".onnx"):  # an exported verifier
        from nestedtag.detect.onnx_verifier import ANY_PAD_MODEL, DEFAULT_MODEL

        init = (ANY_PAD_MODEL if cfg.any_ids else DEFAULT_MODEL) if cfg.init == "bundled" else cfg.init
        net = model.module if distributed else model
        load_onnx_weights(net, init, cfg.any_ids)
        calib = DataLoader(train_ds, 256, shuffle=True, generator=torch.Generator().manual_seed(cfg.seed + 1))
        recentre_batchnorm(net, (x.to(device) for x, *_ in itertools.islice(calib, 8)))
    elif cfg.init:
        ck = load_checkpoint(cfg.init, "--init", device)
        load_weights(model.module if distributed else model, ck, f"--init {cfg.init}")
    metrics = {}
    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=cfg.epochs, initial=start, desc="train", unit="epoch")
    end = cfg.epochs if stop_after is None else min(cfg.epochs, start + stop_after)
    for epoch in range(start, end):
        t0 = time.perf_counter()
        train_ds.epoch = epoch
        if sampler is not None:
            sampler.set_epoch(epoch)
        metrics = train_one_epoch(model, optimizer, train_dl, device, epoch, cfg)
        metrics.update(evaluate(model.module if distributed else model, val_dl, device, cfg))
        metrics["seconds"] = time.perf_counter() - t0
        if rank == 0:
            state = {"model": (model.module if distributed else model).state_dict(), "optimizer": optimizer.state_dict(),
                     "epoch": epoch, "config": asdict(cfg), "rng": rng_state(), "loader_rng": g.get_state()}
            with atomic_path(ckpt_path) as tmp:  # an interrupted run resumes from the last whole epoch
                torch.save(state, tmp)
            with open(out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(metrics) + "\n")
        if bar:
            bar.update(1)
            bar.set_postfix(loss=f"{metrics['train_loss']:.4f}", acc=f"{metrics['val_accuracy']:.4f}")
    if bar:
        bar.close()
    if distributed:
        torch.distributed.destroy_process_group()
    return metrics
