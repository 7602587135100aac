"""One simulated landing: UAV (1), boat (2), sensors, and the camera in the loop.

Every control tick (20 Hz, the paper's) the scene renderer draws the pad at the
true relative pose as the UAV's camera sees it (attitude from thrust included),
the detector finds it, its pose becomes q_d = tau_c + q (Algorithm 1 step 4)
with its capture time, and the estimator, the procedure and the controllers
(9), (42) act on it. The boat's GPS arrives at 1 Hz, late. Deterministic by seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nestedtag.geometry.camera import Camera, Mount
from nestedtag.geometry.frames import pad_in_camera
from nestedtag.guidance.loop import GuidanceLoop
from nestedtag.guidance.presets import ControllerPreset
from nestedtag.guidance.procedure import Mode
from nestedtag.pad import PadSpec

from .scenarios import Scenario, randomized
from .vehicles import Boat, Multirotor, Wind

__all__ = ["SimResult", "simulate", "SIM_CAMERA_HEIGHT_M"]

SIM_CAMERA_HEIGHT_M = 0.15  # camera above the landing-gear contact point (the body origin)


@dataclass
class SimResult:
    summary: dict
    log: dict = field(default_factory=dict)  # arrays over ticks: t, q, p, qd, qd_est, mode, vision


def _camera_for_sim() -> Camera:
    cam = Camera.default()
    from dataclasses import replace

    return replace(cam, mount=Mount(cam.mount.R_bc, np.array([0.0, 0.0, -SIM_CAMERA_HEIGHT_M])))


def simulate(scenario: Scenario, controller: ControllerPreset, seed: int = 0, pad: PadSpec | None = None,
             camera: Camera | None = None, progress: bool = False) -> SimResult:
    import cv2

    from nestedtag.detect import Detector
    from nestedtag.scene.backgrounds import water_background
    from nestedtag.scene.degrade import degrade
    from nestedtag.scene.render import render_pad

    rng = np.random.default_rng(seed)
    if scenario.randomize:
        scenario = randomized(scenario, rng)
    pad = pad or PadSpec.nested()
    cam = camera or _camera_for_sim()
    dt = 1.0 / scenario.control_rate_hz
    boat = Boat(np.zeros(3), np.array(scenario.boat_velocity_mps, float), scenario.heave_amp_m,
                roll_amp_deg=scenario.roll_amp_deg, pitch_amp_deg=scenario.pitch_amp_deg,
                phase=rng.uniform(0, 2 * np.pi, 3))
    pad0, _, _ = boat.pad_pose(0.0)
    uav = Multirotor(pad0 + np.array(scenario.start_rel_m, float), lag_s=scenario.uav_lag_s,
                     max_accel_mps2=scenario.uav_max_accel_mps2)
    wind = Wind(np.array(scenario.wind_mean_mps, float), scenario.gust_std_mps, rng=np.random.default_rng(seed + 1))
    detector = Detector(pad, cam) if scenario.camera_in_loop else None
    bg = water_background(cam.height, cam.width, np.random.default_rng(seed + 2)) if detector else None
    # step 1 holds the height above the deck altitude implied by where the UAV was told it started
    loop = GuidanceLoop(controller.guidance_config(), track_height_m=float(scenario.start_rel_m[2]),
                        deck_altitude_m=float(uav.q[2] - scenario.start_rel_m[2]))
    proc = loop.procedure

    nav_bias = np.zeros(3)
    pending: list[tuple[float, tuple]] = []  # (arrival time, (kind, args)) delivered to the loop
    next_gps = 0.0
    log = {k: [] for k in ("t", "q", "p", "qd", "qd_est", "mode", "vision", "layers", "u", "R_wb", "R_wp")}
    t_sigma = None
    touchdown = None
    max_descent = 0.0
    n_ticks = int(scenario.duration_s / dt)
    substeps = 5
    for k in range(n_ticks):
        t = k * dt
        qd, vd, R_wp = boat.pad_pose(t)
        # -- sensors
        nav_bias += scenario.uav_nav_drift_mps * np.sqrt(dt) * rng.normal(size=3) * np.array([1, 1, 0.3])
        q_nav = uav.q + nav_bias + scenario.uav_nav_std_m * rng.normal(size=3)
        p_nav = uav.p + 0.03 * rng.normal(size=3)
        if t >= next_gps:
            xy = qd[:2] + scenario.boat_gps_std_m * rng.normal(size=2)
            pending.append((t + scenario.boat_gps_latency_s, ("gps", (t, xy, scenario.boat_gps_std_m))))
            next_gps += 1.0 / scenario.boat_gps_rate_hz
        fix = False
        layers = ()
        R_wb = uav.attitude()
        R_cp, t_cp = pad_in_camera(uav.q, R_wb, cam.mount.R_bc, cam.mount.t_bc_m, qd, R_wp)
        if detector is None and rng.random() >= scenario.drop_frame_prob and t_cp[2] > 0.1:
            # no camera in the loop (fast campaigns, tests): a fix wherever the pad centre is in
            # view, with the detector's typical error (0.3 % of range, see `nestedtag bench`)
            c = cam.project(t_cp[None])[0]
            if 0 <= c[0] < cam.width and 0 <= c[1] < cam.height:
                sd = 0.003 * np.linalg.norm(t_cp)
                noisy = t_cp + rng.normal(size=3) * sd
                pending.append((t + scenario.detect_latency_s,
                                ("vision", (t, noisy, np.eye(3) * sd**2, q_nav, R_wb, cam.mount.R_bc, cam.mount.t_bc_m))))
                fix = True
        if detector is not None and rng.random() >= scenario.drop_frame_prob:
            if t_cp[2] > 0.05:
                img = render_pad(pad, cam, R_cp, t_cp, bg, supersample=1).image
                if rng.random() < scenario.blur_prob:
                    img = degrade(img, rng)
                res = detector.detect(img, t)
                if res.pose is not None and res.pose.good:
                    att_noise = cv2.Rodrigues(0.005 * rng.normal(size=3))[0]  # IMU attitude error
                    pending.append((t + scenario.detect_latency_s,
                                    ("vision", (t, res.pose.t_cp, res.pose.cov[3:, 3:], q_nav, att_noise @ R_wb,
                                                cam.mount.R_bc, cam.mount.t_bc_m))))
                    fix = True
                    layers = res.pose.layers
        # -- deliver what has arrived (capture times travel with the data)
        arrived = [m for (ta, m) in pending if ta <= t]
        pending = [(ta, m) for (ta, m) in pending if ta > t]
        for kind, args in arrived:
            loop.add_gps(*args) if kind == "gps" else loop.add_vision(*args)
        out = loop.tick(t, q_nav, p_nav, dt, contact=touchdown is not None)
        u = out.u
        if t_sigma is None and float(np.linalg.norm((uav.q - qd)[:2])) <= proc.config.sigma_m:
            t_sigma = t
        est = loop.estimator
        # -- log
        log["t"].append(t)
        log["q"].append(uav.q.copy())
        log["p"].append(uav.p.copy())
        log["qd"].append(qd.copy())
        log["qd_est"].append(est.state_at(t)[0] if est.initialised else np.full(3, np.nan))
        log["mode"].append(proc.mode.value)
        log["vision"].append(fix)
        log["layers"].append(layers)
        log["u"].append(u.copy())
        log["R_wb"].append(R_wb)
        log["R_wp"].append(R_wp)
        if touchdown is not None:
            break
        # -- dynamics
        air = wind.step(dt)
        for _ in range(substeps):
            uav.step(u, air, dt / substeps)
            ts = t + dt * (_ + 1) / substeps
            qd_s, vd_s, _R = boat.pad_pose(ts)
            rel_v = float(uav.p[2] - vd_s[2])
            max_descent = max(max_descent, -rel_v) if proc.mode == Mode.DESCEND else max_descent
            if uav.q[2] <= qd_s[2] and proc.mode == Mode.DESCEND:
                touchdown = {"t": ts, "error": float(np.linalg.norm((uav.q - qd_s)[:2])), "speed": -rel_v}
                uav.q[2] = qd_s[2]
                break
    if detector is not None:
        detector.close()
    landed = touchdown is not None and touchdown["error"] <= pad.size_m / 2
    summary = {
        "scenario": scenario.name, "controller": controller.name, "seed": seed,
        "landed": bool(landed),
        "time_to_sigma_s": t_sigma,
        "touchdown_time_s": None if touchdown is None else round(touchdown["t"], 3),
        "touchdown_error_m": None if touchdown is None else round(touchdown["error"], 4),
        "touchdown_speed_mps": None if touchdown is None else round(touchdown["speed"], 3),
        "max_descent_mps": round(max_descent, 3),
        "vision_frames": int(np.sum(log["vision"])),
        "ticks": len(log["t"]),
        "rejected": dict(est.rejected),
        "transitions": [tr.__dict__ for tr in proc.transitions],
        "failure": None if landed else ("timeout" if touchdown is None else "off the pad"),
    }
    arrays = {k: np.array(v) for k, v in log.items() if k not in ("mode", "layers")}
    arrays["mode"] = log["mode"]
    arrays["layers"] = log["layers"]
    return SimResult(summary, arrays)
