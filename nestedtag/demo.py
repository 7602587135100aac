"""``make demo``: the main job on built-in defaults.

Generates the default pad into the output folder, then decodes its own PNG
back with libapriltag and prints what it found against the spec.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["run_demo"]


def run_demo(out_dir: str | Path = "out") -> int:
    import cv2

    from .apriltag import AprilTagDetector
    from .generate import write_pad
    from .pad import PadSpec
    from .texture import pixels_from_pad

    spec = PadSpec.nested()
    out = write_pad(spec, out_dir, dpi=150)
    print(f"pad written to {out.svg.parent}/ (pad.svg, pad.pdf, pad.png, pad.yaml)")
    img = cv2.imread(str(out.png), cv2.IMREAD_GRAYSCALE)
    img = cv2.copyMakeBorder(img, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)  # quiet zone
    npix = img.shape[0] - 80
    with AprilTagDetector() as det:
        found = {d.id: d for d in det.detect(img)}
    ok = True
    for k, layer in enumerate(spec.layers):
        d = found.get(layer.tag_id)
        if d is None:
            print(f"layer {k} id {layer.tag_id}: NOT decoded")
            ok = False
            continue
        want = pixels_from_pad(layer.corners_m, spec.size_m, npix) + 40
        err = np.abs(d.corners - want).max()
        print(f"layer {k} id {layer.tag_id} ({layer.total_width_m * 100:g} cm): decoded, "
              f"hamming {d.hamming}, margin {d.decision_margin:.0f}, corner error {err:.2f} px")
    return 0 if ok else 1

