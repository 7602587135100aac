"""Pad spec geometry, frames, YAML round trip, and every validation error by message."""

import numpy as np
import pytest

from nestedtag.apriltag import tag_image
from nestedtag.pad import HOLE, Layer, PadSpec, PadSpecError, tag_cells


def test_default_pad_is_80_16_3p2_cm(spec):
    assert [layer.tag_id for layer in spec.layers] == [0, 1, 2]
    np.testing.assert_allclose([layer.total_width_m for layer in spec.layers], [0.8, 0.16, 0.032])
    np.testing.assert_allclose([layer.tag_size_m for layer in spec.layers], [0.48, 0.096, 0.0192])


def test_corners_in_pad_frame_x_right_y_up(spec):
    c = spec.layers[0].corners_m
    # libapriltag's order: bottom-left, bottom-right, top-right, top-left as printed
    np.testing.assert_allclose(c, [[-0.24, -0.24, 0], [0.24, -0.24, 0], [0.24, 0.24, 0], [-0.24, 0.24, 0]])
    # counter-clockwise seen from +z (from the camera side)
    v1, v2 = c[1] - c[0], c[2] - c[1]
    assert np.cross(v1, v2)[2] > 0
    # computed once per layer and shared: read-only, so no caller can move the pad for the others
    assert spec.layers[0].corners_m is c
    with pytest.raises(ValueError, match="read-only"):
        c[0, 0] = 1.0


def test_cell_corners_grid(spec):
    g = spec.layers[1].cell_corners_m
    assert g.shape == (11, 11, 3)
    np.testing.assert_allclose(g[0, 0], [-0.08, 0.08, 0])  # top-left as printed
    np.testing.assert_allclose(g[10, 10], [0.08, -0.08, 0])
    # the detection corners are cell corners 2 and 8
    np.testing.assert_allclose(g[8, 2], spec.layers[1].corners_m[0])
    np.testing.assert_allclose(g[2, 8], spec.layers[1].corners_m[2])


@pytest.mark.parametrize("tag_id", [0, 1, 2, 17, 4242, 42210])
def test_cells_match_libapriltag_apriltag_to_image(tag_id):
    cells, ref = tag_cells(tag_id), tag_image(tag_id)
    keep = cells != HOLE
    assert (cells == HOLE).sum() == 4
    np.testing.assert_array_equal(cells[keep], (ref[keep] > 0).astype(np.uint8))


def test_yaml_round_trip(tmp_path, spec):
    p = tmp_path / "pad.yaml"
    spec.save(p)
    assert PadSpec.load(p) == spec
    text = p.read_text()
    assert "tag_size_m: 0.48" in text


@pytest.mark.parametrize("make, match", [
    (lambda: PadSpec.nested(ids=(0, 1, 1)), "tag id 1 is used twice"),
    (lambda: PadSpec.nested(ids=(0, 42211)), r"tag id 42211 is outside tagCustom48h12's range 0..42210"),
    (lambda: PadSpec.nested(ids=(-1,)), "outside tagCustom48h12's range"),
    (lambda: PadSpec.nested(size_m=0), "pad size must be a positive number"),
    (lambda: PadSpec.nested(ids=()), "at least one layer id"),
    (lambda: PadSpec((Layer(0, 0.8), Layer(1, 0.2))), r"must be 1/5 of layer 0 \(0.8 m\), i.e. 0.16 m"),
    (lambda: PadSpec((Layer(0, 0.8), Layer(1, 0.16, (0.1, 0)))), "must sit in the centre hole"),
    (lambda: PadSpec((Layer(0, -0.8),)), "total_width_m must be a positive number"),
    (lambda: PadSpec(()), "at least one layer"),
    (lambda: PadSpec((Layer(0, 0.8),), family="tag36h11"), "family 'tag36h11' is not supported"),
])
def test_validation_errors(make, match):
    with pytest.raises(PadSpecError, match=match):
        make()


@pytest.mark.parametrize("text, match", [
    ("layers: [", "is not valid YAML"),
    ("just a string", "expected a mapping with a 'layers' list"),
    ("layers: 3", "'layers' must be a list"),
    ("layers: [{id: 0}]", "layer 0 needs 'id' and 'total_width_m'"),
    ("layers: [{id: 0, total_width_m: big}]", "non-numeric field"),
    ("units: cm\nlayers: []", "units must be 'm'"),
    ("layers: [{id: 0, total_width_m: 0.8, tag_size_m: 0.8}]",
     r"tag_size_m 0.8 but a tagCustom48h12 tag 0.8 m wide has tag size 0.48 m \(0.6 x total width\)"),
])
def test_bad_yaml_files(tmp_path, text, match):
    p = tmp_path / "pad.yaml"
    p.write_text(text)
    with pytest.raises(PadSpecError, match=match):
        PadSpec.load(p)


def test_missing_file(tmp_path):
    with pytest.raises(PadSpecError, match="can't read pad spec .*make one with `nestedtag pad"):
        PadSpec.load(tmp_path / "nope.yaml")
