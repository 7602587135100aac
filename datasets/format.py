"""One on-disk format for synthetic and real data: images + per-frame labels + COCO JSON.

    DIR/images/000123.png       the frame
    DIR/labels/000123.json      its label (written last: its presence marks the frame done)
    DIR/annotations.json        COCO keypoints: category = layer, keypoints = the 4 corners
                                (libapriltag's order), plus pose and camera per image

COCO readers (pycocotools, FiftyOne, CVAT) open ``annotations.json`` as is.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nestedtag.errors import ConfigError
from nestedtag.io import atomic_write_text
from nestedtag.pad import PadSpec

__all__ = ["DatasetError", "Frame", "write_coco", "load_frames", "require_dataset", "label_paths", "read_label",
           "image_path", "clean_temp_files"]

KEYPOINTS = ["bottom_left", "bottom_right", "top_right", "top_left"]


class DatasetError(ConfigError):
    """A dataset folder that can't be used; the message names the file and the fix."""


@dataclass(frozen=True, eq=False)
class Frame:
    path: Path
    label: dict

    @property
    def layers(self) -> list[dict]:
        return self.label["layers"]


def label_paths(data_dir: str | Path) -> list[Path]:
    """The labels of a dataset, NNNNNN.json in frame order (never the hidden temporaries of an
    interrupted write, which end in .json too)."""
    return sorted(p for p in (Path(data_dir) / "labels").glob("[0-9]*.json") if p.stem.isdigit())


def read_label(p: Path) -> dict | None:
    """A label, or None when it is truncated or not JSON (a resume redraws that frame)."""
    try:
        lab = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return lab if isinstance(lab, dict) else None


def image_path(data_dir: str | Path, lab: dict, label_file: Path) -> Path:
    """The label's image, which must lie inside the dataset folder: a ``file_name`` such as
    ``../../../../etc/passwd`` is refused."""
    root = Path(data_dir).resolve()
    name = lab.get("file_name", "")
    p = (root / name).resolve()
    if not isinstance(name, str) or not name or root not in p.parents:
        raise DatasetError(f"{label_file}: file_name {name!r} points outside the dataset folder {root}; "
                           "labels may only name images inside it")
    return p


def clean_temp_files(data_dir: str | Path) -> int:
    """Remove the temporaries a killed build left in images/ and labels/ (resume calls it)."""
    from nestedtag.io import remove_temp_files

    d = Path(data_dir)
    return sum(remove_temp_files(d / sub) for sub in ("images", "labels")) + remove_temp_files(d)


def write_coco(out_dir: str | Path, spec: PadSpec) -> Path:
    out = Path(out_dir)
    images, anns = [], []
    for p in label_paths(out):
        lab = read_label(p)
        if lab is None:
            continue
        images.append({"id": lab["index"], "file_name": lab["file_name"], "width": lab["width"],
                       "height": lab["height"], "pose": lab.get("pose"), "camera": lab.get("camera"),
                       "source": lab.get("source", "synthetic")})
        for L in lab["layers"]:
            c = np.asarray(L["corners"], float)
            x0, y0 = c.min(axis=0)
            x1, y1 = c.max(axis=0)
            anns.append({"id": len(anns) + 1, "image_id": lab["index"], "category_id": L["layer"] + 1,
                         "keypoints": [v for xy in c.tolist() for v in (xy[0], xy[1], 2)], "num_keypoints": 4,
                         "bbox": [float(x0), float(y0), float(x1 - x0), float(y1 - y0)],
                         "area": float((x1 - x0) * (y1 - y0)), "iscrowd": 0,
                         "in_view": L["in_view"], "tracked": L.get("tracked", False)})
    cats = [{"id": k + 1, "name": f"layer{k}", "supercategory": "pad", "tag_id": layer.tag_id,
             "keypoints": KEYPOINTS, "skeleton": [[1, 2], [2, 3], [3, 4], [4, 1]]}
            for k, layer in enumerate(spec.layers)]
    path = out / "annotations.json"
    atomic_write_text(path, json.dumps({"info": {"description": "nestedtag pad dataset"}, "images": images,
                                        "annotations": anns, "categories": cats}))
    return path


def require_dataset(data_dir: str | Path) -> Path:
    """The folder as a Path; DatasetError naming the fix when it is no dataset (no labels/)."""
    d = Path(data_dir)
    if not (d / "labels").is_dir():
        raise DatasetError(f"{d} is not a nestedtag dataset (no labels/ folder); build one with "
                           "`nestedtag dataset synth --out DIR` or `nestedtag dataset import VIDEO`")
    return d


def load_frames(data_dir: str | Path) -> list[Frame]:
    """Every labelled frame, checked: image present, JSON parses, corners inside the image."""
    d = require_dataset(data_dir)
    frames = []
    for p in label_paths(d):
        lab = read_label(p)
        if lab is None:
            raise DatasetError(f"{p} is corrupt JSON; delete it and rebuild: the build resumes and redraws just "
                               "that frame")
        img = image_path(d, lab, p)
        if not img.is_file():
            raise DatasetError(f"{p} names {img}, which is missing; delete the label and rebuild to redraw it")
        w, h = lab["width"], lab["height"]
        for L in lab["layers"]:
            c = np.asarray(L["corners"], float)
            if L.get("in_view") and (c.min() < -0.5 or np.any(c[:, 0] > w - 0.5) or np.any(c[:, 1] > h - 0.5)):
                raise DatasetError(f"{p}: layer {L['layer']} is marked in view but its corners "
                                   f"{np.round(c, 1).tolist()} leave the {w}x{h} image; fix or drop the label")
        frames.append(Frame(img, lab))
    if not frames:
        raise DatasetError(f"{d}/labels has no labels; the dataset is empty")
    return frames
