"""The libapriltag binding: struct layouts against the installed headers, decoding, leaks, bad input."""

import ctypes
import os
import shutil
import subprocess
import textwrap

import numpy as np
import pytest

from nestedtag import apriltag
from nestedtag.apriltag import AprilTagDetector, DetectorParams, load_family, tag_image

HEADER = "/usr/include/apriltag/apriltag.h"


def _c_layout(tmp_path):
    """sizeof and offsetof of every mirrored struct, as the C compiler sees the headers."""
    lines = []
    for cname, cls in apriltag.STRUCTS.items():
        lines.append(f'printf("{cname} size %zu\\n", sizeof(struct {cname}));')
        for fname, _ in cls._fields_:
            lines.append(f'printf("{cname}.{fname} %zu\\n", offsetof(struct {cname}, {fname}));')
    src = textwrap.dedent("""
        #include <stdio.h>
        #include <stddef.h>
        #include <apriltag/apriltag.h>
        #include <apriltag/common/image_types.h>
        #include <apriltag/common/zarray.h>
        int main(void) {
        %s
        return 0; }
    """) % "\n".join(lines)
    (tmp_path / "layout.c").write_text(src)
    exe = tmp_path / "layout"
    subprocess.run(["gcc", "-I/usr/include/apriltag", str(tmp_path / "layout.c"), "-o", str(exe)],
                   check=True, capture_output=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    return dict(line.rsplit(" ", 1) for line in out.splitlines())


@pytest.mark.skipif(not os.path.exists(HEADER) or shutil.which("gcc") is None,
                    reason="needs libapriltag-dev and gcc (make install brings both)")
def test_struct_layouts_match_installed_headers(tmp_path):
    c = _c_layout(tmp_path)
    for cname, cls in apriltag.STRUCTS.items():
        assert ctypes.sizeof(cls) == int(c[f"{cname} size"]), cname
        for fname, _ in cls._fields_:
            assert getattr(cls, fname).offset == int(c[f"{cname}.{fname}"]), f"{cname}.{fname}"


def test_family_is_tagcustom48h12():
    f = load_family()
    assert (f.name, f.nbits, f.total_width, f.width_at_border, f.reversed_border) == (
        "tagCustom48h12", 48, 10, 6, True)
    assert f.ncodes == 42211 and f.min_hamming == 12


def _upright(tag_id, cell_px=20, pad=60):
    im = np.kron(tag_image(tag_id), np.ones((cell_px, cell_px), np.uint8))
    return np.pad(im, pad, constant_values=255)


def test_decodes_and_corner_order_is_bl_br_tr_tl():
    img = _upright(7)
    with AprilTagDetector() as det:
        (d,) = det.detect(img)
    assert d.id == 7 and d.hamming == 0
    # border edge at cells 2 and 8 -> pixels 60+40 = 100 and 60+160 = 220; edges at -0.5
    lo, hi = 99.5, 219.5
    want = np.array([[lo, hi], [hi, hi], [hi, lo], [lo, lo]])
    np.testing.assert_allclose(d.corners, want, atol=0.5)
    np.testing.assert_allclose(d.center, [(lo + hi) / 2] * 2, atol=0.5)
    # the homography maps tag coordinates (-1, 1) to corner 0
    p = d.homography @ np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(p[:2] / p[2], d.corners[0], atol=1e-6)


def test_accepts_bgr_bgra_noncontiguous():
    gray = _upright(3)
    bgr = np.repeat(gray[:, :, None], 3, axis=2)
    bgra = np.concatenate([bgr, np.full_like(gray[:, :, None], 255)], axis=2)
    wide = np.full((gray.shape[0], 2 * gray.shape[1]), 255, np.uint8)
    wide[:, ::2] = gray
    strided = wide[:, ::2]  # the same pixels, every other byte of a wider buffer
    with AprilTagDetector() as det:
        ref = det.detect(gray)
        assert [d.id for d in ref] == [3]
        assert not strided.flags["C_CONTIGUOUS"]
        for img in (bgr, bgra, np.asfortranarray(gray), gray[:, :, None], strided):
            got = det.detect(img)
            assert [d.id for d in got] == [3]
            np.testing.assert_allclose(got[0].corners, ref[0].corners, atol=1e-9)


@pytest.mark.parametrize("img, match", [
    (np.zeros((0, 0), np.uint8), "too small"),
    (np.zeros((50, 50), np.float32), "must be uint8"),
    (np.zeros((50, 50, 2), np.uint8), r"must be \(H, W\)"),
    (np.zeros((5, 5, 5, 5), np.uint8), r"must be \(H, W\)"),
])
def test_garbage_input_is_refused_clearly(img, match):
    with AprilTagDetector() as det, pytest.raises(ValueError, match=match):
        det.detect(img)


def test_not_an_array():
    with AprilTagDetector() as det, pytest.raises(TypeError, match="numpy array"):
        det.detect([[0, 1]])


@pytest.mark.parametrize("kwargs, match", [
    ({"quad_decimate": 0.5}, "quad_decimate must be >= 1"),
    ({"nthreads": 0}, "nthreads must be >= 1"),
    ({"max_hamming": 4}, "max_hamming must be 0, 1, 2 or 3"),
    ({"quad_sigma": -1}, "quad_sigma must be >= 0"),
    ({"decode_sharpening": -1}, "decode_sharpening must be >= 0"),
    ({"min_white_black_diff": 300}, "min_white_black_diff must be in 0..255"),
])
def test_params_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DetectorParams(**kwargs)


def test_contrast_floor_reaches_libapriltag():
    """A tag printed at 20 grey levels of contrast decodes under libapriltag's floor (5), not above it."""
    faint = (118 + _upright(5).astype(np.int16) * 20 // 255).astype(np.uint8)
    with AprilTagDetector(DetectorParams(min_white_black_diff=5)) as det:
        assert [d.id for d in det.detect(faint)] == [5]
    with AprilTagDetector(DetectorParams(min_white_black_diff=30)) as det:
        assert det.detect(faint) == []


def test_closed_detector_refuses():
    det = AprilTagDetector()
    det.close()
    det.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        det.detect(_upright(1))


def _rss_kb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux /proc")
def test_no_leak_over_thousands_of_detections():
    img = np.hstack([_upright(i, cell_px=4, pad=8) for i in range(4)])
    with AprilTagDetector(DetectorParams(quad_decimate=1.0)) as det:
        for _ in range(300):  # warm up allocator pools
            det.detect(img)
        before = _rss_kb()
        for _ in range(2500):
            assert len(det.detect(img)) == 4
        grown = _rss_kb() - before
    # 10000 detections; leaking even one 3x3 matd (88 B) per detection is about 1 MB
    assert grown < 1024, f"RSS grew by {grown} kB"
    for _ in range(20):  # create/destroy cycles free the quick-decode table (MBs) too
        AprilTagDetector().close()
    assert _rss_kb() - before < 2048


def test_missing_library_gives_one_line_with_the_fix(monkeypatch):
    monkeypatch.setattr(apriltag, "_lib", None)
    monkeypatch.setattr(apriltag, "LIBRARY_SONAME", "libapriltag-not-here.so.99")
    monkeypatch.setattr(apriltag.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(apriltag.AprilTagLibraryError, match=r"sudo apt-get install libapriltag3") as e:
        AprilTagDetector()
    assert "\n" not in str(e.value)
