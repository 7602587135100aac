"""``make demo``: the main job on built-in defaults.

1. Generates the default pad into the output folder and decodes its own PNG
   back with libapriltag, printing what it found against the spec.
2. Flies one simulated landing on the moving boat (the paper's scenario, the
   tuned controller) with the camera in the loop, prints the summary and
   writes the paper's Fig. 5 and Fig. 7 as PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["run_demo"]


def run_demo(out_dir: str | Path = "out") -> int:
    import cv2

    from nestedtag.pad.generate import write_pad
    from nestedtag.pad.texture import pixels_from_pad

    from .apriltag import AprilTagDetector
    from .pad import PadSpec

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
    if not ok:
        return 1
    import time

    from nestedtag.guidance.presets import get_controller
    from nestedtag.sim.plots import plot_errors, plot_trajectories
    from nestedtag.sim.report import format_landing

    from .sim import get_scenario, simulate

    print("\nflying a simulated landing (paper scenario, tuned controller, camera in the loop) ...")
    t0 = time.perf_counter()
    res = simulate(get_scenario("paper"), get_controller("tuned"), seed=0)
    wall = time.perf_counter() - t0
    print(format_landing(res.summary))
    sim_s = res.log["t"][-1]
    print(f"  {sim_s:.1f} s simulated in {wall:.1f} s wall ({sim_s / wall:.2f}x real time)")
    f5 = plot_trajectories(res, Path(out_dir) / "fig5_trajectories.png")
    f7 = plot_errors(res, Path(out_dir) / "fig7_errors.png")
    print(f"figures: {f5}, {f7}")
    return 0 if res.summary["landed"] else 1

