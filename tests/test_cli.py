"""The thin CLI: files written, user errors as one line and exit 2, python -m works."""

import subprocess
import sys

import numpy as np
import pytest

from nestedtag.cli import main


def test_pad_command_writes_everything(tmp_path, capsys):
    assert main(["pad", "--out", str(tmp_path), "--size", "0.4", "--dpi", "50", "--paper", "a3"]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["pad.pdf", "pad.png", "pad.svg", "pad.yaml", "pad_tiles.pdf"]
    assert "tag size 24 cm" in capsys.readouterr().out


def test_user_error_is_one_line_exit_2(tmp_path, capsys):
    assert main(["pad", "--out", str(tmp_path), "--ids", "3", "3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("nestedtag pad: error: tag id 3 is used twice")
    assert err.count("\n") == 1


def test_python_dash_m():
    r = subprocess.run([sys.executable, "-m", "nestedtag", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "pad" in r.stdout


def test_flight_side_imports_without_torch():
    code = ("import sys, nestedtag, nestedtag.cli, nestedtag.pad, nestedtag.apriltag, nestedtag.pad.generate,"
            " nestedtag.detect, nestedtag.geometry.pnp, nestedtag.scene, nestedtag.guidance, nestedtag.sim,"
            " nestedtag.geometry.frames, nestedtag.bench.detector, nestedtag.bench.hard, nestedtag.sources,"
            " nestedtag.detect.run, nestedtag.flight.fly, nestedtag.flight.mavlink, nestedtag.flight.boat;"
            "assert 'torch' not in sys.modules and 'albumentations' not in sys.modules, 'torch imported'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_missing_training_extra_is_one_line(monkeypatch, capsys, tmp_path):
    import builtins

    real_import = builtins.__import__

    def no_torch(name, *args, **kwargs):
        if name == "torch" or name.startswith("torch."):
            raise ModuleNotFoundError("No module named 'torch'", name="torch")
        return real_import(name, *args, **kwargs)

    import sys as _sys

    for mod in [m for m in _sys.modules if m.startswith("nestedtag.training")]:
        monkeypatch.delitem(_sys.modules, mod)
    monkeypatch.setattr(builtins, "__import__", no_torch)
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    assert "pip install 'nestedtag[train]'" in capsys.readouterr().err


def test_bench_json_is_strict_json(capsys):
    """`--json` output parses with a strict parser (no NaN / Infinity tokens): here the severe
    hard set, one frame per class; every class and pair is reported with an interval."""
    import json

    from nestedtag.bench.severe import CLASSES, MISSES
    from nestedtag.cli import main
    from nestedtag.io import json_text

    assert json_text({"a": float("inf"), "b": [float("nan"), 1.5]}) == '{"a": null, "b": [null, 1.5]}'
    assert main(["bench", "--hard", "--severe", "--frames", "1", "--clutter", "2", "--json"]) == 0

    def refuse(token):
        raise ValueError(f"not strict JSON: {token}")

    r = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert set(r["by_class"]) == {"+".join(c) for c in CLASSES} and r["frames"] == len(CLASSES)
    assert all(0 <= s["pose_ci"][0] <= s["pose_ci"][1] <= 1 for s in r["by_class"].values())
    # each frame is a right pose, a wrong one, or a miss of one kind (MISSES), some of them small
    assert all(s["pose"] + s["wrong_pose"] + sum(s["misses"].values()) == s["frames"]
               and set(s["misses"]) == set(MISSES) and 0 <= s["small_misses"] <= sum(s["misses"].values())
               for s in r["by_class"].values())
    assert r["ids"] == [0, 1, 2] and r["verifier"] == "bundled, for this pad"
    # another pad: measured with the bundled any-pad model, and the report says which model ran
    assert main(["bench", "--hard", "--severe", "--frames", "1", "--clutter", "0", "--ids", "7", "23", "101",
                 "--json"]) == 0
    r = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert r["ids"] == [7, 23, 101] and r["verifier"] == "bundled, for any pad"


def test_severe_video_bench_reports_each_way_of_running(capsys):
    """`bench --hard --severe --video --json`: strict JSON, the classes asked for (`--classes`;
    every class is the strict-JSON test's, on frames), the adverse frames counted for raw
    libapriltag, frames alone, and video without and with tracking. A class that is not one is
    one clear line naming those that are."""
    import json

    from nestedtag.cli import main

    assert main(["bench", "--hard", "--severe", "--video", "--frames", "1", "--classes", "glare+occlusion",
                 "motion_blur", "--json"]) == 0
    r = json.loads(capsys.readouterr().out, parse_constant=lambda t: 1 / 0)
    assert set(r["by_class"]) == {"glare+occlusion", "motion_blur"} and r["adverse_frames"] == 6 * 2
    assert set(r["rate"]) == {"raw", "frames alone", "video, no tracking", "video"}
    assert all(0 <= lo <= hi <= 1 for lo, hi in r["ci"].values())
    assert main(["bench", "--video"]) == 2  # not without --hard --severe: one clear error
    assert "--hard --severe --video" in capsys.readouterr().err
    assert main(["bench", "--hard", "--severe", "--classes", "motion-blur"]) == 2
    err = capsys.readouterr().err
    assert "no severe class 'motion-blur'" in err and "motion_blur+occlusion" in err and "Traceback" not in err
    assert main(["bench", "--classes", "glare"]) == 2  # not without --hard --severe
    assert "--hard --severe" in capsys.readouterr().err
    assert main(["bench", "--hard", "--severe", "--video", "--model", "m.onnx"]) == 2  # not silently ignored
    assert "drop --model" in capsys.readouterr().err


def test_a_frame_without_a_pose_is_told_by_what_it_found():
    """The severe bench's misses: nothing found, layers found (kept or refused) but no pose from
    them, or a pose flagged implausible."""
    from types import SimpleNamespace as NS

    from nestedtag.bench.severe import MISSES, _miss

    assert _miss(NS(pose=None, layers=(), rejected=())) == MISSES[0] == "nothing found"
    assert _miss(NS(pose=None, layers=(), rejected=("a refused layer",))) == MISSES[1]
    assert _miss(NS(pose=None, layers=("a kept layer",), rejected=())) == MISSES[1]
    assert _miss(NS(pose=NS(good=False), layers=("a layer",), rejected=())) == MISSES[2]


def test_wilson_interval_matches_the_textbook():
    from nestedtag.bench.severe import wilson

    # Wilson (1927) 95 % intervals worked by hand: 0/n has upper bound z^2 / (n + z^2), n/n lower n / (n + z^2)
    np.testing.assert_allclose(wilson(10, 20), (0.2993, 0.7007), atol=1e-4)
    np.testing.assert_allclose(wilson(0, 20), (0.0, 0.1611), atol=1e-4)
    np.testing.assert_allclose(wilson(20, 20), (0.8389, 1.0), atol=1e-4)


def test_train_corners_makes_frames_trains_and_exports(tmp_path, capsys):
    """`nestedtag train-corners`: frames made where missing, a model trained and exported; a
    folder without frames to load is one clear line."""
    pytest.importorskip("torch")
    out = tmp_path / "run"
    assert main(["train-corners", "--data", str(tmp_path / "data"), "--frames", "3", "--seeds", "4",
                 "--out", str(out), "--epochs", "1", "--export", str(out / "c.onnx"), "--quiet"]) == 0
    assert (tmp_path / "data" / "corners-4-000.npz").exists() and (out / "c.onnx").exists()
    assert "best validation loss" in capsys.readouterr().out
    from nestedtag.datasets.corners import load_corner_set
    from nestedtag.errors import NestedtagError

    with pytest.raises(NestedtagError, match="no corner shards"):
        load_corner_set(tmp_path / "empty")
