"""libapriltag's local-contrast floor (qtp.min_white_black_diff): decode time against decodes lost.

Runs libapriltag alone (decimate 2, one thread) at each floor on the `nestedtag bench`
frames and on the `bench --hard` frames, and counts, per frame, tag ids that the default
floor (5) decodes and this floor does not. docs/detector.md quotes its output.

Usage: python tools/contrast_floor.py [--floors 5 20 30 40 60] [--hard 160]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _run(images, floor):
    from nestedtag.apriltag import AprilTagDetector, DetectorParams

    found, ms = [], []
    with AprilTagDetector(DetectorParams(min_white_black_diff=floor)) as det:
        for im in images[:3]:
            det.detect(im)
        for im in images:
            t0 = time.perf_counter()
            found.append({d.id for d in det.detect(im)})
            ms.append((time.perf_counter() - t0) * 1e3)
    return found, np.array(ms)


def main() -> None:
    from nestedtag import Camera, PadSpec
    from nestedtag.bench.detector import BenchConfig, bench_frames
    from nestedtag.bench.hard import KINDS, hard_frames

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--floors", type=int, nargs="+", default=[5, 20, 30, 40, 60])
    ap.add_argument("--hard", type=int, default=160, help="hard frames (default 160, as bench --hard)")
    a = ap.parse_args()
    spec, cam = PadSpec.nested(), Camera.default()
    bench = bench_frames(spec, cam, BenchConfig())
    noisy = np.array([f.degraded for f in bench])
    hard = hard_frames(spec, cam, a.hard)
    kinds = [k for k, _, _ in hard]
    base, _ = _run([f.image for f in bench], 5)
    hbase, _ = _run([im for _, im, _ in hard], 5)

    def lost(f, b, sel=None):
        return sum(len(y - x) for i, (x, y) in enumerate(zip(f, b)) if sel is None or sel[i])

    print(f"{'floor':>5}  {'noisy ms':>8}  {'clean ms':>8}  {'lost (bench)':>12}  lost on hard frames by kind")
    for floor in a.floors:
        f, ms = _run([fr.image for fr in bench], floor)
        hf, _ = _run([im for _, im, _ in hard], floor)
        by_kind = ", ".join(f"{k} {lost(hf, hbase, [kk == k for kk in kinds])}" for k in KINDS)
        print(f"{floor:5d}  {np.median(ms[noisy]):8.2f}  {np.median(ms[~noisy]):8.2f}  {lost(f, base):12d}  {by_kind}"
              f"  (of {sum(len(s) for s in hbase)} decodes)")


if __name__ == "__main__":
    main()
