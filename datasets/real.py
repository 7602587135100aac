"""Import a user's flight footage: auto-label with the decoder, propagate labels by tracking.

1. Every frame goes through the detector (decoder only). Decoded layers are labels.
2. For a layer not decoded in a frame but decoded within ``max_gap`` frames before
   or after, its corners are tracked there from the nearest decoded frame with
   pyramidal Lucas-Kanade optical flow, frame by frame. Those tracked labels are
   the hard cases the CNN is for (blur, glare, spray), so each is shown on a
   contact sheet (``contact_sheet.png``) for a person to review; delete
   ``labels/NNNNNN.json`` to reject a frame, then run the import again to
   rebuild annotations.json (frames already written are kept).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nestedtag.geometry.camera import Camera
from nestedtag.geometry.quad import mean_side
from nestedtag.io import atomic_write_bytes, atomic_write_text
from nestedtag.pad import PadSpec

__all__ = ["import_footage", "contact_sheet"]


def _track(prev_gray, gray, pts):
    import cv2

    nxt, st, err = cv2.calcOpticalFlowPyrLK(prev_gray, gray, pts.astype(np.float32).reshape(-1, 1, 2), None,
                                            winSize=(21, 21), maxLevel=3,
                                            criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    back, st2, _ = cv2.calcOpticalFlowPyrLK(gray, prev_gray, nxt, None, winSize=(21, 21), maxLevel=3)
    ok = st.ravel().astype(bool) & st2.ravel().astype(bool)
    fb = np.linalg.norm(back.reshape(-1, 2) - pts.reshape(-1, 2), axis=1)  # forward-backward check
    if not ok.all() or fb.max() > max(1.5, 0.03 * mean_side(pts)):
        return None
    return nxt.reshape(-1, 2).astype(np.float64)


def import_footage(source: str, pad: PadSpec, camera: Camera, out_dir: str | Path, max_gap: int = 8,
                   max_frames: int | None = None, progress: bool = True) -> dict:
    import cv2

    from nestedtag.apriltag import as_gray_u8
    from nestedtag.detect import Detector, DetectorConfig
    from nestedtag.detect.candidates import CandidateConfig
    from nestedtag.sources import open_source

    from .format import write_coco

    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    det = Detector(pad, camera, DetectorConfig(candidates=CandidateConfig(enabled=False)))
    grays, decoded = [], []
    with open_source(source) as src:
        it = src
        if progress:
            from tqdm import tqdm

            it = tqdm(src, total=len(src) or None, desc="decode", unit="frame")
        for i, _, frame in it:
            if max_frames is not None and i >= max_frames:
                break
            g = as_gray_u8(frame)
            grays.append(g)
            res = det.detect(g)
            decoded.append({d.layer: d.corners for d in res.layers if d.decoded})
    det.close()
    n = len(grays)
    # per frame and layer: (corners, tracked, frames from the decoded source)
    labels: list[dict[int, tuple]] = [{k: (c, False, 0) for k, c in d.items()} for d in decoded]
    for k in range(len(pad.layers)):
        have = [i for i in range(n) if k in decoded[i]]
        for src_i in have:  # track forward and backward into undecoded gaps
            for step in (1, -1):
                pts, j = decoded[src_i][k], src_i + step
                while 0 <= j < n and abs(j - src_i) <= max_gap and k not in decoded[j]:
                    pts = _track(grays[j - step], grays[j], pts)
                    if pts is None:
                        break
                    prev = labels[j].get(k)
                    if prev is None or abs(j - src_i) < prev[2]:  # keep the track from the nearer source
                        labels[j][k] = (pts, True, abs(j - src_i))
                    j += step
    tracked_frames = []
    for i in range(n):
        if not labels[i]:
            continue
        name = f"images/{i:06d}.png"
        h, w = grays[i].shape
        ok, buf = cv2.imencode(".png", grays[i])
        atomic_write_bytes(out / name, buf.tobytes())
        layers = []
        for k, v in sorted(labels[i].items()):
            c = v[0]
            inside = bool(np.all(c >= 0) and np.all(c[:, 0] <= w - 1) and np.all(c[:, 1] <= h - 1))
            width = mean_side(c)
            layers.append({"layer": k, "id": pad.layers[k].tag_id, "corners": np.round(c, 3).tolist(),
                           "in_view": inside, "width_px": round(width, 2), "tracked": bool(v[1])})
        if any(L["tracked"] for L in layers):
            tracked_frames.append(i)
        atomic_write_text(out / "labels" / f"{i:06d}.json", json.dumps(
            {"index": i, "file_name": name, "width": w, "height": h, "layers": layers, "source": str(source),
             "camera": {"K": camera.K.tolist(), "dist": camera.dist.tolist()}}))
    write_coco(out, pad)
    sheet = contact_sheet(out, tracked_frames) if tracked_frames else None
    return {"frames": n, "labelled": sum(1 for x in labels if x), "decoded": sum(1 for d in decoded if d),
            "tracked_frames": len(tracked_frames), "contact_sheet": str(sheet) if sheet else None}


def contact_sheet(data_dir: str | Path, indices: list[int], cols: int = 6, cell: int = 200) -> Path:
    """A grid of the tracked labels, each crop around the layer with its outline, for review."""
    import cv2

    d = Path(data_dir)
    tiles = []
    for i in indices[:120]:
        lab = json.loads((d / "labels" / f"{i:06d}.json").read_text())
        img = cv2.cvtColor(cv2.imread(str(d / lab["file_name"]), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR)
        for L in lab["layers"]:
            if not L.get("tracked"):
                continue
            c = np.asarray(L["corners"])
            m = c.mean(0)
            s = max(40.0, 1.6 * L["width_px"])
            x0, y0 = (m - s).astype(int)
            M = np.array([[cell / (2 * s), 0, -x0 * cell / (2 * s)], [0, cell / (2 * s), -y0 * cell / (2 * s)]])
            crop = cv2.warpAffine(img, M, (cell, cell), borderMode=cv2.BORDER_CONSTANT)
            q = (np.hstack([c, np.ones((4, 1))]) @ M.T).round().astype(np.int32)
            cv2.polylines(crop, [q], True, (0, 0, 255), 1, cv2.LINE_AA)
            cv2.putText(crop, f"#{i} L{L['layer']}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 255), 1)
            tiles.append(crop)
    rows = [tiles[r:r + cols] for r in range(0, len(tiles), cols)]
    rows[-1] = rows[-1] + [np.zeros((cell, cell, 3), np.uint8)] * (cols - len(rows[-1]))
    sheet = np.vstack([np.hstack(r) for r in rows])
    path = d / "contact_sheet.png"
    ok, buf = cv2.imencode(".png", sheet)
    atomic_write_bytes(path, buf.tobytes())
    return path
