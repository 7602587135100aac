"""Checkpoints: what a training run saves, and loading one without running code.

A bundled ONNX verifier can start a fine-tune too (``load_onnx_weights``): its tensors are
data, read without running anything; its batch norms were folded into the convs on export,
so they are unfolded as identities and re-centred on the training patches
(``recentre_batchnorm``) before training moves them.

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

__all__ = ["load_checkpoint", "rng_state", "set_rng_state", "load_weights", "load_onnx_weights",
           "recentre_batchnorm"]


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


def load_onnx_weights(model: torch.nn.Module, path: str | Path, any_ids: bool, what: str = "--init") -> None:
    """Load an exported verifier's weights (training/export.py) into ``model``, in place.

    The FPN and heads keep their names in the ONNX file. The backbone's conv + batch norm
    pairs were folded on export into one conv with a bias (``w * x + b``); they are taken in
    the graph's order and unfolded as the conv ``w`` and a batch norm that adds ``b`` (mean 0,
    variance 1 - eps, scale 1): the same function, exactly. ``any_ids``: what the run trains
    (the file's ``nestedtag.classes`` metadata must agree: a default-pad model's classes are
    layers, an any-pad model's count the layers inside). ConfigError naming ``what`` otherwise.
    """
    import onnx
    from onnx import numpy_helper

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} {path}: no such file; give an exported verifier .onnx, 'bundled', or a run's "
                          "checkpoint.pt")
    try:
        m = onnx.load(str(path))
    except Exception as exc:  # DecodeError and friends for a file that is not ONNX
        raise ConfigError(f"{what} {path} is not an ONNX model ({type(exc).__name__}); give a verifier "
                          "exported by `nestedtag train --export` or a run's checkpoint.pt") from None
    meta = {p.key: p.value for p in m.metadata_props}
    classes = meta.get("nestedtag.classes", "layer")  # files exported before the metadata are default-pad models
    if (classes == "layers_inside") != any_ids:
        raise ConfigError(f"{what} {path} is {'an any-pad' if classes == 'layers_inside' else 'a default-pad'} "
                          f"verifier; {'add' if not any_ids else 'drop'} --any-ids to fine-tune it")
    init = {t.name: numpy_helper.to_array(t) for t in m.graph.initializer}
    state = model.state_dict()
    new = {k: torch.from_numpy(init[k].copy()) for k in state if k in init}
    convs = [n for n in m.graph.node if n.op_type == "Conv" and n.input[1] not in state]
    folded = [(name, mod) for name, mod in model.named_modules() if isinstance(mod, torch.nn.BatchNorm2d)]
    if len(convs) != len(folded):
        raise ConfigError(f"{what} {path}: {len(convs)} folded convs for the model's {len(folded)} batch norms; "
                          "it is from another architecture")
    for (bn_name, bn), node in zip(folded, convs):
        conv_name = bn_name.rsplit(".", 1)[0] + ".0"  # _conv: Sequential(conv, bn, relu)
        w, b = init[node.input[1]], init[node.input[2]]
        new[conv_name + ".weight"] = torch.from_numpy(w.copy())
        new[bn_name + ".weight"] = torch.ones(len(b))
        new[bn_name + ".bias"] = torch.from_numpy(b.copy())
        new[bn_name + ".running_mean"] = torch.zeros(len(b))
        new[bn_name + ".running_var"] = torch.full((len(b),), 1.0 - bn.eps)
        new[bn_name + ".num_batches_tracked"] = torch.zeros((), dtype=torch.long)
    missing = sorted(set(state) - set(new))
    wrong = [k for k in new if k in state and tuple(new[k].shape) != tuple(state[k].shape)]
    if missing or wrong:
        raise ConfigError(f"{what} {path}: its weights do not fit this model (missing {missing[:3]}, shape differs "
                          f"{wrong[:3]}); it is from another architecture or number of layers")
    model.load_state_dict(new)


@torch.no_grad()
def recentre_batchnorm(model: torch.nn.Module, batches) -> None:
    """Move every batch norm's running statistics to those of its inputs on ``batches``
    (tensors), changing its scale and shift so that the model in eval mode computes the same
    function. After ``load_onnx_weights`` the statistics are an identity's; training mode
    normalises by the batch's own, so without this the first steps would see another network.
    Per batch norm: y = g (z - m) / s + b is kept with m, s -> the data's mean and
    sqrt(var + eps): g' = g s' / s, b' = b + g (m' - m) / s.
    """
    bns = [mod for mod in model.modules() if isinstance(mod, torch.nn.BatchNorm2d)]
    sums = {id(bn): [0.0, 0.0, 0] for bn in bns}

    def hook(bn, inputs, _out):
        z = inputs[0].double()
        acc = sums[id(bn)]
        acc[0] = acc[0] + z.sum(dim=(0, 2, 3))
        acc[1] = acc[1] + (z * z).sum(dim=(0, 2, 3))
        acc[2] += z.numel() // z.shape[1]

    was_training = model.training
    model.eval()  # the function as loaded, layer by layer
    handles = [bn.register_forward_hook(hook) for bn in bns]
    try:
        for x in batches:
            model(x)
    finally:
        for h in handles:
            h.remove()
    for bn in bns:
        s1, s2, n = sums[id(bn)]
        if n == 0:
            raise ValueError("recentre_batchnorm needs at least one batch")
        mean = (s1 / n).float()
        var = (s2 / n - (s1 / n) ** 2).clamp_min(0).float()
        s_old = torch.sqrt(bn.running_var + bn.eps)
        s_new = torch.sqrt(var + bn.eps)
        bn.bias += bn.weight * (mean - bn.running_mean) / s_old
        bn.weight *= s_new / s_old
        bn.running_mean.copy_(mean)
        bn.running_var.copy_(var)
    model.train(was_training)
