"""Frame sources with the files users have: corrupt frames skipped and counted, any bit depth."""

import numpy as np
import pytest

from nestedtag.sources import open_source, to_uint8


def _corrupt_mjpeg(path, n=30, bad=(10, 11, 12)):
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (160, 120))
    for k in range(n):
        w.write(np.full((120, 160, 3), k * 8, np.uint8))
    w.release()
    b = bytearray(path.read_bytes())
    soi = [i for i in range(len(b) - 1) if b[i] == 0xFF and b[i + 1] == 0xD8]
    for f in bad:  # destroy those frames' JPEG data inside the file
        b[soi[f]:soi[f] + 200] = bytes(200)
    path.write_bytes(bytes(b))


def test_a_corrupt_video_frame_is_skipped_and_the_run_goes_on(tmp_path):
    _corrupt_mjpeg(tmp_path / "v.avi")
    with open_source(str(tmp_path / "v.avi")) as src:
        got = [i for i, _, _ in src]
        assert src.bad_frames == 3
    assert len(got) == 27 and got[9:11] == [9, 13] and got[-1] == 29


def test_detect_summary_counts_bad_frames(tmp_path, capsys):
    from nestedtag.cli import main
    from nestedtag.pad import PadSpec

    _corrupt_mjpeg(tmp_path / "v.avi")
    PadSpec.nested().save(tmp_path / "pad.yaml")
    assert main(["detect", str(tmp_path / "v.avi"), "--pad", str(tmp_path / "pad.yaml"), "--quiet",
                 "--no-verifier", "--out", str(tmp_path / "d.jsonl")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("27 frames") and "3 could not be decoded (skipped)" in out
    assert len((tmp_path / "d.jsonl").read_text().splitlines()) == 27


def test_detect_on_a_recording_gives_every_frame_every_stage(tmp_path, monkeypatch):
    """search_every (the costly retries on every third frame while nothing is seen) is for live
    frames: a recording waits for the detector, so `detect` on a file reads every frame fully."""
    import nestedtag.detect.run as run
    from nestedtag.cli import main
    from nestedtag.pad import PadSpec

    got = []
    real = run.Detector
    monkeypatch.setattr(run, "Detector", lambda pad, cam, config, verifier: got.append(config)
                        or real(pad, cam, config, verifier))
    _corrupt_mjpeg(tmp_path / "v.avi")
    PadSpec.nested().save(tmp_path / "pad.yaml")
    assert main(["detect", str(tmp_path / "v.avi"), "--pad", str(tmp_path / "pad.yaml"), "--quiet",
                 "--no-verifier"]) == 0
    assert [c.search_every for c in got] == [1]


def test_unreadable_and_tiny_images_are_skipped_and_counted(tmp_path, capsys):
    import cv2

    from nestedtag.cli import main
    from nestedtag.pad import PadSpec

    (tmp_path / "f").mkdir()
    cv2.imwrite(str(tmp_path / "f" / "0.png"), np.zeros((64, 64), np.uint8))
    (tmp_path / "f" / "1.png").write_bytes(b"not a png")
    cv2.imwrite(str(tmp_path / "f" / "2.png"), np.zeros((4, 4), np.uint8))  # too small to hold a tag
    PadSpec.nested().save(tmp_path / "pad.yaml")
    assert main(["detect", str(tmp_path / "f"), "--pad", str(tmp_path / "pad.yaml"), "--quiet", "--no-verifier"]) == 0
    assert "1 frames" in capsys.readouterr().out.splitlines()[0]


@pytest.mark.parametrize("img, want_max", [
    (np.array([[0, 4095]], np.uint16), 255),  # a 12-bit sensor in a 16-bit file: not 15 (>> 8)
    (np.array([[0, 65535]], np.uint16), 255),
    (np.array([[-5, 1023]], np.int16), 255),
    (np.array([[0.0, 1.0]], np.float32), 255),
    (np.array([[0.0, 0.5]], np.float64), 128),
    (np.array([[0.0, 400.0]], np.float32), 255),
])
def test_any_bit_depth_becomes_8_bit_without_losing_the_range(img, want_max):
    out = to_uint8(img)
    assert out.dtype == np.uint8 and out.max() == want_max and out.min() == 0


def test_a_12_bit_png_is_detected(tmp_path, spec):
    import cv2

    from nestedtag import Camera, Detector
    from nestedtag.scene import look_at, render_pad

    cam = Camera.default()
    R, t = look_at((0.2, 0.1, 2.0), (0, 0, 0))
    img12 = render_pad(spec, cam, R, t, 0.4).image.astype(np.uint16) << 4  # 0..4080
    cv2.imwrite(str(tmp_path / "a.png"), img12)
    with open_source(str(tmp_path / "a.png")) as src:
        (_, _, frame), = list(src)
    assert Detector(spec, cam, verifier=None).detect(frame).pose is not None
