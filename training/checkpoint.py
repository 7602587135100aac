"""Checkpoints: what a training run saves, and loading one without running code.

``torch.load(weights_only=False)`` unpickles arbitrary objects: a checkpoint someone hands you
(``--init``, or a ``checkpoint.pt`` placed in ``--out``) could run any code. Checkpoints here
hold only tensors, state dicts and plain Python values (the numpy RNG state is stored as a
list), and are read with ``weights_only=True``: anything else is refused with one line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from nestedtag.errors import ConfigError

__all__ = ["load_checkpoint", "rng_state", "set_rng_state", "load_weights"]


def rng_state() -> dict:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(), "numpy": [name, keys.tolist(), int(pos), int(has_gauss), float(cached)]}


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))


def load_checkpoint(path: str | Path, what: str, device="cpu") -> dict:
    """A checkpoint's dict, read with ``weights_only=True``; ConfigError naming ``what`` otherwise."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} {path}: no such checkpoint; give a run's checkpoint.pt")
    try:
        ck = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # UnpicklingError for code or foreign objects, RuntimeError for non-checkpoints
        raise ConfigError(f"{what} {path} is refused: not a nestedtag checkpoint of plain weights "
                          f"({type(exc).__name__}: {str(exc).splitlines()[0][:100]}); nothing in it was run") from None
    if not isinstance(ck, dict) or "model" not in ck or "config" not in ck:
        raise ConfigError(f"{what} {path} is not a nestedtag checkpoint (no model and config)")
    return ck


def load_weights(model: torch.nn.Module, ck: dict, what: str) -> None:
    try:
        model.load_state_dict(ck["model"])
    except (RuntimeError, KeyError, TypeError) as exc:
        raise ConfigError(f"{what}: its weights do not fit this model ({str(exc).splitlines()[0][:120]}); it is "
                          "from another architecture or number of layers") from None
