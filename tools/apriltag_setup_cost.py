"""Measure libapriltag's set-up cost for tagCustom48h12 per max_hamming, and pad decode time.

Each max_hamming runs in a fresh process so peak RSS is its own.
Usage: python tools/apriltag_setup_cost.py [--hamming 0 1 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import numpy as np
from nestedtag.apriltag import AprilTagDetector, DetectorParams, load_family
load_family()
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
det = AprilTagDetector(DetectorParams(max_hamming=int(sys.argv[1])))
setup_s = time.perf_counter() - t0
rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
import cv2
from nestedtag.pad.generate import write_png
from nestedtag.pad import PadSpec
import tempfile, os
d = tempfile.mkdtemp()
write_png(PadSpec.nested(), os.path.join(d, "pad.png"), 150)
img = np.pad(cv2.imread(os.path.join(d, "pad.png"), 0), 40, constant_values=255)
det.detect(img)
ts = []
for _ in range(10):
    t = time.perf_counter(); n = len(det.detect(img)); ts.append(time.perf_counter() - t)
print(json.dumps({"max_hamming": int(sys.argv[1]), "setup_s": setup_s,
                  "setup_mb": (rss1 - rss0) / 1024, "pad_png_px": img.shape[0],
                  "decode_ms": 1000 * float(np.median(ts)), "tags": n}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hamming", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = []
    for h in a.hamming:
        r = subprocess.run([sys.executable, "-c", CHILD, str(h)], capture_output=True, text=True, check=True)
        rows.append(json.loads(r.stdout))
    if a.json:
        print(json.dumps(rows))
        return
    print(f"{'max_hamming':>11} {'setup s':>8} {'setup MB':>9} {'decode ms':>10}  (pad PNG, 150 dpi)")
    for r in rows:
        print(f"{r['max_hamming']:>11} {r['setup_s']:>8.2f} {r['setup_mb']:>9.0f} {r['decode_ms']:>10.1f}"
              f"  {r['pad_png_px']} px, {r['tags']} tags")


if __name__ == "__main__":
    main()
