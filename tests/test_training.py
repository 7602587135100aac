"""Datasets and the verifier CNN: a tiny seeded dataset, a few training steps, resume, ONNX, DDP."""

import copy
import json
import os
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from nestedtag.datasets.format import DatasetError, load_frames  # noqa: E402
from nestedtag.datasets.patches import load_patches  # noqa: E402
from nestedtag.datasets.synthetic import SynthConfig, build_synthetic, frame_params  # noqa: E402


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    build_synthetic(d, SynthConfig(count=24, seed=3), progress=False)
    return d


def test_same_seed_same_bytes(tmp_path, tiny):
    build_synthetic(tmp_path, SynthConfig(count=24, seed=3), shard=(1, 2), progress=False)
    build_synthetic(tmp_path, SynthConfig(count=24, seed=3), shard=(0, 2), progress=False)
    for i in (0, 5, 11, 23):
        assert (tmp_path / f"images/{i:06d}.png").read_bytes() == (tiny / f"images/{i:06d}.png").read_bytes()
    assert frame_params(SynthConfig(seed=3), 7) == frame_params(SynthConfig(seed=3), 7)


def test_resume_redraws_only_missing(tmp_path):
    cfg = SynthConfig(count=6, seed=1)
    assert build_synthetic(tmp_path, cfg, progress=False) == 6
    (tmp_path / "labels/000002.json").unlink()
    assert build_synthetic(tmp_path, cfg, progress=False) == 1


def test_background_only_set_for_false_positives(tmp_path):
    """--background-only 1: every frame a negative (a false-positive test set), same draws otherwise."""
    cfg = SynthConfig(count=4, seed=3, background_only=1.0)
    build_synthetic(tmp_path, cfg, progress=False)
    assert all(not f.layers for f in load_frames(tmp_path))
    p, q = frame_params(cfg, 2), frame_params(SynthConfig(count=4, seed=3), 2)
    assert p["background_only"] and p["height_m"] == q["height_m"]
    with pytest.raises(ValueError, match=r"must be a share in \[0, 1\]"):
        SynthConfig(background_only=1.5)


def test_coco_round_trip(tiny):
    coco = json.loads((tiny / "annotations.json").read_text())
    assert len(coco["images"]) == 24
    assert [c["keypoints"] for c in coco["categories"]][0] == ["bottom_left", "bottom_right", "top_right", "top_left"]
    frames = {f.label["index"]: f for f in load_frames(tiny)}
    for a in coco["annotations"][:10]:
        L = [x for x in frames[a["image_id"]].layers if x["layer"] == a["category_id"] - 1][0]
        np.testing.assert_allclose(np.asarray(a["keypoints"]).reshape(4, 3)[:, :2], L["corners"])


def test_bad_data_clear_errors(tmp_path, tiny):
    import shutil

    d = tmp_path / "bad"
    shutil.copytree(tiny, d)
    (d / "labels/000001.json").write_text("{not json")
    with pytest.raises(DatasetError, match="000001.json is corrupt JSON"):
        load_frames(d)
    (d / "labels/000001.json").unlink()
    (d / "images/000002.png").unlink()
    with pytest.raises(DatasetError, match="which is missing"):
        load_frames(d)
    (d / "labels/000002.json").unlink()
    lab = json.loads((d / "labels/000003.json").read_text())
    lab["layers"] = [{"layer": 0, "id": 0, "corners": [[-50, 0], [10, 0], [10, 10], [0, 10]], "in_view": True,
                      "width_px": 10}]
    (d / "labels/000003.json").write_text(json.dumps(lab))
    with pytest.raises(DatasetError, match="leave the 640x360 image"):
        load_frames(d)
    with pytest.raises(DatasetError, match="not a nestedtag dataset"):
        load_frames(tmp_path / "nothing")


def test_patches_have_both_classes(tiny):
    X, C, R, O, F = load_patches(tiny, 3)
    assert X.shape[1:] == (48, 48) and (C == 3).any() and (C < 3).any()
    assert set(np.unique(R[C < 3])) <= {0, 1, 2, 3}


def test_random_pads_draw_their_own_ids_after_the_fixed_pad_draws(tmp_path):
    """--random-pads: each frame a pad of 2 or 3 distinct random ids (labels say which); every
    other draw is that of the fixed-pad dataset (same pose, background, effects)."""
    fixed, rand = SynthConfig(count=12, seed=4), SynthConfig(count=12, seed=4, random_pads=True)
    for i in range(12):
        p, q = frame_params(rand, i), frame_params(fixed, i)
        assert {k: v for k, v in p.items() if k != "ids"} == q
        assert len(p["ids"]) in (2, 3) and len(set(p["ids"])) == len(p["ids"])
    assert len({tuple(frame_params(rand, i)["ids"]) for i in range(12)}) == 12
    assert {len(frame_params(rand, i)["ids"]) for i in range(40)} == {2, 3}
    build_synthetic(tmp_path, rand, progress=False)
    for f in load_frames(tmp_path):
        if f.layers:
            assert [L["id"] for L in f.layers] == f.label["params"]["ids"]


@pytest.mark.parametrize("seed", [2, 9])
def test_severe_frames_get_adverse_classes_drawn_last(tmp_path, seed):
    """--severe F: that share of frames gets one or two adverse classes at the bench's severities
    (scene/degrade.py), drawn after every other draw; a frame with the pad then differs from the
    plain one (seeds 2 and 9: 9 has a background-only frame among the 8)."""
    from nestedtag.datasets.synthetic import TRAIN_ADVERSE
    from nestedtag.errors import ConfigError

    sev, plain = SynthConfig(count=8, seed=seed, severe=1.0), SynthConfig(count=8, seed=seed)
    for i in range(8):
        p, q = frame_params(sev, i), frame_params(plain, i)
        assert {k: v for k, v in p.items() if k not in ("adverse", "adverse_seed")} == q
        assert 1 <= len(p["adverse"]) <= 2 and set(p["adverse"]) <= set(TRAIN_ADVERSE)
    build_synthetic(tmp_path / "s", sev, progress=False)
    build_synthetic(tmp_path / "p", plain, progress=False)
    for i in range(8):  # a background-only frame has no pad to degrade: it stays the plain frame
        same = (tmp_path / f"s/images/{i:06d}.png").read_bytes() == (tmp_path / f"p/images/{i:06d}.png").read_bytes()
        assert same == frame_params(plain, i)["background_only"], i
    with pytest.raises(ConfigError, match=r"severe \(--severe\) must be a share"):
        SynthConfig(severe=1.5)


def test_any_id_patches_count_the_layers_inside_and_keep_the_quads_order(tmp_path, monkeypatch):
    """any_ids: a positive's class is how many layers lie inside it (a 2-layer pad's: 1 and 0),
    its rotation 0, and its offsets give the tag's corners in the quad's own order: the model
    cannot know a random id's corner 0 (the cell read finds it). For one pad: class = layer,
    offsets in the tag's order with the rotation."""
    import cv2

    import nestedtag.datasets.patches as patches
    from nestedtag.detect.patch import corners_from_patch, cut_patch

    build_synthetic(tmp_path, SynthConfig(count=40, seed=6, random_pads=True), progress=False)
    seen = set()
    for f in load_frames(tmp_path):
        gray = cv2.imread(str(f.path), cv2.IMREAD_GRAYSCALE)
        for L in f.layers:
            if not (L["in_view"] and L["width_px"] > 20):
                continue
            true = np.asarray(L["corners"], float)
            s = (L["layer"] + f.label["index"]) % 4
            quad = np.roll(true, -s, axis=0)  # the quad's corner j is the tag's corner (j + s) % 4
            monkeypatch.setattr(patches, "find_candidates", lambda gray, cfg, q=quad: [q])
            X, C, R, O, _ = patches.make_patches([f], 3, jitter=0, any_ids=True)
            _, Cl, Rl, Ol, _ = patches.make_patches([f], 3, jitter=0)
            if not len(C):
                continue  # too faint to teach (MIN_CONTRAST)
            H = cut_patch(gray, quad)[1]
            assert C[0] == len(f.layers) - 1 - L["layer"] and R[0] == 0
            np.testing.assert_allclose(corners_from_patch(H, 0, O[0]), quad, atol=1e-6)
            assert Cl[0] == L["layer"] and Rl[0] == (-s) % 4
            np.testing.assert_allclose(corners_from_patch(H, int(Rl[0]), Ol[0]), true, atol=1e-6)
            seen.add((len(f.layers), int(C[0])))
    assert {(2, 1), (2, 0), (3, 2)} <= seen


def test_a_quad_on_the_pad_with_one_corner_astray_is_no_negative(tiny, monkeypatch):
    """Glare pulls one corner of a layer's candidate away: it still shows the pad, so it must not be
    taught (or scored) as "not a pad"; a quad beside the pad still is a negative."""
    import nestedtag.datasets.patches as patches

    frames = load_frames(tiny)
    f = next(f for f in frames if any(L["in_view"] and L["width_px"] > 40 for L in f.layers))
    L = max((L for L in f.layers if L["in_view"]), key=lambda L: L["width_px"])
    astray = np.asarray(L["corners"], float).copy()
    astray[2] += 0.4 * L["width_px"] * (astray[2] - astray.mean(0)) / np.linalg.norm(astray[2] - astray.mean(0))
    beside = np.asarray(L["corners"], float) + [1.3 * L["width_px"], 0]
    for quad, negatives in ((astray, 0), (beside, 1)):
        monkeypatch.setattr(patches, "find_candidates", lambda gray, cfg, q=quad: [q])
        _, C, *_ = patches.make_patches([f], 3, jitter=0)
        assert int((C == 3).sum()) == negatives


def test_adam_is_eq_26():
    """torch's Adam, as configured in training, performs exactly (26) with bias correction."""
    from nestedtag.training.train import TrainConfig

    cfg = TrainConfig("d", "o")
    w = torch.tensor([1.0, -2.0], requires_grad=True)
    opt = torch.optim.Adam([w], lr=cfg.lr, betas=cfg.betas, eps=cfg.eps)
    a, (b1, b2), eps = cfg.lr, cfg.betas, cfg.eps
    m = n = np.zeros(2)
    ref = w.detach().numpy().copy()
    for t in range(1, 6):
        opt.zero_grad()
        loss = (w**2).sum() + w[0] * 3
        loss.backward()
        g = w.grad.numpy().copy()
        opt.step()
        m = b1 * m + (1 - b1) * g
        n = b2 * n + (1 - b2) * g**2
        ref = ref - a / (np.sqrt(n / (1 - b2**t)) + eps) * (m / (1 - b1**t))
        np.testing.assert_allclose(w.detach().numpy(), ref, rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test_training_loss_drops_and_resume_is_exact(tmp_path, tiny):
    from nestedtag.training.train import TrainConfig, main

    full = main(TrainConfig(str(tiny), str(tmp_path / "a"), epochs=4, batch_size=16), progress=False)
    cfg_b = TrainConfig(str(tiny), str(tmp_path / "b"), epochs=4, batch_size=16)
    main(cfg_b, progress=False, stop_after=2)  # interrupted after two epochs
    resumed = main(cfg_b, progress=False)
    hist = [json.loads(x) for x in (tmp_path / "a/metrics.jsonl").read_text().splitlines()]
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert resumed["train_loss"] == pytest.approx(full["train_loss"], rel=1e-6)
    sa = torch.load(tmp_path / "a/checkpoint.pt", weights_only=False)["model"]
    sb = torch.load(tmp_path / "b/checkpoint.pt", weights_only=False)["model"]
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_fine_tune_on_several_folders(tmp_path, tiny):
    """--init starts from a run's weights; extra folders (here negatives only) join the data, each
    split 80/20 on its own frames; a negatives-only folder alone is refused with the reason."""
    from nestedtag.datasets.format import DatasetError
    from nestedtag.errors import ConfigError
    from nestedtag.training.train import TrainConfig, main

    neg = tmp_path / "neg"
    build_synthetic(neg, SynthConfig(count=4, seed=5, background_only=1.0), progress=False)
    with pytest.raises(DatasetError, match="no pad patches"):
        main(TrainConfig(str(neg), str(tmp_path / "x"), epochs=1, batch_size=16), progress=False)
    main(TrainConfig(str(tiny), str(tmp_path / "a"), epochs=3, batch_size=16), progress=False)
    # a rate too small to move the weights far in one epoch: the validation loss is the start's
    # (at the default rate a start that is sure of itself paid more for the new negatives, cut
    # from contrast-normalised noise since patch version 4, than a cold start during the epoch)
    cold = main(TrainConfig((str(tiny), str(neg)), str(tmp_path / "c"), epochs=1, batch_size=16, lr=1e-5),
                progress=False)
    warm = main(TrainConfig((str(tiny), str(neg)), str(tmp_path / "w"), epochs=1, batch_size=16, lr=1e-5,
                            init=str(tmp_path / "a/checkpoint.pt")), progress=False)
    assert warm["val_loss"] < 0.8 * cold["val_loss"] and warm["val_accuracy"] > cold["val_accuracy"]
    with pytest.raises(ConfigError, match="no such checkpoint"):
        main(TrainConfig(str(tiny), str(tmp_path / "m"), epochs=1, init=str(tmp_path / "nope.pt")), progress=False)


def test_eval_report_of_the_bundled_model(tmp_path, tiny):
    """nestedtag eval on frames the bundled model never saw (seed 3), and on a negatives-only set:
    there the report has its false-positive rate but no ROC (it needs both kinds of patch)."""
    from nestedtag.detect.onnx_verifier import DEFAULT_MODEL
    from nestedtag.training.evaluate import evaluate_model, write_report

    r = evaluate_model(DEFAULT_MODEL, tiny, threshold=0.97, all_frames=True, progress=False)
    assert np.sum(r["confusion"]) == r["patches"] and r["accuracy"] > 0.95 and r["roc_auc"] > 0.95
    neg = tmp_path / "neg"
    build_synthetic(neg, SynthConfig(count=6, seed=5, background_only=1.0), progress=False)
    n = evaluate_model(DEFAULT_MODEL, neg, threshold=0.97, all_frames=True, progress=False)
    assert n["negatives"] == n["patches"] > 0 and n["roc"] is None and n["roc_auc"] is None
    conf = np.array(n["confusion"])  # all patches are not-a-pad (the last class): FPR = off-diagonal share
    assert n["false_positive_rate"] == pytest.approx(1 - conf[-1, -1] / conf[-1].sum())
    assert n["false_positive_rate"] == pytest.approx(1 - n["accuracy"])
    # a model that accepts everything: its FPR against a count made here, on the same patches
    from nestedtag.detect.onnx_verifier import _softmax
    from nestedtag.detect.patch import model_input
    from nestedtag.training.export import export_onnx
    from nestedtag.training.model import VerifierNet

    torch.manual_seed(3)
    net = VerifierNet().eval()
    with torch.no_grad():  # says "layer 0" (at about 0.3) to every patch: all negatives are false positives
        net.cls.bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))
    raw = export_onnx(net, tmp_path / "untrained.onnx")
    u = evaluate_model(raw, neg, threshold=0.0, all_frames=True, progress=False)
    X = load_patches(neg, 3)[0]
    import onnxruntime as ort

    p = _softmax(ort.InferenceSession(str(raw)).run(None, {"patch": model_input(X)})[0])
    want = float(np.mean(p.argmax(1) < 3))
    assert want == 1.0 and u["false_positive_rate"] == pytest.approx(want)
    j, png = write_report(n, tmp_path / "rep")
    assert json.loads(j.read_text())["roc"] is None and png.stat().st_size > 0


def test_onnx_matches_torch_and_verifier_runs(tmp_path, tiny):
    from nestedtag.detect.onnx_verifier import OnnxVerifier
    from nestedtag.training.export import export_onnx, max_output_difference
    from nestedtag.training.model import VerifierNet

    torch.manual_seed(0)
    model = VerifierNet().eval()
    path = export_onnx(model, tmp_path / "v.onnx")
    x = np.random.default_rng(0).normal(size=(8, 1, 48, 48)).astype(np.float32)
    assert max_output_difference(model, path, x) < 1e-4
    from nestedtag.detect.patch import cut_patch, model_input

    gray = np.random.default_rng(1).integers(0, 255, (100, 100)).astype(np.uint8)
    quad = np.array([[20, 60], [60, 60], [60, 20], [20, 20]], float)
    out = OnnxVerifier(path)(gray, [quad])
    with torch.no_grad():  # the verdict's score is torch's softmax on the same patch
        cls = model(torch.from_numpy(model_input([cut_patch(gray, quad)[0]])))[0]
    p = torch.softmax(cls, 1)[0].numpy()
    assert len(out) == 1 and out[0].score == pytest.approx(p.max(), abs=1e-5)
    assert out[0].layer == (None if p.argmax() == 3 else int(p.argmax()))
    assert out[0].oriented and not OnnxVerifier(path).any_ids
    # a model for any pad says so in its metadata: verdicts without a layer, scored as "a tag of
    # the family" (1 - P(not a pad)), corners in the quad's own order
    with torch.no_grad():
        model.cls.bias.copy_(torch.tensor([0.0, 3.0, 0.0, 0.0]))  # "1 layer inside"
    anyp = export_onnx(model, tmp_path / "any.onnx", any_ids=True)
    v = OnnxVerifier(anyp)
    got = v(gray, [quad])[0]
    with torch.no_grad():
        cls, _, off = model(torch.from_numpy(model_input([cut_patch(gray, quad)[0]])))
    p = torch.softmax(cls, 1)[0].numpy()
    from nestedtag.detect.patch import corners_from_patch

    assert v.any_ids and not got.oriented and got.layer is None
    assert got.score == pytest.approx(1 - p[3], abs=1e-5)
    np.testing.assert_allclose(got.corners, corners_from_patch(cut_patch(gray, quad)[1], 0, off[0].numpy()), atol=1e-3)


@pytest.mark.slow
def test_ddp_two_cpu_processes(tmp_path, tiny):
    """torchrun with 2 processes on gloo trains and writes one checkpoint."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port=29533",
                        "-m", "nestedtag", "train", "--data", str(tiny), "--out", str(tmp_path / "ddp"),
                        "--epochs", "2", "--batch-size", "16", "--quiet"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = (tmp_path / "ddp/metrics.jsonl").read_text().splitlines()
    assert len(lines) == 2  # rank 0 only


def test_import_footage_tracks_through_glare(tmp_path):
    """Decoded labels propagate by tracking into frames where glare stops the decoder."""
    import cv2

    from nestedtag import Camera, PadSpec
    from nestedtag.datasets.real import import_footage
    from nestedtag.scene.render import render_pad
    from nestedtag.scene.views import look_at

    spec, cam = PadSpec.nested(), Camera.default()
    truth = {}
    folder = tmp_path / "flight"
    folder.mkdir()
    for i in range(16):
        R, t = look_at((0.3 + 0.01 * i, 0.2, 3.5 - 0.04 * i), (0, 0, 0))
        r = render_pad(spec, cam, R, t, 0.4)
        img = r.image.copy()
        truth[i] = r.layers[1].corners
        if 6 <= i < 10:  # glare over layer 1's data cells
            c = r.layers[1].corners
            m = c.mean(0)
            cv2.circle(img, tuple(np.round(m + (c[2] - m) * 0.9).astype(int)), int(0.25 * r.layers[1].width_px), 255, -1)
        cv2.imwrite(str(folder / f"{i:03d}.png"), img)
    res = import_footage(str(folder), spec, cam, tmp_path / "ds", progress=False)
    assert res["tracked_frames"] == 4 and (tmp_path / "ds/contact_sheet.png").exists()
    for i in range(6, 10):
        lab = json.loads((tmp_path / f"ds/labels/{i:06d}.json").read_text())
        L1 = [L for L in lab["layers"] if L["layer"] == 1][0]
        assert L1["tracked"] and np.abs(np.asarray(L1["corners"]) - truth[i]).max() < 1.0
    load_frames(tmp_path / "ds")  # the format loader accepts it
    # a reviewer rejects frame 7: the next import records it and never labels it again
    (tmp_path / "ds/labels/000007.json").unlink()
    res2 = import_footage(str(folder), spec, cam, tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds/labels/000007.json").exists() and res2["rejected"] == 1 and res2["written"] == 0
    assert json.loads((tmp_path / "ds/rejected.json").read_text()) == [7]
    import_footage(str(folder), spec, cam, tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds/labels/000007.json").exists()
    from nestedtag.errors import ConfigError

    with pytest.raises(ConfigError, match="holds an import with other settings"):
        import_footage(str(folder), spec, cam, tmp_path / "ds", max_gap=3, progress=False)


def test_import_memory_is_bounded_by_the_window(tmp_path):
    """A 10-minute 720p flight held whole would be ~21 GB; the import keeps a window of frames."""
    import tracemalloc

    import cv2

    from nestedtag import Camera, PadSpec
    from nestedtag.datasets.real import import_footage
    from nestedtag.scene.render import render_pad
    from nestedtag.scene.views import look_at

    spec, cam = PadSpec.nested(), Camera.default()
    video = tmp_path / "v.mp4"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30, (1280, 720))
    R, t = look_at((0.3, 0.2, 3.0), (0, 0, 0))
    img = cv2.cvtColor(render_pad(spec, cam, R, t, 0.4).image, cv2.COLOR_GRAY2BGR)
    for _ in range(120):  # 120 frames x 0.9 MB (gray) = 110 MB if all were kept
        w.write(img)
    w.release()
    tracemalloc.start()
    res = import_footage(str(video), spec, cam, tmp_path / "ds", max_gap=4, progress=False)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert res["frames"] == 120 and res["labelled"] == 120
    assert peak < 40e6, peak  # measured 11.5 MB: the window (9 frames) and one frame's work


class _Payload:
    def __reduce__(self):  # what a hostile checkpoint does: run code when unpickled
        import os

        return (os.system, ("touch " + os.environ["NESTEDTAG_PWNED"],))


def test_malicious_checkpoint_is_refused_without_running_code(tmp_path, monkeypatch, tiny, capsys):
    from nestedtag.cli import main

    flag = tmp_path / "pwned"
    monkeypatch.setenv("NESTEDTAG_PWNED", str(flag))
    bad = tmp_path / "evil.pt"
    torch.save({"model": _Payload(), "config": {}}, bad)
    rc = main(["train", "--data", str(tiny), "--out", str(tmp_path / "run"), "--init", str(bad), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "is refused: not a nestedtag checkpoint of plain weights" in err and err.count("\n") == 1
    assert not flag.exists()  # the payload never ran
    (tmp_path / "run2").mkdir()
    torch.save({"model": _Payload(), "config": {}}, tmp_path / "run2" / "checkpoint.pt")  # planted in --out
    assert main(["train", "--data", str(tiny), "--out", str(tmp_path / "run2"), "--quiet"]) == 2
    assert not flag.exists()


def test_resume_with_other_settings_is_refused(tmp_path, tiny):
    from nestedtag.errors import ConfigError
    from nestedtag.training.train import TrainConfig, main

    main(TrainConfig(str(tiny), str(tmp_path / "r"), epochs=2, batch_size=32), progress=False, stop_after=1)
    with pytest.raises(ConfigError, match=r"other settings \(lr 0.002 -> 0.001\)"):
        main(TrainConfig(str(tiny), str(tmp_path / "r"), epochs=2, batch_size=32, lr=1e-3), progress=False)
    main(TrainConfig(str(tiny), str(tmp_path / "r"), epochs=3, batch_size=32), progress=False)  # more epochs: fine


def test_dataset_paths_stay_inside_the_folder(tmp_path, tiny):
    import shutil

    d = tmp_path / "ds"
    shutil.copytree(tiny, d)
    lab_path = sorted((d / "labels").glob("0*.json"))[0]
    lab = json.loads(lab_path.read_text())
    lab["file_name"] = "../../../../etc/passwd"
    lab_path.write_text(json.dumps(lab))
    with pytest.raises(DatasetError, match="points outside the dataset folder"):
        load_frames(d)


def test_synth_resume_cleans_temporaries_redraws_truncated_labels_and_refuses_other_settings(tmp_path):
    from nestedtag.errors import ConfigError

    d = tmp_path / "ds"
    cfg = SynthConfig(count=4, seed=3, effects=False)
    build_synthetic(d, cfg, progress=False)
    (d / "labels" / ".000002.json.k3j2h1.json").write_text("{")  # what kill -9 leaves mid-write
    (d / "labels" / "000001.json").write_text('{"index": 1, "file_na')  # a truncated label
    assert build_synthetic(d, cfg, progress=False) == 1  # frame 1 redrawn, nothing else
    assert not list((d / "labels").glob(".*"))
    assert len(load_frames(d)) == 4  # counted once each
    assert build_synthetic(d, SynthConfig(count=6, seed=3, effects=False), progress=False) == 2  # more frames: fine
    with pytest.raises(ConfigError, match=r"built with other settings \(seed 3 -> 4\)"):
        build_synthetic(d, SynthConfig(count=6, seed=4, effects=False), progress=False)


def test_a_shard_starting_beside_another_leaves_its_files_alone(tmp_path):
    """Two shards build into one folder at once (`--shard 0/2` and `1/2`): the one that starts
    second cleans the temporaries a killed run left, but not those a running writer holds
    (it deleted them, and the first shard died in its rename of dataset.json)."""
    from nestedtag.io import atomic_path, remove_temp_files

    d = tmp_path / "ds"
    cfg = SynthConfig(count=2, seed=3, effects=False)
    build_synthetic(d, cfg, progress=False)
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        kept = d / "images" / f".000005.png.pid{live.pid}.abc123xy.png"  # another shard, mid-write
        gone = d / "images" / f".000007.png.pid{dead.pid}.abc123xy.png"  # a killed one's
        old = d / "labels" / ".000002.json.k3j2h1.json"  # before temporaries named their writer
        for p in (kept, gone, old):
            p.write_bytes(b"partial")
        build_synthetic(d, SynthConfig(count=4, seed=3, effects=False), progress=False)
        assert kept.exists() and not gone.exists() and not old.exists()
    finally:
        live.kill()
        live.wait()
    assert remove_temp_files(d / "images") == 1  # its writer is gone now
    with atomic_path(d / "x.json") as tmp:  # this process's own, open
        tmp.write_text("{}")
        assert f".pid{os.getpid()}." in tmp.name and remove_temp_files(d) == 0 and tmp.exists()
    assert (d / "x.json").read_text() == "{}"


def test_low_contrast_frames_are_cut_from_the_detectors_normalised_copy(tmp_path, monkeypatch, seed):
    """--severe-kinds adds low contrast (3-10 % of full scale, sensor noise 3-8 grey levels) to the
    severe frames; their patches come from the copy the detector's CNN sees (its low-contrast
    retry's normalised frame). Cut from the foggy frame itself (patch version 3) the pad's border
    squares were too faint to teach (std < MIN_CONTRAST) and no positive came from them at all."""
    import nestedtag.datasets.patches as patches
    from nestedtag.errors import ConfigError

    cfg = SynthConfig(count=16, seed=seed % 1000, background_only=0.0, severe=1.0,
                      severe_kinds=("low_contrast", "occlusion"))
    build_synthetic(tmp_path, cfg, progress=False)
    frames = [f for f in load_frames(tmp_path) if f.label["params"].get("adverse") == ["low_contrast"]]
    assert len(frames) >= 2
    cls = patches.make_patches(frames, 3, seed)[1]
    monkeypatch.setattr(patches, "_as_the_detector_sees", lambda gray: gray)
    before = patches.make_patches(frames, 3, seed)[1]
    assert (cls < 3).sum() >= 2 * len(frames) and (before < 3).sum() == 0
    with pytest.raises(ConfigError, match="must be 2 or more different ones of low_contrast"):
        SynthConfig(severe_kinds=("fog", "glare"))


def test_corner_frames_label_the_corners_they_show(tmp_path):
    """The corner set: frames at a quarter of 1280x720, each layer's corners where the frame shows
    them (checked against the full-size truth), background frames without any; shards resume."""
    from nestedtag.datasets.corners import build_corner_set, corner_frames, load_corner_set

    frames = list(corner_frames(12, seed=5))
    assert all(img.shape == (180, 320) and img.dtype == np.uint8 for img, _, _ in frames)
    assert any(seen.any() for _, _, seen in frames) and any(not seen.any() for _, _, seen in frames)
    for img, corners, seen in frames:
        inside = (corners >= -0.5) & (corners <= np.array([319.5, 179.5]))
        assert np.all(inside.all(axis=-1)[seen])  # a corner labelled in view lies in the frame
    build_corner_set(tmp_path, 6, seed=2, shard_size=4, progress=False)
    first = (tmp_path / "corners-2-000.npz").stat().st_mtime_ns
    build_corner_set(tmp_path, 6, seed=2, shard_size=4, progress=False)  # kept, not redrawn
    assert (tmp_path / "corners-2-000.npz").stat().st_mtime_ns == first
    images, corners, seen = load_corner_set(tmp_path)
    assert images.shape == (6, 180, 320) and corners.shape == (6, 3, 4, 2) and seen.shape == (6, 3, 4)


def test_corner_training_resumes_where_it_stopped(tmp_path):
    """train_corners: a run stopped after one epoch and called again goes on from its checkpoint
    to the same weights as a run never stopped; a resume with other settings, and an --init that
    is not a corner-model checkpoint, are each one clear error."""
    from nestedtag.datasets.corners import corner_frames
    from nestedtag.errors import ConfigError
    from nestedtag.training.corners import train_corners

    frames = list(corner_frames(12, seed=3, background=0.1))
    data = [np.stack([f[i] for f in frames]) for i in range(3)]
    kw = dict(epochs=3, batch=4, lr=3e-3, val_share=0.25, progress=False, width=4, fpn=8)
    whole = train_corners(*data, tmp_path / "whole", **kw)
    first = train_corners(*data, tmp_path / "cut", stop_after=1, **kw)
    assert len(first["history"]) == 1
    rest = train_corners(*data, tmp_path / "cut", **kw)
    assert [h["epoch"] for h in rest["history"]] == [1, 2, 3]
    a = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)["model"]
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-5) for k in a)
    assert rest["history"][-1]["val_loss"] == pytest.approx(whole["history"][-1]["val_loss"], rel=1e-4)
    with pytest.raises(ConfigError, match="other settings.*lr"):
        train_corners(*data, tmp_path / "cut", **{**kw, "lr": 1e-3})
    with pytest.raises(ConfigError, match="other settings.*width"):
        train_corners(*data, tmp_path / "cut", **{**kw, "width": 6})
    torch.save({"model": {}, "config": {"n_layers": 3}}, tmp_path / "verifier.pt")
    with pytest.raises(ConfigError, match="not a corner-model checkpoint"):
        train_corners(*data, tmp_path / "new", init=tmp_path / "verifier.pt", **kw)
    with pytest.raises(ConfigError, match="no such checkpoint"):
        train_corners(*data, tmp_path / "new2", init=tmp_path / "missing.pt", **kw)


def test_corner_targets_and_a_few_steps(tmp_path):
    """corner_targets: a heat peak of 1 at each true corner's cell, the offset inside it, the
    vector to the pad's centre; a few Adam steps lower the loss, and the ONNX export matches
    torch."""
    from nestedtag.datasets.corners import corner_frames
    from nestedtag.training.corners import STRIDE, VEC_SCALE, CornerNet, corner_targets, export_corners, train_corners

    c = np.zeros((3, 4, 2), np.float32)
    c[0] = [[100, 40], [60, 40], [60, 80], [100, 80]]
    seen = np.zeros((3, 4), bool)
    seen[0] = True
    heat, rows = corner_targets(c, seen, (45, 80))
    assert len(rows) == 4 and heat[0].max() == pytest.approx(1.0) and heat[1:].max() == 0
    for k, row, col, ox, oy, vx, vy in rows:
        assert heat[int(k), int(row), int(col)] > 0.6
        corner = (np.array([col, row]) + [ox, oy]) * STRIDE
        assert np.allclose(corner + np.array([vx, vy]) * VEC_SCALE, [80, 60], atol=1e-3)

    frames = list(corner_frames(16, seed=9, background=0.1))
    images = np.stack([f[0] for f in frames])
    corners = np.stack([f[1] for f in frames])
    seen = np.stack([f[2] for f in frames])
    r = train_corners(images, corners, seen, tmp_path, epochs=3, batch=4, lr=3e-3, val_share=0.25, progress=False)
    losses = [h["train_loss"] for h in r["history"]]
    assert losses[-1] < losses[0]
    onnx = export_corners(tmp_path / "corners.pt", tmp_path / "corners.onnx")
    ort = pytest.importorskip("onnxruntime")
    from nestedtag.training.corners import normalise

    ck = torch.load(tmp_path / "corners.pt", map_location="cpu", weights_only=True)
    model = CornerNet(ck["config"]["width"], ck["config"]["fpn"])
    model.load_state_dict(ck["model"])
    model.eval()
    x = normalise(images[:1])[:, None]
    want = model(torch.from_numpy(x)).detach().numpy()
    got = ort.InferenceSession(str(onnx), providers=["CPUExecutionProvider"]).run(None, {"frame": x})[0]
    assert np.abs(got - want).max() < 1e-3


def test_fine_tune_from_the_bundled_onnx_verifier(tmp_path, tiny):
    """--init nestedtag/data/verifier.onnx: the exported file's weights, its batch norms unfolded
    (the same function as ONNX Runtime's, exactly), re-centred on the data so that training mode
    sees the same network; the wrong kind of model or a file that is not ONNX is refused in a line."""
    from nestedtag.detect.onnx_verifier import DEFAULT_MODEL
    from nestedtag.errors import ConfigError
    from nestedtag.training.checkpoint import load_onnx_weights, recentre_batchnorm
    from nestedtag.training.export import max_output_difference
    from nestedtag.training.model import VerifierNet
    from nestedtag.training.train import TrainConfig, main

    X = load_patches(tiny, 3, 0)[0][:256]
    x = torch.from_numpy(((X.astype(np.float32) / 255 - 0.5) / 0.25)[:, None])
    net = VerifierNet(3)
    load_onnx_weights(net, DEFAULT_MODEL, any_ids=False)
    net.eval()
    assert max_output_difference(net, DEFAULT_MODEL, x.numpy()) < 1e-4
    with torch.no_grad():
        ref = torch.softmax(net(x)[0], 1)
        before = torch.softmax(copy.deepcopy(net).train()(x)[0], 1)  # batch statistics against an identity's
        recentre_batchnorm(net, [x[:128], x[128:]])
        assert max_output_difference(net, DEFAULT_MODEL, x.numpy()) < 1e-4  # eval function unchanged
        after = torch.softmax(copy.deepcopy(net).train()(x)[0], 1)
    # on the patches it was centred on, a training-mode pass is the loaded network (0.9 off without it)
    assert float((after - ref).abs().max()) < 1e-3 and float((before - ref).abs().max()) > 0.2

    cold = main(TrainConfig(str(tiny), str(tmp_path / "c"), epochs=1, batch_size=16, lr=1e-5), progress=False)
    warm = main(TrainConfig(str(tiny), str(tmp_path / "w"), epochs=1, batch_size=16, lr=1e-5,
                            init=str(DEFAULT_MODEL)), progress=False)
    assert warm["val_accuracy"] > cold["val_accuracy"] and warm["val_loss"] < 0.5 * cold["val_loss"]
    named = main(TrainConfig(str(tiny), str(tmp_path / "b"), epochs=1, batch_size=16, lr=1e-5, init="bundled"),
                 progress=False)
    assert named["val_loss"] == pytest.approx(warm["val_loss"], rel=1e-6)  # the same file, by its name
    with pytest.raises(ConfigError, match="is a default-pad verifier; drop --any-ids"):
        main(TrainConfig(str(tiny), str(tmp_path / "a"), epochs=1, init=str(DEFAULT_MODEL), any_ids=True),
             progress=False)
    with pytest.raises(ConfigError, match="no such file"):
        main(TrainConfig(str(tiny), str(tmp_path / "n"), epochs=1, init=str(tmp_path / "none.onnx")), progress=False)
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ConfigError, match="is not an ONNX model"):
        main(TrainConfig(str(tiny), str(tmp_path / "j"), epochs=1, init=str(tmp_path / "junk.onnx")), progress=False)
