"""Import a user's flight footage: auto-label with the decoder, propagate labels by tracking.

1. Every frame goes through the detector (decoder only). Decoded layers are labels.
2. For a layer not decoded in a frame but decoded within ``max_gap`` frames before
   or after, its corners are tracked there from the nearest decoded frame with
   pyramidal Lucas-Kanade optical flow, frame by frame. Those tracked labels are
   the hard cases the CNN is for (blur, glare, spray), so each is shown on a
   contact sheet (``contact_sheet.png``) for a person to review; delete
   ``labels/NNNNNN.json`` to reject a frame: the next import records it in
   ``rejected.json`` and never labels it again.

Memory is bounded whatever the length of the flight: the first pass keeps only the decoded
corners of each frame, the second reads the recording again with a window of
``2 * max_gap + 1`` frames. ``import.json`` records the source and settings (a re-import with
other ones is refused) and which frames were labelled; an interrupted import resumes.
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


def import_footage(source: str, pad: PadSpec, camera: Camera | None, out_dir: str | Path, max_gap: int = 8,
                   max_frames: int | None = None, progress: bool = True, topic: str | None = None,
                   camera_info_topic: str | None = None) -> dict:
    """camera None: a bag's own camera_info, else the bundled default camera."""
    from collections import deque

    from nestedtag.apriltag import as_gray_u8
    from nestedtag.detect import Detector, DetectorConfig
    from nestedtag.detect.candidates import CandidateConfig
    from nestedtag.sources import open_source

    from .format import clean_temp_files, label_paths, write_coco

    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    clean_temp_files(out)
    settings = {"source": str(source), "topic": topic, "pad": pad.to_dict(), "max_gap": max_gap,
                "max_frames": max_frames}
    state = _state(out, settings)
    present = {int(p.stem) for p in label_paths(out)}
    rejected = set(_read_json(out / "rejected.json", []))
    rejected |= {i for i in state.get("labelled", []) if i not in present}  # labels the user deleted in review
    atomic_write_text(out / "rejected.json", json.dumps(sorted(rejected)))

    def frames(desc):
        with open_source(source, topic=topic, camera_info_topic=camera_info_topic) as src:
            if src.live:
                from nestedtag.errors import ConfigError

                raise ConfigError(f"dataset import reads a recording twice; {source} is a live camera: record it first")
            it = src
            if progress:
                from tqdm import tqdm

                it = tqdm(src, total=len(src) or None, desc=desc, unit="frame")
            for i, _, frame in it:
                if max_frames is not None and i >= max_frames:
                    break
                yield i, as_gray_u8(frame)

    if camera is None:
        with open_source(source, topic=topic, camera_info_topic=camera_info_topic) as src:
            camera = (src.camera() if hasattr(src, "camera") else None) or Camera.default()
    # pass 1: decode; only the corners are kept
    det = Detector(pad, camera, DetectorConfig(candidates=CandidateConfig(enabled=False)))
    decoded: dict[int, dict[int, np.ndarray]] = {}
    n = 0
    for i, g in frames("decode"):
        n += 1
        res = det.detect(g)
        found = {d.layer: d.corners for d in res.layers if d.decoded}
        if found:
            decoded[i] = found
    det.close()

    # pass 2: a window of 2 * max_gap + 1 frames; a frame's labels are final once max_gap newer ones came
    window: deque = deque()  # (index, gray)
    labels: dict[int, dict[int, tuple]] = {}  # frame -> layer -> (corners, tracked, distance to its source)
    forward: dict[int, tuple] = {}  # layer -> (source index, corners in the newest frame)
    written, tracked_frames, labelled = 0, [], set(state.get("labelled", [])) - rejected

    def offer(j, k, pts, tracked, dist):
        prev = labels.setdefault(j, {}).get(k)
        if prev is None or dist < prev[2]:  # the nearer source's track wins; ties keep the earlier
            labels[j][k] = (pts, tracked, dist)

    def emit(j, gray):
        nonlocal written
        lab = labels.pop(j, None)
        if not lab or j in rejected:
            return
        labelled.add(j)
        if any(v[1] for v in lab.values()):
            tracked_frames.append(j)
        if j in present:
            return  # written by an earlier run (resume), maybe reviewed since: left alone
        _write_frame(out, j, gray, lab, pad, camera, source)
        written += 1

    for m, gray in frames("label"):
        window.append((m, gray))
        here = decoded.get(m, {})
        for k, c in here.items():
            offer(m, k, c, False, 0)
        for k in range(len(pad.layers)):  # forward tracks, one step
            if k in here:
                forward[k] = (m, here[k])
            elif k in forward:
                s, pts = forward[k]
                pts = _track(window[-2][1], gray, pts) if len(window) > 1 and window[-2][0] == m - 1 else None
                if pts is None or m - s > max_gap:
                    del forward[k]
                else:
                    forward[k] = (s, pts)
                    offer(m, k, pts, True, m - s)
        for k, c in here.items():  # backward tracks from a new source into the frames behind it
            pts = c
            for idx in range(len(window) - 2, -1, -1):
                j, g = window[idx]
                if m - j > max_gap or k in decoded.get(j, {}) or window[idx + 1][0] != j + 1:
                    break
                pts = _track(window[idx + 1][1], g, pts)
                if pts is None:
                    break
                offer(j, k, pts, True, m - j)
        while window and window[0][0] <= m - max_gap:
            j, g = window.popleft()
            emit(j, g)
    while window:
        j, g = window.popleft()
        emit(j, g)
    atomic_write_text(out / "import.json", json.dumps({**settings, "frames": n, "labelled": sorted(labelled)}))
    write_coco(out, pad)
    sheet = contact_sheet(out, [j for j in tracked_frames if (out / "labels" / f"{j:06d}.json").exists()]) \
        if tracked_frames else None
    return {"frames": n, "labelled": len(labelled), "decoded": len(decoded), "written": written,
            "tracked_frames": len(tracked_frames), "rejected": len(rejected),
            "contact_sheet": str(sheet) if sheet else None}


def _read_json(path: Path, default):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return default


def _state(out: Path, settings: dict) -> dict:
    """The last import's record; refused when it was made from another source or with other settings."""
    from nestedtag.errors import ConfigError

    old = _read_json(out / "import.json", None)
    if old is None:
        return {}
    norm = json.loads(json.dumps(settings))
    diff = [k for k in norm if old.get(k) != norm[k]]
    if diff:
        raise ConfigError(f"{out} holds an import with other settings ({', '.join(diff)} differ: "
                          f"{'; '.join(f'{k} {old.get(k)!r} -> {norm[k]!r}' for k in diff if k != 'pad')}): "
                          "import into another --out, or use the same source and settings")
    return old


def _write_frame(out: Path, j: int, gray: np.ndarray, lab: dict, pad: PadSpec, camera: Camera, source) -> None:
    import cv2

    name = f"images/{j:06d}.png"
    h, w = gray.shape
    ok, buf = cv2.imencode(".png", gray)
    atomic_write_bytes(out / name, buf.tobytes())
    layers = []
    for k, (c, tracked, _) in sorted(lab.items()):
        inside = bool(np.all(c >= 0) and np.all(c[:, 0] <= w - 1) and np.all(c[:, 1] <= h - 1))
        layers.append({"layer": k, "id": pad.layers[k].tag_id, "corners": np.round(c, 3).tolist(),
                       "in_view": inside, "width_px": round(mean_side(c), 2), "tracked": bool(tracked)})
    atomic_write_text(out / "labels" / f"{j:06d}.json", json.dumps(
        {"index": j, "file_name": name, "width": w, "height": h, "layers": layers, "source": str(source),
         "camera": {"K": camera.K.tolist(), "dist": camera.dist.tolist()}}))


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
