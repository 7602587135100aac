"""Every subcommand with the user mistakes a review found: one line on stderr, exit 2, no traceback.

Outputs are checked before any work, numeric flags in the parser, files when they are read.
"""

import os

import numpy as np
import pytest

from nestedtag.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    from nestedtag.geometry.camera import Camera
    from nestedtag.pad import PadSpec

    PadSpec.nested().save(d / "pad.yaml")
    (d / "afile").write_text("x")
    (d / "binary.yaml").write_bytes(bytes(range(256)) * 4)
    (d / "text.onnx").write_text("not a model")
    (d / "frames").mkdir()
    import cv2

    cv2.imwrite(str(d / "frames" / "a.png"), np.zeros((64, 64), np.uint8))
    info = Camera.default().to_camera_info()
    info["camera_matrix"]["data"][2] = float("nan")
    import yaml

    (d / "nan_camera.yaml").write_text(yaml.safe_dump(info))
    (d / "board.yaml").write_text("type: chessboard\nsquares: [9, 6]\nsquare_mm: 25\n")
    return d


CASES = [
    # pad
    ("pad --out {d}/p --size 50 --dpi 2400", "px square"),
    ("pad --out {d}/p --size 1000 --dpi 10", "argument --size: 1000 must be <= 100"),
    ("pad --out {d}/p --ids 3 3", "tag id 3 is used twice"),
    ("pad --out {d}/afile", "--out {d}/afile is a file"),
    ("pad --out {d}/afile/sub", "is a file, not a folder"),
    ("pad --out {d}/p --ids 1 2 3 4 5 6", "at most 5 layers"),
    ("pad --out {d}/p --size -1", "argument --size: -1 must be > 0"),
    ("pad --out {d}/p --ids 1.7", "argument --ids: '1.7' is not an integer"),
    ("pad --out {d}/p --dpi 5", "argument --dpi: 5 must be >= 10"),
    # detect
    ("detect {d}/nothing.mp4 --pad {d}/pad.yaml", "does not exist"),
    ("detect {d}/frames --pad {d}/missing.yaml", "can't read pad spec"),
    ("detect {d}/frames --pad {d}/binary.yaml", "is not a text file"),
    ("detect {d}/frames --pad {d}/pad.yaml --camera {d}/nan_camera.yaml", "NaN or inf"),
    ("detect {d}/frames --pad {d}/pad.yaml --out {d}", "is a folder; give a file name"),
    ("detect {d}/frames --pad {d}/pad.yaml --video {d}/afile/v.mp4", "is a file, not a folder"),
    ("detect {d}/frames --pad {d}/pad.yaml --max-frames 0", "argument --max-frames: 0 must be >= 1"),
    # bench
    ("bench --frames 0", "argument --frames: 0 must be >= 1"),
    ("bench --seed -1", "argument --seed: -1 must be >= 0"),
    ("bench --hard --ids 7 23 101", "--ids is for `nestedtag bench` and `nestedtag bench --hard --severe`"),
    ("bench --ids 3 3 --frames 1", "tag id 3 is used twice"),
    ("bench --hard --frames 1 --clutter 0 --model {d}/none.onnx", "no such file"),
    ("bench --hard --frames 1 --clutter 0 --model {d}/text.onnx", "is not an ONNX model"),
    # land
    ("land --sim --runs 0", "argument --runs: 0 must be >= 1"),
    ("land --sim --jobs 0", "argument --jobs: 0 must be >= 1"),
    ("land --sim --plot {d}/afile/x", "is a file, not a folder"),
    ("land --sim --scenario stormy", "unknown scenario 'stormy'"),
    ("land --sim --controller wobbly", "unknown controller 'wobbly'"),
    ("land --scenario paper", "needs --sim"),
    # fly
    ("fly --connect udpout:127.0.0.1:9 --camera sim --boat udp:0.0.0.0:99999 --pad {d}/pad.yaml --wait 0.1",
     "port 99999 is not 1..65535"),
    ("fly --connect udpout:127.0.0.1:9 --camera sim --boat mavlink:udpin:0.0.0.0:1@abc --pad {d}/pad.yaml --wait 0.1",
     "system id after @ must be an integer"),
    ("fly --connect udpout:127.0.0.1:9 --camera sim --pad {d}/pad.yaml --wait 0.1", "add --boat sim"),
    ("fly --connect udpout:127.0.0.1:9 --camera sim --boat sim --pad {d}/pad.yaml --rate 0", "argument --rate"),
    ("fly --connect udpout:127.0.0.1:9 --camera sim --boat sim --pad {d}/pad.yaml --log {d}", "is a folder"),
    ("fly --connect bogus:x --camera sim --boat sim --pad {d}/pad.yaml", "can't open MAVLink connection"),
    # dataset
    ("dataset synth --out {d}/ds --count 0", "argument --count: 0 must be >= 1"),
    ("dataset synth --out {d}/ds --shard 3/2", "need 0 <= K < N"),
    ("dataset synth --out {d}/ds --size 10", "--size WxH"),
    ("dataset synth --out {d}/ds --background-only 2", "argument --background-only: 2 must be <= 1"),
    ("dataset synth --out {d}/ds --severe-kinds low_contrast glare", "give --severe F too"),
    ("dataset synth --out {d}/ds --severe 0.5 --severe-kinds fog glare", "must be 2 or more different ones of"),
    ("dataset import --out {d}/ds", "needs SOURCE"),
    ("dataset synth --out {d}/afile", "is a file"),
    # train
    ("train --data {d}/ds --out {d}/run --epochs 0", "argument --epochs: 0 must be >= 1"),
    ("train --data {d}/ds --out {d}/run --lr nan", "not a finite number"),
    ("train --data {d}/nothing --out {d}/run", "is not a nestedtag dataset"),
    ("train --data {d}/nothing --out {d}/afile/run", "is a file, not a folder"),
    # eval
    ("eval --model {d}/none.onnx --data {d}/nothing --threshold 2", "argument --threshold: 2 must be <= 1"),
    ("eval --model {d}/none.onnx --data {d}/nothing", "is not a nestedtag dataset"),
    # calib and calibrate
    ("calib board --out {d}/b --squares 9", "must look like 9x6"),
    ("calib board --out {d}/b --square-mm 0", "argument --square-mm: 0 must be > 0"),
    ("calib board --out {d}/afile", "is a file"),
    ("calibrate {d}/nothing --board {d}/board.yaml --out {d}/cam.yaml", "does not exist"),
    ("calibrate {d}/frames --board {d}/missing.yaml --out {d}/cam.yaml", "can't read board spec"),
    ("calibrate {d}/frames --board {d}/board.yaml --out {d}", "is a folder"),
    ("calibrate {d}/frames --board {d}/board.yaml --out {d}/cam.yaml --quiet", "the board was not found in any frame"),
    # demo
    ("demo --out {d}/afile/x", "is a file, not a folder"),
]


@pytest.mark.parametrize("argv, expect", CASES, ids=[c[0].split()[0] + ": " + c[1][:40] for c in CASES])
def test_user_mistake_is_one_line_exit_2(files, capsys, argv, expect):
    args = argv.format(d=files).split()
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse: the flag itself is wrong
        rc = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert rc == 2, err
    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("20")]  # log lines have a date
    assert len(lines) == 1, err
    assert lines[0].startswith(f"nestedtag {args[0]}: error: ") or lines[0].startswith("nestedtag: error"), err
    assert expect.format(d=files) in lines[0], err


def test_argparse_errors_are_one_line_too(capsys):
    with pytest.raises(SystemExit) as e:
        main(["land", "--bogus"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and "unrecognized arguments: --bogus" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere: a read-only folder can't be made here")
def test_read_only_output_folder(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    assert main(["pad", "--out", str(ro / "p")]) == 2
    assert "is not writable" in capsys.readouterr().err
