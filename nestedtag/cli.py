"""The ``nestedtag`` command line: a thin layer, one library call per subcommand.

Every subcommand builds a config from its flags and calls one function. Errors
the user can fix (:class:`nestedtag.errors.NestedtagError`) print one line and
exit with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from .errors import NestedtagError
from .io import check_output_dir, check_output_file

__all__ = ["main", "build_parser"]

_TRAIN_EXTRA = {"torch", "torchvision", "albumentations", "skimage", "onnx"}
_COMMANDS: dict[str, tuple[str, str, Callable, Callable[[argparse.Namespace], int]]] = {}


def _number(kind, low=None, high=None, open_low=False):
    """An argparse type: ``kind`` (int or float), finite, within [low, high] (low excluded with
    open_low); the parser then says what is wrong in one line."""

    def parse(text: str):
        import math

        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if low is not None and (v <= low if open_low else v < low):
            raise argparse.ArgumentTypeError(f"{text} must be {'>' if open_low else '>='} {low:g}")
        if high is not None and v > high:
            raise argparse.ArgumentTypeError(f"{text} must be <= {high:g}")
        return v

    parse.__name__ = kind.__name__  # argparse names the type in its message
    return parse


def command(name: str, help: str, example: str, add_args: Callable[[argparse.ArgumentParser], None]):
    """Register the decorated runner as subcommand ``name``; ``add_args`` adds its flags."""

    def wrap(run):
        _COMMANDS[name] = (help, example, add_args, run)
        return run

    return wrap


# --- pad


def _pad_args(p):
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--size", type=_number(float, 0, 100, open_low=True), default=0.8,
                   help="printed width of the outer tag, m (default 0.8)")
    p.add_argument("--ids", type=_number(int, 0), nargs="+", default=[0, 1, 2],
                   help="tag ids, outermost first (default 0 1 2); one per layer")
    p.add_argument("--dpi", type=_number(int, 10, 2400), default=300, help="resolution of pad.png (default 300)")
    p.add_argument("--paper", choices=["a4", "a3", "letter", "none"], default="none",
                   help="also tile the pad over sheets of this size into pad_tiles.pdf")


@command("pad", "write a printable nested pad: pad.svg, pad.pdf, pad.png, pad.yaml",
         "nestedtag pad --out pad/ --size 0.8 --ids 0 1 2 --paper a4", _pad_args)
def _pad(a) -> int:
    from nestedtag.pad.generate import png_size_px, write_pad

    from .pad import PadSpec

    check_output_dir(a.out, "--out")
    spec = PadSpec.nested(a.size, a.ids)
    out = write_pad(spec, a.out, dpi=a.dpi, paper=a.paper)
    for layer in spec.layers:
        print(f"layer id {layer.tag_id}: {layer.total_width_m * 100:g} cm printed, "
              f"tag size {layer.tag_size_m * 100:g} cm")
    files = [out.svg, out.pdf, out.png, out.yaml] + ([out.tiles] if out.tiles else [])
    print(f"wrote {', '.join(str(f) for f in files)} (png {png_size_px(spec.size_m, a.dpi)} px square)")
    return 0


# --- detect


def _source_args(p, live: bool = True):
    """The flags every command that reads frames takes: bags and MCAP files, streams."""
    p.add_argument("--topic", help="bags / MCAP: the image topic (sensor_msgs/Image or CompressedImage)")
    p.add_argument("--camera-info-topic", help="bags / MCAP: the camera_info topic (default: the one beside "
                   "--topic); used when no camera file is given")
    p.add_argument("--list-topics", action="store_true", help="bags / MCAP: print the topics and exit")
    if live:
        p.add_argument("--listen", action="store_true", help="streams: wait for a sender to push the stream "
                       "to this address (RTSP listen mode)")


def _list_topics(source: str | None) -> int:
    from .bags import format_topics, is_bag
    from .errors import SourceError

    if not source or not is_bag(source):
        raise SourceError(f"--list-topics needs a ROS bag or an MCAP file, got {source!r}")
    print(format_topics(source))
    return 0


def _detect_args(p):
    p.add_argument("source", help="video file, image folder or glob, camera (0, /dev/video0), network stream "
                   "(rtsp://..., udp://...), or a ROS 1 / ROS 2 bag or MCAP file (--topic)")
    p.add_argument("--pad", required=True, help="pad spec YAML (from `nestedtag pad`)")
    p.add_argument("--camera", help="camera file: ROS camera_info, OpenCV FileStorage YAML/XML or a Kalibr camchain "
                   "(default: the bundled Zenmuse Z3 1280x720)")
    p.add_argument("--camera-name", help="which camera of a Kalibr camchain (default: the first)")
    p.add_argument("--out", help="write one JSON line per frame here")
    p.add_argument("--video", help="write an annotated video here (.mp4)")
    p.add_argument("--mcap", help="write a Foxglove-ready MCAP here: image, calibration, annotations, pose")
    p.add_argument("--max-frames", type=_number(int, 1), help="stop after N frames")
    p.add_argument("--no-verifier", action="store_true", help="decoder only: candidates never reach the pose")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _source_args(p)


def load_camera(path: str | None, name: str | None = None):
    from nestedtag.geometry.camera import Camera

    return Camera.load(path, name) if path else Camera.default()


def load_verifier(disabled: bool):
    """The bundled ONNX verifier ("default"), or None with --no-verifier."""
    return None if disabled else "default"


@command("detect", "detect the pad in a video, image folder or live camera; JSONL + annotated video",
         "nestedtag detect flight.mp4 --pad pad/pad.yaml --out det.jsonl --video annotated.mp4", _detect_args)
def _detect(a) -> int:
    from nestedtag.detect.run import format_summary, run_detection

    from .pad import PadSpec

    if a.list_topics:
        return _list_topics(a.source)
    for path, flag in ((a.out, "--out"), (a.video, "--video"), (a.mcap, "--mcap")):
        check_output_file(path, flag)
    pad = PadSpec.load(a.pad)
    cam = load_camera(a.camera, a.camera_name) if a.camera else None  # None: a bag's own camera_info, or the default
    run = run_detection(a.source, pad, cam, a.out, a.video, a.max_frames,
                        verifier=load_verifier(a.no_verifier), progress=not a.quiet, out_mcap=a.mcap,
                        topic=a.topic, camera_info_topic=a.camera_info_topic, listen=a.listen)
    print(format_summary(run, pad))
    return 130 if run.interrupted else 0


# --- bench


def _bench_args(p):
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--frames", type=_number(int, 1), default=None,
                   help="seeded frames to render (default 640; --hard 160; --severe 20 per class)")
    p.add_argument("--seed", type=_number(int, 0), default=None,
                   help="frame seed (default 7; --hard: 11 for its frames, seed + 1 for the clutter)")
    p.add_argument("--hard", action="store_true", help="the verifier's benchmark: hard frames and 1000 clutter frames")
    p.add_argument("--clutter", type=_number(int, 0), default=None,
                   help="--hard: background-only frames (default 1000; --severe 2000)")
    p.add_argument("--model", help="--hard: an ONNX verifier to measure instead of the bundled one")
    p.add_argument("--ids", type=_number(int, 0), nargs="+", default=None,
                   help="the pad's tag ids, outermost first (default 0 1 2): for the plain bench and "
                        "--hard --severe (the classic --hard set is the default pad's)")
    p.add_argument("--severe", action="store_true",
                   help="with --hard: adverse classes at a tester's severities and their pairs (--frames per class, "
                        "default 20), 95 %% intervals")
    p.add_argument("--classes", nargs="+", metavar="CLASS", default=None,
                   help="with --hard --severe: only these classes and pairs, named as the report names them "
                        "(e.g. motion_blur+occlusion glare); a subset draws frames of its own (default: all)")
    p.add_argument("--video", action="store_true",
                   help="with --hard --severe: short videos instead (3 clean frames, then 6 with the class; "
                        "--frames videos per class, default 4): frames alone, video without and with tracking")


@command("bench", "measure the detector against raw libapriltag and cv2.solvePnP on the same frames",
         "nestedtag bench --json > bench.json", _bench_args)
def _bench(a) -> int:
    from nestedtag.io import json_text

    from .errors import ConfigError

    if a.severe and not a.hard:
        raise ConfigError("--severe is a set of --hard frames: run `nestedtag bench --hard --severe`")
    if a.ids is not None and a.hard and not a.severe:
        raise ConfigError("--ids is for `nestedtag bench` and `nestedtag bench --hard --severe` (the classic "
                          "--hard set is the default pad's)")
    if a.classes is not None and not a.severe:
        raise ConfigError("--classes picks classes of the severe bench: run `nestedtag bench --hard --severe "
                          "--classes ...`")
    if a.video and not a.severe:
        raise ConfigError("--video is a form of the severe bench: run `nestedtag bench --hard --severe --video`")
    if a.video and (a.model is not None or a.clutter is not None):
        raise ConfigError("--video measures the bundled model on videos only: drop --model / --clutter "
                          "(they are for `nestedtag bench --hard [--severe]`)")
    if a.video:
        from dataclasses import replace

        from nestedtag.bench.severe import format_severe_video, parse_classes, run_severe_video
        from nestedtag.detect import DetectorConfig
        from nestedtag.pad import PadSpec

        spec = PadSpec.nested(ids=a.ids) if a.ids is not None else None
        configs = {"video, no tracking": replace(DetectorConfig(), track=False), "video": DetectorConfig()}
        r = run_severe_video(a.frames or 4, spec=spec, progress=not a.json, seed=21 if a.seed is None else a.seed,
                             configs=configs, classes=parse_classes(a.classes))
        print(json_text(r) if a.json else format_severe_video(r))
        return 0
    if a.severe:
        from nestedtag.bench.severe import format_severe, parse_classes, run_severe_bench
        from nestedtag.pad import PadSpec

        spec = PadSpec.nested(ids=a.ids) if a.ids is not None else None
        r = run_severe_bench(a.frames or 20, 2000 if a.clutter is None else a.clutter, spec=spec,
                             progress=not a.json, seed=21 if a.seed is None else a.seed, model=a.model,
                             classes=parse_classes(a.classes))
        print(json_text(r) if a.json else format_severe(r))
        return 0
    if a.hard:
        from nestedtag.bench.hard import format_hard, run_hard_bench

        r = run_hard_bench(a.frames or 160, 1000 if a.clutter is None else a.clutter, progress=not a.json,
                           seed=11 if a.seed is None else a.seed,
                           model=a.model)
        print(json_text(r) if a.json else format_hard(r))
        return 0
    from nestedtag.bench.detector import BenchConfig, format_report, run_bench
    from nestedtag.pad import PadSpec

    cfg = BenchConfig(frames=a.frames or BenchConfig.frames, seed=7 if a.seed is None else a.seed)
    r = run_bench(cfg, spec=PadSpec.nested(ids=a.ids) if a.ids is not None else None, progress=not a.json)
    print(json_text(r) if a.json else format_report(r))
    return 0


# --- land


def _land_args(p):
    p.add_argument("--sim", action="store_true", help="fly the bundled simulator (the only mode here; "
                   "`nestedtag fly` talks to a real autopilot)")
    p.add_argument("--seed", type=_number(int, 0), default=0)
    p.add_argument("--scenario", default="paper", help="paper (default), rough, calm, autopilot (the vehicle's "
                   "acceleration 0.4 s late and at most 2.5 m/s^2, as ArduPilot's GUIDED flies it)")
    p.add_argument("--controller", default="tuned", help="tuned (default); paper: k1..k6 as published, in the PI "
                   "form (24) of Remark 2; paper-im: the same gains in the full internal-model law (9); autopilot: "
                   "gains for a real autopilot's inner-loop lag (see --scenario autopilot)")
    p.add_argument("--runs", type=_number(int, 1), default=1, help="a Monte Carlo campaign of N seeded runs")
    p.add_argument("--jobs", type=_number(int, 1, 256), default=1, help="parallel processes for --runs")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--plot", help="write the figures (Fig. 5, Fig. 7, or the campaign's) into this folder")
    p.add_argument("--mcap", help="write the simulated flight as a Foxglove-ready MCAP here (one landing)")


@command("land", "fly a simulated landing on the moving boat, camera in the loop",
         "nestedtag land --sim --scenario paper --controller tuned --plot out/", _land_args)
def _land(a) -> int:
    import json
    from pathlib import Path

    from nestedtag.guidance.presets import get_controller

    from .errors import ConfigError
    from .sim import get_scenario

    if not a.sim:
        raise ConfigError("`nestedtag land` needs --sim; to fly a real drone use `nestedtag fly --connect ...`")
    check_output_dir(a.plot, "--plot")
    check_output_file(a.mcap, "--mcap")
    if a.mcap and a.runs > 1:
        raise ConfigError("--mcap writes one landing; drop --runs (or write each seed with --seed S --mcap F)")
    scenario, controller = get_scenario(a.scenario), get_controller(a.controller)
    if a.runs > 1:
        from nestedtag.sim.campaign import campaign_summary, run_campaign

        from .io import atomic_write_text

        runs = run_campaign(scenario, controller, a.runs, a.jobs, a.seed, progress=not a.json)
        summary = campaign_summary(runs)
        if a.plot:
            from nestedtag.sim.plots import plot_campaign

            out = Path(a.plot)
            plot_campaign(runs, out / "campaign.png")
            atomic_write_text(out / "campaign_runs.json", json.dumps(runs))
        print(json.dumps(summary) if a.json else json.dumps(summary, indent=2))
        return 0
    from .sim import simulate

    res = simulate(scenario, controller, a.seed)
    s = res.summary
    if a.mcap:
        from .sim.report import write_flight_mcap

        write_flight_mcap(res, a.mcap)
    if a.plot:
        from nestedtag.sim.plots import plot_errors, plot_trajectories

        out = Path(a.plot)
        plot_trajectories(res, out / "fig5_trajectories.png")
        plot_errors(res, out / "fig7_errors.png")
    if a.json:
        print(json.dumps(s))
    else:
        from .sim.report import format_landing

        print(format_landing(s))
        if a.plot:
            print(f"figures: {Path(a.plot) / 'fig5_trajectories.png'}, {Path(a.plot) / 'fig7_errors.png'}")
    return 0 if s["landed"] else 1


def _fly_args(p):
    p.add_argument("--connect", required=True, help="MAVLink connection: tcp:127.0.0.1:5760 (SITL), "
                   "udpout:127.0.0.1:14550, udpin:0.0.0.0:14550, /dev/ttyACM0")
    p.add_argument("--autopilot", default="auto", choices=["auto", "ardupilot", "px4"],
                   help="what the autopilot accepts (set-point and LANDING_TARGET frames, control mode); "
                   "auto: from its HEARTBEAT (default)")
    p.add_argument("--camera", required=True, help="camera device (0, /dev/video0); sim: render the --boat sim pad "
                   "from the pose the autopilot reports (SITL); a video file or image folder: a dry run")
    p.add_argument("--pad", required=True, help="pad spec YAML")
    p.add_argument("--camera-info", help="camera file with the mount (ROS camera_info, OpenCV FileStorage, Kalibr "
                   "camchain; default: the bundled Zenmuse Z3)")
    p.add_argument("--camera-name", help="which camera of a Kalibr camchain (default: the first)")
    p.add_argument("--boat", help="boat GPS: udp:HOST:PORT (JSON lat/lon or x/y), mavlink:CONNECT[@SYSID], or "
                   "sim[:SCENARIO] (the simulator's boat, for SITL)")
    p.add_argument("--controller", default="autopilot",
                   help="autopilot (default: gains for an autopilot's 0.3-0.4 s inner-loop lag), tuned, paper or "
                   "paper-im (see nestedtag land --help)")
    p.add_argument("--setpoint", default="velaccel", choices=["velaccel", "accel", "velocity"],
                   help="velaccel (default): the guidance model's velocity with its acceleration fed forward, "
                   "what ArduPilot's GUIDED and PX4's OFFBOARD track best; accel: the acceleration alone; velocity: "
                   "measured velocity + acceleration x 0.5 s")
    p.add_argument("--rate", type=_number(float, 1, 100), default=20.0,
                   help="control rate, Hz (default 20, the paper's)")
    p.add_argument("--deck-alt", type=_number(float), default=0.0,
                   help="deck altitude in the autopilot's local frame (up), m (default 0)")
    p.add_argument("--max-time", type=_number(float, 0, None, open_low=True), help="stop after this many seconds")
    p.add_argument("--wait", type=_number(float, 0, None, open_low=True), default=10.0,
                   help="seconds to wait for the autopilot's HEARTBEAT (default 10)")
    p.add_argument("--dry-run", action="store_true", help="send no set-point and no LANDING_TARGET; log what "
                   "would be sent (JSONL). A file camera implies it")
    p.add_argument("--log", help="write every message sent (or, dry, that would be sent) as JSON lines here "
                   "(default with --dry-run: standard output)")
    p.add_argument("--json", action="store_true", help="end with one JSON summary line on standard output")
    p.add_argument("--seed", type=_number(int, 0, None), default=0, help="seed of --camera sim / --boat sim")
    p.add_argument("--no-verifier", action="store_true")
    p.add_argument("--topic", help="a bag / MCAP as the camera (a dry run): its image topic")
    p.add_argument("--listen", action="store_true", help="a network stream camera pushed to this address")


@command("fly", "land a real drone: the guidance loop against an autopilot over MAVLink",
         "nestedtag fly --connect tcp:127.0.0.1:5760 --autopilot ardupilot --camera sim --boat sim:paper "
         "--pad pad.yaml --json", _fly_args)
def _fly(a) -> int:
    import json
    import logging

    from nestedtag.flight.fly import FlightOptions, fly
    from nestedtag.guidance.presets import get_controller

    from .pad import PadSpec

    check_output_file(a.log, "--log")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    opts = FlightOptions(connect=a.connect, autopilot=a.autopilot, camera=a.camera, boat=a.boat,
                         dry_run=a.dry_run, wait_s=a.wait, max_time_s=a.max_time, log=a.log, seed=a.seed,
                         rate_hz=a.rate, setpoint=a.setpoint, deck_alt_m=a.deck_alt, topic=a.topic, listen=a.listen)
    s = fly(opts, PadSpec.load(a.pad), load_camera(a.camera_info, a.camera_name), get_controller(a.controller),
            load_verifier(a.no_verifier))
    if a.json:
        print(json.dumps(s))
    else:
        print(f"landed: {s['landed']}, touchdown error {s['touchdown_error_m']} m, speed {s['touchdown_speed_mps']} "
              f"m/s, max stray {s['max_stray_m']} m, refused {s['refused']}", file=sys.stderr)
    if s["ended_by"] == "interrupted":
        print("nestedtag: interrupted", file=sys.stderr)
        return 130
    return 0 if s["landed"] or s["dry_run"] else 1


# --- datasets and training (need the [train] extra: torch, albumentations)


def _dataset_args(p):
    p.add_argument("action", choices=["synth", "import"], help="synth: render frames; import: label your footage")
    p.add_argument("source", nargs="?", help="import: a video or image folder of your flights")
    p.add_argument("--out", required=True, help="dataset folder (resumable: existing frames are kept)")
    p.add_argument("--count", type=_number(int, 1), default=2000, help="synth: frames (default 2000)")
    p.add_argument("--seed", type=_number(int, 0), default=0)
    p.add_argument("--shard", default="0/1", help="synth: build only frames i %% n == k (K/N), for parallel jobs")
    p.add_argument("--size", default="640x360", help="synth: frame size WxH (default 640x360)")
    p.add_argument("--background-only", type=_number(float, 0, 1), default=0.15, metavar="F",
                   help="synth: share of frames without the pad (default 0.15; 1 = a false-positive test set "
                   "for `nestedtag eval --all`)")
    p.add_argument("--pad", help="pad spec YAML (default: the 80/16/3.2 cm pad, ids 0 1 2)")
    p.add_argument("--random-pads", action="store_true", help="synth: every frame a pad of 2 or 3 random ids "
                   "(of --pad's size), for a verifier that knows any pad (`nestedtag train --any-ids`)")
    p.add_argument("--severe", type=_number(float, 0, 1), default=0.0, metavar="F",
                   help="synth: share of pad frames with 1-2 adverse classes at a tester's severity (motion blur "
                   "15-45 px, saturating glare, occluding bars) instead of the usual effects (default 0)")
    p.add_argument("--severe-kinds", nargs="+", metavar="KIND", default=None,
                   help="synth: the classes --severe frames draw 1-2 of (default motion_blur glare occlusion; "
                   "low_contrast may be added: sensor noise 3-8 grey levels)")
    p.add_argument("--camera", help="import: camera file (ROS camera_info, OpenCV FileStorage, Kalibr camchain)")
    p.add_argument("--camera-name", help="import: which camera of a Kalibr camchain (default: the first)")
    _source_args(p, live=False)
    p.add_argument("--quiet", action="store_true")


@command("dataset", "build a verifier dataset: synthetic frames, or your own footage auto-labelled",
         "nestedtag dataset synth --out data/synth --count 3000 --shard 0/2", _dataset_args)
def _dataset(a) -> int:
    from .errors import ConfigError
    from .pad import PadSpec

    check_output_dir(a.out, "--out")
    pad = PadSpec.load(a.pad) if a.pad else PadSpec.nested()
    if a.action == "synth":
        from nestedtag.datasets.synthetic import SynthConfig, build_synthetic

        try:
            k, n = (int(v) for v in a.shard.split("/"))
            w, h = (int(v) for v in a.size.lower().split("x"))
        except ValueError:
            raise ConfigError(f"--shard must be K/N (e.g. 0/4) and --size WxH, got {a.shard!r}, {a.size!r}") from None
        if not 0 <= k < n:
            raise ConfigError(f"--shard {a.shard}: need 0 <= K < N")
        if a.severe_kinds and not a.severe:
            raise ConfigError("--severe-kinds picks the classes of the --severe frames: give --severe F too "
                              "(the share of pad frames that get them)")
        cfg = SynthConfig(count=a.count, seed=a.seed, width=w, height=h, background_only=a.background_only,
                          random_pads=a.random_pads, severe=a.severe,
                          **({"severe_kinds": tuple(a.severe_kinds)} if a.severe_kinds else {}))
        wrote = build_synthetic(a.out, cfg, (k, n), pad, progress=not a.quiet)
        print(f"wrote {wrote} frames into {a.out} (shard {k}/{n}); annotations: {a.out}/annotations.json")
        return 0
    if a.list_topics:
        return _list_topics(a.source)
    if not a.source:
        raise ConfigError("dataset import needs SOURCE: a video, image folder, ROS bag or MCAP file of your flights")
    from nestedtag.datasets.real import import_footage

    cam = load_camera(a.camera, a.camera_name) if a.camera else None  # None: a bag's own, or the default
    r = import_footage(a.source, pad, cam, a.out, progress=not a.quiet, topic=a.topic,
                       camera_info_topic=a.camera_info_topic)
    print(f"{r['frames']} frames, {r['labelled']} labelled ({r['tracked_frames']} with tracked layers, "
          f"{r['written']} written now, {r['rejected']} rejected in review)")
    if r["contact_sheet"]:
        print(f"review the tracked labels in {r['contact_sheet']}; delete labels/NNNNNN.json to reject one")
    return 0


def _train_args(p):
    p.add_argument("--data", required=True, action="append", help="dataset folder; repeat to train on several "
                   "(synthetic and your imported footage): each is split 80/20 on its own frames")
    p.add_argument("--out", required=True, help="run folder (checkpoint.pt, metrics.jsonl; resumes if present)")
    p.add_argument("--init", help="start from this checkpoint's weights, an exported verifier .onnx, or "
                   "'bundled' (the package's own model; with --any-ids its any-pad model): fine-tuning, "
                   "fresh optimizer and epochs")
    p.add_argument("--epochs", type=_number(int, 1), default=30)
    p.add_argument("--batch-size", type=_number(int, 1), default=128)
    p.add_argument("--lr", type=_number(float, 0, 1, open_low=True), default=2e-3)
    p.add_argument("--loss", choices=["mse", "ce"], default="mse", help="mse: the paper's (25); ce: cross-entropy")
    p.add_argument("--seed", type=_number(int, 0), default=0)
    p.add_argument("--device", default="auto", help="auto (GPU when present), cpu, cuda")
    p.add_argument("--export", help="also write the ONNX model here when done")
    p.add_argument("--any-ids", action="store_true", help="a model for any pad: classes count the layers inside a "
                   "tag and the cell read names the id (train on `nestedtag dataset synth --random-pads`)")
    p.add_argument("--quiet", action="store_true")


@command("train", "train the verifier CNN (Adam, eq. 26) on a dataset; resumable; torchrun for several GPUs",
         "nestedtag train --data data/synth --out runs/v1 --epochs 30 --export runs/v1/verifier.onnx", _train_args)
def _train(a) -> int:
    from nestedtag.training.train import TrainConfig
    from nestedtag.training.train import main as train_main

    check_output_dir(a.out, "--out")
    check_output_file(a.export, "--export")
    data = a.data[0] if len(a.data) == 1 else tuple(a.data)
    cfg = TrainConfig(data, a.out, a.epochs, a.batch_size, a.lr, loss=a.loss, seed=a.seed, device=a.device,
                      init=a.init, any_ids=a.any_ids)
    m = train_main(cfg, progress=not a.quiet)
    print(f"epoch {m.get('epoch')}: train loss {m.get('train_loss', float('nan')):.4f}, "
          f"val accuracy {100 * m.get('val_accuracy', float('nan')):.2f} %")
    if a.export:
        from pathlib import Path

        from nestedtag.training.export import export_onnx, load_checkpoint_model

        export_onnx(load_checkpoint_model(Path(a.out) / "checkpoint.pt"), a.export, any_ids=a.any_ids)
        print(f"wrote {a.export}")
    return 0


def _train_corners_args(p):
    p.add_argument("--data", required=True, help="folder of corner frames (corners-*.npz); made there first "
                   "when it has fewer than --frames (resumable)")
    p.add_argument("--frames", type=_number(int, 1), default=3000, help="frames to make per seed (default 3000)")
    p.add_argument("--seeds", type=_number(int, 0), nargs="+", default=[50001, 50002],
                   help="seeds of the frames (default 50001 50002: the bundled model's)")
    p.add_argument("--out", required=True, help="run folder: corners.pt (the best epoch) and checkpoint.pt (the "
                   "last whole epoch: run the same command again to resume a stopped run)")
    p.add_argument("--epochs", type=_number(int, 1), default=10)
    p.add_argument("--lr", type=_number(float, 0, open_low=True), default=2e-3, help="peak learning rate")
    p.add_argument("--init", help="a corners.pt to start from (fine-tuning; ignored when --out holds a run to resume)")
    p.add_argument("--export", help="also write this ONNX file (what flies: nestedtag/data/corners.onnx)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


@command("train-corners", "make frames for the dense corner model and train it (Adam); the detector's "
         "candidates under blur, glare, occluders and fog",
         "nestedtag train-corners --data data/corners --out runs/c1 --export runs/c1/corners.onnx",
         _train_corners_args)
def _train_corners(a) -> int:
    from pathlib import Path

    from nestedtag.datasets.corners import build_corner_set, load_corner_set
    from nestedtag.training.corners import export_corners, train_corners

    check_output_dir(a.out, "--out")
    check_output_file(a.export, "--export")
    for seed in a.seeds:
        build_corner_set(a.data, a.frames, seed, progress=not a.quiet)
    images, corners, seen = load_corner_set(a.data)
    r = train_corners(images, corners, seen, a.out, a.epochs, lr=a.lr, progress=not a.quiet, init=a.init)
    print(f"best validation loss {r['best_val_loss']:.4f} ({len(images)} frames)")
    if a.export:
        export_corners(Path(a.out) / "corners.pt", a.export)
        print(f"wrote {a.export}")
    return 0


def _eval_args(p):
    p.add_argument("--model", required=True, help="ONNX model (what flies)")
    p.add_argument("--data", required=True)
    p.add_argument("--out", help="folder for eval.json and eval.png (default: beside the model)")
    p.add_argument("--threshold", type=_number(float, 0, 1), default=0.5, help="operating threshold in [0, 1]")
    p.add_argument("--all", action="store_true", help="every frame, not only the 20 %% validation split")


@command("eval", "evaluate a verifier: accuracy, precision/recall, confusion, ROC, FPR, corner error",
         "nestedtag eval --model runs/v1/verifier.onnx --data data/synth", _eval_args)
def _eval(a) -> int:
    import json
    from pathlib import Path

    from nestedtag.training.evaluate import evaluate_model, write_report

    check_output_dir(a.out or Path(a.model).parent, "--out")
    r = evaluate_model(a.model, a.data, a.threshold, all_frames=a.all)
    j, png = write_report(r, a.out or Path(a.model).parent)
    print(json.dumps({k: v for k, v in r.items() if k != "roc"}, indent=1))
    print(f"wrote {j} and {png}")
    return 0


# --- calibration


def _calib_args(p):
    p.add_argument("action", choices=["board"], help="board: write a printable calibration board")
    p.add_argument("--out", required=True, help="output folder: board.pdf and board.yaml")
    p.add_argument("--type", choices=["charuco", "chessboard"], default="charuco")
    p.add_argument("--squares", default="9x6",
                   help="SQUARES across x down (squares, not inner corners: 9x6 has 8x5 inner corners)")
    p.add_argument("--square-mm", type=_number(float, 0, 1000, open_low=True), default=25.0,
                   help="side of one square, mm (default 25)")
    p.add_argument("--paper", default="a4", help="a4 (default), a3, letter, or none (page = board + margin)")


@command("calib", "write a calibration board (board.pdf at exact size + board.yaml)",
         "nestedtag calib board --out board/ --type charuco --squares 9x6 --square-mm 25 --paper a4", _calib_args)
def _calib(a) -> int:
    from pathlib import Path

    from nestedtag.calib.board import BoardSpec, write_board_pdf

    check_output_dir(a.out, "--out")
    cols, rows = BoardSpec.parse_squares(a.squares)
    spec = BoardSpec(a.type, cols, rows, a.square_mm)
    if spec.symmetric:
        print(f"note: a {cols}x{rows} chessboard looks the same after a half turn: fine for calibration (only the "
              "intrinsics are used), not for anything that needs the board's orientation", file=sys.stderr)
    out = Path(a.out)
    write_board_pdf(spec, out / "board.pdf", a.paper)
    spec.save(out / "board.yaml")
    print(f"wrote {out / 'board.pdf'} ({spec.width_mm:g} x {spec.height_mm:g} mm, {cols}x{rows} squares, "
          f"{cols - 1}x{rows - 1} inner corners) and {out / 'board.yaml'}")
    return 0


def _calibrate_args(p):
    p.add_argument("source", help="image folder or glob, video file, or a camera (0, /dev/video0)")
    p.add_argument("--board", required=True, help="board.yaml from `nestedtag calib board`")
    p.add_argument("--out", required=True, help="camera_info YAML to write")
    p.add_argument("--fisheye", action="store_true", help="equidistant (fisheye) model instead of pinhole")
    p.add_argument("--max-frames", type=_number(int, 1), help="stop reading after N frames (live cameras)")
    p.add_argument("--topic", help="bags / MCAP: the image topic")
    p.add_argument("--quiet", action="store_true")


@command("calibrate", "calibrate a camera from board views; writes ROS camera_info YAML",
         "nestedtag calibrate views/ --board board/board.yaml --out camera.yaml", _calibrate_args)
def _calibrate(a) -> int:
    from nestedtag.calib.board import BoardSpec
    from nestedtag.calib.calibrate import CalibrationConfig, calibrate_source, format_result

    check_output_file(a.out, "--out")
    board = BoardSpec.load(a.board)
    res = calibrate_source(a.source, board, CalibrationConfig(fisheye=a.fisheye), a.max_frames,
                           progress=not a.quiet, topic=a.topic)
    res.camera.save(a.out)
    print(format_result(res))
    print(f"wrote {a.out}")
    return 0


# --- demo


def _demo_args(p):
    p.add_argument("--out", default="out", help="output folder (default out/)")


@command("demo", "the main job on built-in defaults (what `make demo` runs)", "nestedtag demo --out out/",
         _demo_args)
def _demo(a) -> int:
    from .demo import run_demo

    check_output_dir(a.out, "--out")
    return run_demo(a.out)


# --- entry point


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line, naming the command and how to get help."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from nestedtag import __version__

    parser = _Parser(
        prog="nestedtag",
        description="Land a multirotor on a moving boat with a printed nested AprilTag pad.",
    )
    parser.add_argument("--version", action="version", version=f"nestedtag {__version__}")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=_Parser)
    for name, (help, example, add_args, run) in _COMMANDS.items():
        p = sub.add_parser(name, help=help, description=f"{help}\n\nexample:\n  {example}",
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        add_args(p)
        p.set_defaults(_run=run, _command=name)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    if not hasattr(a, "_run"):
        parser.print_help()
        return 2
    try:
        return int(a._run(a) or 0)
    except NestedtagError as exc:
        print(f"nestedtag {a._command}: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        if exc.name in _TRAIN_EXTRA:
            print(f"nestedtag {a._command}: error: {exc.name} is not installed; this command needs the training "
                  "extra: pip install 'nestedtag[train]' (make install brings it)", file=sys.stderr)
            return 2
        raise
    except KeyboardInterrupt:
        print("nestedtag: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `nestedtag ... | head`: the reader left; nothing more to say
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
