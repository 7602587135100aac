"""Printed outputs round-trip through libapriltag: PNG and the PDF rasterised by poppler."""

import shutil
import subprocess

import cv2
import numpy as np
import pytest

from nestedtag.apriltag import AprilTagDetector
from nestedtag.pad import PadSpec, PadSpecError
from nestedtag.pad.generate import MARGIN_MM, png_size_px, write_pad, write_png, write_tiles
from nestedtag.pad.texture import pad_image, pixels_from_pad


def _check_decodes(img, spec, npix, offset_px, tol=0.5):
    with AprilTagDetector() as det:
        found = {d.id: d for d in det.detect(img)}
    assert sorted(found) == sorted(layer.tag_id for layer in spec.layers)
    for layer in spec.layers:
        want = pixels_from_pad(layer.corners_m, spec.size_m, npix) + offset_px
        err = np.abs(found[layer.tag_id].corners - want).max()
        assert err < tol, f"layer {layer.tag_id}: corner error {err:.3f} px"


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    out = tmp_path_factory.mktemp("pad")
    spec = PadSpec.nested()
    return spec, write_pad(spec, out, dpi=150, paper="a4")


def test_png_exact_size_and_round_trip(outputs):
    spec, out = outputs
    img = cv2.imread(str(out.png), cv2.IMREAD_UNCHANGED)
    n = png_size_px(0.8, 150)
    assert img.shape == (n, n) == (4724, 4724)
    assert b"pHYs" in out.png.read_bytes()[:100]
    _check_decodes(np.pad(img, 30, constant_values=255), spec, n, 30)


@pytest.mark.parametrize("dpi", [72, 300, 600])
def test_png_size_formula(tmp_path, dpi):
    spec = PadSpec.nested(size_m=0.1, ids=(5, 6))
    n = write_png(spec, tmp_path / "p.png", dpi)
    assert n == round(0.1 / 0.0254 * dpi)
    assert cv2.imread(str(tmp_path / "p.png"), cv2.IMREAD_UNCHANGED).shape == (n, n)


def test_area_averaged_raster_is_exact():
    spec = PadSpec.nested()
    # the mean of a raster equals the white fraction at any resolution
    means = [float(pad_image(spec, n).mean()) for n in (97, 500, 2500)]
    np.testing.assert_allclose(means, means[-1], atol=1e-5)
    # bands stitch to the whole
    whole = pad_image(spec, 301)
    bands = np.vstack([pad_image(spec, 301, rows=slice(a, min(301, a + 77))) for a in range(0, 301, 77)])
    np.testing.assert_allclose(bands, whole, atol=1e-6)


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="needs poppler-utils (make install brings it)")
def test_pdf_rasterised_round_trip(outputs, tmp_path):
    spec, out = outputs
    dpi = 150
    subprocess.run(["pdftoppm", "-r", str(dpi), "-gray", "-png", str(out.pdf), str(tmp_path / "r")], check=True)
    img = cv2.imread(str(next(tmp_path.glob("r*.png"))), cv2.IMREAD_GRAYSCALE)
    page_mm = 800 + 2 * MARGIN_MM
    assert abs(img.shape[0] - page_mm / 25.4 * dpi) <= 1
    npix = 0.8 / 0.0254 * dpi
    _check_decodes(img, spec, npix, MARGIN_MM / 25.4 * dpi)


@pytest.mark.skipif(shutil.which("pdfinfo") is None, reason="needs poppler-utils")
def test_vector_outputs_are_exact_size(outputs):
    spec, out = outputs
    info = subprocess.run(["pdfinfo", str(out.pdf)], capture_output=True, text=True, check=True).stdout
    pts = (800 + 2 * MARGIN_MM) / 25.4 * 72
    assert f"{pts:.1f} x {pts:.1f} pts" in info
    head = out.svg.read_text()[:1000]
    assert f'width="{pts:.6f}pt"' in head
    tiles = subprocess.run(["pdfinfo", str(out.tiles)], capture_output=True, text=True, check=True).stdout
    assert "(A4)" in tiles
    assert "Pages:           21" in tiles  # page 1 (how to assemble) + 4 rows x 5 columns


def test_tiles_on_letter_and_bad_paper(tmp_path):
    spec = PadSpec.nested(size_m=0.3)
    assert write_tiles(spec, tmp_path / "t.pdf", "letter") == 4
    with pytest.raises(PadSpecError, match="--paper must be one of a4, a3, letter or none"):
        write_tiles(spec, tmp_path / "t.pdf", "a5")


def test_bad_dpi(tmp_path, spec):
    with pytest.raises(PadSpecError, match="--dpi must be between 10 and 2400"):
        write_png(spec, tmp_path / "p.png", 5)


def test_outputs_written_atomically(tmp_path, spec, monkeypatch):
    """A writer that fails leaves neither a partial file nor temporaries behind."""
    import nestedtag.pad.generate as g

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(g, "pad_image", boom)
    with pytest.raises(RuntimeError):
        write_png(spec, tmp_path / "pad.png", 50)
    assert list(tmp_path.iterdir()) == []
