"""The import contract: every part of nestedtag imports only from the parts below it.

    base (errors, io, apriltag) <- geometry <- bags, foxglove <- sources <- pad <- scene <- detect
        <- guidance <- sim <- flight <- datasets, calib <- training <- bench <- demo <- cli

The flight side (everything up to flight) never imports datasets/training/calib. Read
statically from the source (function-local imports count too), so a lazy import
cannot hide a wrong-direction edge.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RANK = {
    "errors": 0, "io": 1, "apriltag": 1,
    "geometry": 2, "framesource": 2.2, "bags": 2.3, "foxglove": 2.3, "sources": 2.5,
    "pad": 3, "scene": 4, "detect": 5, "guidance": 6, "sim": 7, "flight": 8,
    "datasets": 9, "calib": 9, "training": 10, "bench": 11, "demo": 12, "cli": 13, "__main__": 14,
    "nestedtag": 5.5,  # the package's __init__, the public façade: re-exports up to detect
}
FOLDERS = {"nestedtag": "nestedtag", "datasets": "nestedtag.datasets", "training": "nestedtag.training",
           "calib": "nestedtag.calib"}


def _modules():
    for folder, package in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("").parts
            parts = package.split(".") + [p for p in rel if p != "__init__"]
            yield path, ".".join(parts), path.name == "__init__.py"


def _part(module: str) -> str | None:
    """The contract's name for a nestedtag module: nestedtag.geometry.camera -> geometry."""
    parts = module.split(".")
    if parts[0] != "nestedtag":
        return None
    return parts[1] if len(parts) > 1 else "nestedtag"


def _imports(path: Path, module: str, is_package: bool):
    package = module if is_package else module.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            if target == "nestedtag":  # `from nestedtag import x`: x is the part, or a name of the façade
                for a in node.names:
                    yield node.lineno, f"nestedtag.{a.name}" if a.name in RANK else "nestedtag"
            else:
                yield node.lineno, target


EDGES = [(path, module, line, target) for path, module, is_pkg in _modules()
         for line, target in _imports(path, module, is_pkg) if _part(target) is not None]


def test_every_part_is_ranked():
    parts = {_part(m) for _, m, _ in _modules()}
    assert parts <= set(RANK), f"add {sorted(parts - set(RANK))} to the contract (RANK) and to docs/ARCHITECTURE.md"


def test_no_upward_or_sideways_import():
    bad = []
    for path, module, line, target in EDGES:
        src, dst = _part(module), _part(target)
        if dst != src and RANK[dst] >= RANK[src]:
            bad.append(f"{path.relative_to(ROOT)}:{line} {src} -> {dst} ({target})")
    assert not bad, "wrong-direction imports:\n" + "\n".join(bad)


@pytest.mark.parametrize("heavy", ["torch", "torchvision", "albumentations", "skimage", "onnx"])
def test_flight_side_never_imports_the_training_stack(heavy):
    flight = [(p, line) for p, m, _ in _modules() for line, t in _imports(p, m, p.name == "__init__.py")
              if RANK.get(_part(m), 99) <= RANK["flight"] and t.split(".")[0] == heavy]
    assert not flight, flight


def test_the_contract_test_sees_a_wrong_edge(tmp_path):
    """The checker itself can fail: an upward import written into a module is reported."""
    fake = tmp_path / "pnp.py"
    fake.write_text("from ..detect import Detector\n")
    targets = [t for _, t in _imports(fake, "nestedtag.geometry.pnp", False)]
    assert targets == ["nestedtag.detect"]
    assert RANK[_part(targets[0])] > RANK["geometry"]
