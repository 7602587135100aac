"""What the detector misses on `bench --hard --severe` frames: a contact sheet of those frames.

Draws the severe frames of the chosen classes (seeded, as ``nestedtag bench --hard --severe
--classes ...`` draws a subset), runs the detector on each, and writes one PNG with a tile per
frame without a right pose. Each tile is the frame around the outer tag (its printed square and
40 % more on every side), labelled with the frame's index, its class, the outer tag's width in
pixels and why it has no right pose (nothing found, found but refused, pose flagged, wrong pose).
docs/detector.md shows its output for seed 10093.

Usage: python tools/severe_misses.py --seed 10093 --per-class 40 \\
           --classes low_contrast+motion_blur glare+occlusion --out misses.png
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

TILE_PX = 240
COLUMNS = 4
MARGIN = 0.4  # of the outer tag's width, on every side of its square


def tile(image: np.ndarray, corners: np.ndarray, label: str, size: int = TILE_PX) -> np.ndarray:
    """(size, size) uint8: ``image`` around the quad ``corners`` (4, 2) with MARGIN of its width
    on every side (clipped to the frame), scaled to ``size``, ``label`` written on top (a line
    for each of its lines, split at "\\n")."""
    import cv2

    c = np.asarray(corners, float)
    width = float(np.ptp(c[:, 0]) + np.ptp(c[:, 1])) / 2
    h, w = image.shape[:2]
    x0, y0 = np.clip(np.floor(c.min(axis=0) - MARGIN * width), 0, [w - 1, h - 1]).astype(int)
    x1, y1 = np.clip(np.ceil(c.max(axis=0) + MARGIN * width), [x0 + 1, y0 + 1], [w, h]).astype(int)
    crop = image[y0:y1, x0:x1]
    crop = crop if crop.ndim == 2 else cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY)
    side = max(crop.shape)
    square = np.zeros((side, side), np.uint8)
    square[:crop.shape[0], :crop.shape[1]] = crop
    out = cv2.resize(square, (size, size), interpolation=cv2.INTER_AREA if side > size else cv2.INTER_NEAREST)
    lines = label.split("\n")
    cv2.rectangle(out, (0, 0), (size - 1, 4 + 14 * len(lines)), 0, -1)
    for k, text in enumerate(lines):
        cv2.putText(out, text, (3, 13 + 14 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.38, 255, 1, cv2.LINE_AA)
    return out


def sheet(tiles: list[np.ndarray], columns: int = COLUMNS) -> np.ndarray:
    """The tiles (all the same square size) in rows of ``columns``, the last row padded black."""
    if not tiles:
        raise ValueError("no tiles: every frame had a right pose")
    size = tiles[0].shape[0]
    rows = [tiles[k:k + columns] for k in range(0, len(tiles), columns)]
    rows[-1] = rows[-1] + [np.zeros((size, size), np.uint8)] * (columns - len(rows[-1]))
    return np.vstack([np.hstack(r) for r in rows])


def write_png(path: str, image: np.ndarray) -> None:
    """``image`` to ``path`` as PNG, whole or not at all (nestedtag.io's atomic write)."""
    import cv2

    from nestedtag.io import atomic_write_bytes

    ok, data = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise OSError(f"could not encode {path} as PNG")
    atomic_write_bytes(path, data.tobytes())


def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    from nestedtag import Camera, PadSpec
    from nestedtag.bench.severe import _judged, _miss, parse_classes, severe_frames
    from nestedtag.detect import Detector
    from nestedtag.errors import ConfigError
    from nestedtag.io import check_output_file

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=10093)
    ap.add_argument("--per-class", type=int, default=40, help="frames per class (default 40)")
    ap.add_argument("--classes", nargs="+", default=None, help="as bench --hard --severe names them (default: all)")
    ap.add_argument("--ids", type=int, nargs="+", default=[0, 1, 2], help="the pad's tag ids, outermost first")
    ap.add_argument("--max-tiles", type=int, default=24)
    ap.add_argument("--tile-px", type=int, default=TILE_PX, help=f"each tile's side (default {TILE_PX})")
    ap.add_argument("--out", default="severe_misses.png")
    a = ap.parse_args(argv)
    try:
        if a.per_class < 1 or a.max_tiles < 1 or a.tile_px < 64:
            raise ConfigError(f"--per-class and --max-tiles must be >= 1 and --tile-px >= 64, got {a.per_class}, "
                              f"{a.max_tiles} and {a.tile_px}")
        check_output_file(a.out, "--out")
        classes = parse_classes(a.classes)
        spec = PadSpec.nested(ids=tuple(a.ids))
    except (ConfigError, ValueError) as e:
        print(f"severe_misses: {e}", file=sys.stderr)
        return 2
    cam = Camera.default()
    det = Detector(spec, cam)
    tiles, missed = [], 0
    frames = severe_frames(spec, cam, a.per_class, a.seed, classes)
    for i, (cls, img, r) in enumerate(tqdm(frames, desc="severe frames", unit="frame")):
        det.reset()
        res = det.detect(img)
        right = _judged(res.pose, r)
        if right:
            continue
        missed += 1
        if len(tiles) < a.max_tiles:
            why = "wrong pose" if right is False else _miss(res)
            outer = r.layers[0]
            tiles.append(tile(img, outer.corners, f"{i}: {outer.width_px:.0f} px, {why}\n{cls}", a.tile_px))
    det.close()
    print(f"{missed} of {len(frames)} frames without a right pose; {len(tiles)} shown")
    if tiles:
        write_png(a.out, sheet(tiles))
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
