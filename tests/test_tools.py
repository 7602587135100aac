"""tools/severe_misses.py: its tiles show the quad they are cut around, its sheet pads the last
row, its PNG is written whole or not at all, and a bad argument is one line, not a traceback."""

import importlib.util
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from nestedtag.io import _umask

_PATH = Path(__file__).resolve().parents[1] / "tools" / "severe_misses.py"


@pytest.fixture(scope="module")
def misses():
    spec = importlib.util.spec_from_file_location("severe_misses", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_tile_is_cut_around_its_quad(misses):
    img = np.zeros((400, 600), np.uint8)
    img[100:200, 300:400] = 255  # the quad's square, white on black
    q = np.array([[300, 100], [400, 100], [400, 200], [300, 200]], float)
    t = misses.tile(img, q, "7: 100 px, nothing found\nglare", size=180)
    assert t.shape == (180, 180) and t.dtype == np.uint8
    # the square fills the middle 100 / 180 of the tile (40 px of margin either side)
    assert t[90, 90] == 255 and t[60:120, 60:120].mean() > 250
    assert t[35:45, 5:20].mean() < 5  # margin beside the square: the black frame, under the label
    assert t[:30].max() == 255  # the label's text is written on top
    # a quad at the frame's edge: the crop is clipped, the tile keeps its size
    edge = misses.tile(img, q - [300, 100], "edge", size=120)
    assert edge.shape == (120, 120)


def test_the_sheet_pads_its_last_row(misses):
    tiles = [np.full((50, 50), 100 + k, np.uint8) for k in range(5)]
    s = misses.sheet(tiles, columns=4)
    assert s.shape == (100, 200)
    assert s[75, 25] == 104 and s[75, 75:].max() == 0
    with pytest.raises(ValueError, match="no tiles"):
        misses.sheet([])


def test_the_png_is_written_whole(misses, tmp_path):
    img = (np.arange(64 * 64) % 251).astype(np.uint8).reshape(64, 64)
    out = tmp_path / "sheet.png"
    misses.write_png(str(out), img)
    assert np.array_equal(cv2.imread(str(out), cv2.IMREAD_UNCHANGED), img)
    assert os.listdir(tmp_path) == ["sheet.png"]  # no temporary file left beside it
    assert (out.stat().st_mode & 0o777) == 0o666 & ~_umask()  # an ordinary file's permissions


def test_a_bad_argument_is_one_line(misses, tmp_path, capsys):
    assert misses.main(["--per-class", "0", "--out", str(tmp_path / "x.png")]) == 2
    assert misses.main(["--classes", "fog", "--out", str(tmp_path / "x.png")]) == 2
    assert misses.main(["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("severe_misses: ") for e in err), err
    assert "no severe class 'fog'" in err[1] and "is a folder" in err[2]
    assert not (tmp_path / "x.png").exists()
