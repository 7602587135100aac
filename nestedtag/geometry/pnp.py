"""Neurodynamic PnP over every visible layer, eqs. (29)-(37).

The pose (chi, phi) of the pad in the camera minimises the reprojection error
(31)/(33) over all corners of all accepted layers jointly; R = exp(psi(chi)) (35).
It is found by integrating a gradient flow (34)

    eps * d/dt (chi, phi) = -M(chi, phi)^-1 grad V(chi, phi)

with one of two metrics M:

- ``flow="gradient"``: M = I, the paper's plain flow (34), integrated by
  explicit Euler or RK4 with step ``dt``. Faithful but slow: V is badly
  conditioned (rotation about the optical axis vs. range), so the stable step
  is small and thousands of steps are needed.
- ``flow="gauss-newton"`` (default): M = J^T J + mu I, the Gauss-Newton metric.
  An Euler step with dt = eps is a damped Gauss-Newton step; it converges in
  2-4 steps to the same minimum (a test checks both against each other and
  against ``cv2.solvePnP`` ITERATIVE).

The residuals and the Jacobian d(projection)/d(chi, phi) come from
``cv2.projectPoints``, whose rotation vector is exactly chi (Rodrigues = exp psi).

Planar ambiguity: a planar target has two poses of nearly equal error when
seen almost head-on. Both IPPE solutions (``cv2.solvePnPGeneric`` with
SOLVEPNP_IPPE, on all corners) seed the flow; the lower-error result wins,
unless both explain the corners (error ratio below ``ambiguity_ratio``, or a
difference below ``twin_nll`` noise variances) and a previous pose is given, in
which case the one closer to it wins. Reported: the error ratio, the probability
that the other twin is the truth, and a covariance of the two-twin mixture.

Weights (our addition): V may weigh each corner, V = 1/2 sum w_i |r_i|^2. The paper
weighs all corners alike; the detector weighs each layer by its size (see
``DetectorConfig.layer_weight_power``), because a small layer's corners carry errors
(blur, sampling) that equal weights let pull the joint pose (measured in docs/detector.md).

Inputs are undistorted pixels (see :meth:`nestedtag.geometry.camera.Camera.undistort_pixels`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nestedtag.errors import ConfigError

from .so3 import angle_between, left_jacobian, rotvec_from_rotation

__all__ = ["PnPConfig", "PnPResult", "solve_pnp", "unit_vector", "refine_pose", "camera_position_in_pad",
           "reprojection_rms", "ippe_square_inputs"]


@dataclass(frozen=True)
class PnPConfig:
    """Settings of the flow (34).

    flow: "gauss-newton" (default) or "gradient" (plain, the paper's).
    eps: time constant epsilon of (34); convergence time is proportional to it.
    dt: integration step; None = eps for Gauss-Newton, and 0.9 * eps / lambda_max(J^T J)
        (the stable limit of explicit Euler) for the plain flow.
    integrator: "euler" or "rk4".
    max_steps: stop after this many steps.
    tol_step: stop when the next step in (chi [rad], phi [m]) is shorter than this
        (1e-5 moves a corner by about 0.01 px at f = 1000 px and 1 m; the RMS error,
        quadratic near the minimum, by far less).
    tol_grad: stop when |grad V| (px^2 per unit) is below this.
    final_step: Gauss-Newton only: once a step is below this, take it as the last
        without re-evaluating V (the quadratic model is then exact to far below
        1e-3 px; V is updated by the model's prediction).
    final_px: the same, when the step moves the corners by less than this RMS (px):
        a scale-free form of final_step (a step of 1e-3 m is large at 1 m, nothing at 30 m).
    damping: mu of the Gauss-Newton metric (Levenberg-Marquardt style).
    pixel_sigma: prior corner noise (px) for the covariance when there are few corners.
    ambiguity_ratio: treat the two planar solutions as ambiguous below this error ratio ...
    twin_nll: ... or while the worse one's error exceeds the better's by less than this many
        noise variances (likelihood ratio exp(-6.9) = 1/1000). At the noise floor (a small far
        layer: 8 coordinates, 6 unknowns) the ratio of two tiny errors means nothing: measured
        on 1000 views at 18-32 m with 0.3 px noise, 35 % of the poses with a ratio >= 3 had
        taken the wrong twin (20-58 deg off).
    up_tol_deg: how far the target's normal may be from ``prior_up`` (the deck's roll and
        pitch plus the attitude's error). The prior chooses between twins only when their
        normals are more than twice this apart: then only the right one can lie within it.
        A plain nearest-to-up rule made frames worse where the twins are close (bench seed 9,
        pad tilted up to 5 deg: 5 frames more than 2 deg worse than libapriltag + IPPE, 2
        without a prior).
    """

    flow: str = "gauss-newton"
    eps: float = 1.0
    dt: float | None = None
    integrator: str = "euler"
    max_steps: int = 20
    tol_step: float = 1e-5
    tol_grad: float = 1e-12
    final_step: float = 1e-3
    final_px: float = 0.02
    damping: float = 1e-9
    pixel_sigma: float = 0.5
    ambiguity_ratio: float = 3.0
    twin_nll: float = 6.9
    up_tol_deg: float = 10.0

    def __post_init__(self) -> None:
        if self.flow not in ("gauss-newton", "gradient"):
            raise ConfigError(f"flow must be 'gauss-newton' or 'gradient', got {self.flow!r}")
        if self.integrator not in ("euler", "rk4"):
            raise ConfigError(f"integrator must be 'euler' or 'rk4', got {self.integrator!r}")
        if not self.eps > 0:
            raise ConfigError(f"eps must be > 0, got {self.eps}")
        if self.dt is not None and not self.dt > 0:
            raise ConfigError(f"dt must be > 0 or None (automatic), got {self.dt}")
        if self.max_steps < 1:
            raise ConfigError(f"max_steps must be >= 1, got {self.max_steps}")
        if not self.twin_nll >= 0:
            raise ConfigError(f"twin_nll must be >= 0, got {self.twin_nll}")
        if not self.pixel_sigma > 0:
            raise ConfigError(f"pixel_sigma must be > 0, got {self.pixel_sigma}")
        if not 0 <= self.up_tol_deg < 90:
            raise ConfigError(f"up_tol_deg must be in [0, 90), got {self.up_tol_deg}")


@dataclass(frozen=True, eq=False)
class PnPResult:
    """Pose of the pad in the camera: x_c = R_cp x_p + t_cp.

    R_cp : (3, 3); t_cp : (3,) metres, the pad origin in the camera frame; rotvec : (3,) chi.
    reproj_px : RMS reprojection error over all corners.
    cov : (6, 6) covariance from the Jacobian of (d [rad], t [m]), d the rotation error
        in the camera frame (R = exp(psi(d)) R_hat).
    ambiguity : error of the rejected planar solution / error of the kept one (inf if none).
    twin_prob : the probability, by the two solutions' likelihoods, that the rejected planar
        solution is the truth (0 when it can't be); cov covers both (their mixture).
    R_twin, t_twin : that other planar solution, or None when the corners rule it out.
    steps : flow steps taken for the kept solution; converged : a stopping rule fired.
    """

    R_cp: np.ndarray
    t_cp: np.ndarray
    rotvec: np.ndarray
    reproj_px: float
    cov: np.ndarray
    ambiguity: float
    twin_prob: float
    steps: int
    converged: bool
    n_points: int
    R_twin: np.ndarray | None = None
    t_twin: np.ndarray | None = None


def _residuals_jacobian(obj, img, K, rvec, tvec):
    """r = mu - pi(K(R s + phi)) (2N,), and J = d pi / d(chi, phi) (2N, 6)."""
    import cv2

    proj, jac = cv2.projectPoints(obj, rvec, tvec, K, None)
    return img.reshape(-1) - proj.reshape(-1), jac[:, :6]


def reprojection_rms(obj, img, K, R, t) -> float:
    """RMS pixel error of pose (R, t) over (N, 3) object and (N, 2) image points."""
    import cv2

    rvec, _ = cv2.Rodrigues(np.asarray(R, float))
    r, _ = _residuals_jacobian(obj, img, K, rvec, np.asarray(t, float).reshape(3, 1))
    return float(np.sqrt(np.mean(r.reshape(-1, 2) ** 2) * 2))


def _evaluate(obj, img_flat, K, x, cfg: PnPConfig, sw=None):
    """At x = (chi, phi): V (31), the flow direction of (34) without 1/eps, and J^T J
    (weighted: sw is sqrt(w) per coordinate, (2N,), or None for equal weights).

    One product of [J | r] with itself gives J^T J, J^T r = -grad V and 2V.
    """
    import cv2

    proj, jac = cv2.projectPoints(obj, x[:3], x[3:], K, None)
    A = np.empty((jac.shape[0], 7))
    A[:, :6] = jac[:, :6]
    A[:, 6] = img_flat - proj.reshape(-1)
    if sw is not None:
        A *= sw[:, None]
    M = A.T @ A
    H, g, V = M[:6, :6], M[:6, 6], 0.5 * M[6, 6]
    if cfg.flow == "gradient":
        return V, g.copy(), H
    Hd = H.copy()
    diag = Hd.reshape(-1)[::7]  # a view on the diagonal
    diag += cfg.damping * (1.0 + diag)
    ok, d = cv2.solve(Hd, g.reshape(6, 1), flags=cv2.DECOMP_CHOLESKY)
    if not ok:  # degenerate geometry: fall back to the pseudo-inverse
        d = np.linalg.pinv(Hd) @ g
    return V, d.reshape(6), H


def refine_pose(obj: np.ndarray, img: np.ndarray, K: np.ndarray, rvec0: np.ndarray, tvec0: np.ndarray,
                cfg: PnPConfig = PnPConfig(), sw: np.ndarray | None = None):
    """Integrate the flow (34) from (rvec0, tvec0). Returns (x, V, J^T J, steps, converged).
    sw: sqrt of the weight per coordinate (2N,), None for equal weights.

    Stopping rule: the next step is below tol_step, the gradient below tol_grad,
    V no longer decreases (Gauss-Newton: at the floating-point floor), or max_steps.
    """
    img_flat = np.ascontiguousarray(img, dtype=np.float64).reshape(-1)
    x = np.concatenate((np.ravel(rvec0), np.ravel(tvec0))).astype(float, copy=False)
    n_pts = img_flat.size // 2
    V, d, H = _evaluate(obj, img_flat, K, x, cfg, sw)
    if cfg.dt is not None:
        h = cfg.dt / cfg.eps
    elif cfg.flow == "gauss-newton":
        h = 1.0
    else:  # stable limit of explicit Euler for the plain flow
        h = 0.9 / float(np.linalg.eigvalsh(H)[-1])
    steps = 0
    while steps < cfg.max_steps:
        if cfg.flow == "gauss-newton":
            dmax = float(np.abs(d).max())
            if dmax < cfg.tol_step:
                return x, V, H, steps, True
            gd = float(H @ d @ d)  # sum of squared corner motions of the step, px^2
            if dmax < cfg.final_step or gd < cfg.final_px**2 * n_pts:
                # inside the quadratic region (an IPPE seed usually is): take the last step
                # without re-evaluating;
                # V drops by the model's prediction, g^T d / 2 (J^T J barely changes)
                return x + d, V - 0.5 * gd, H, steps + 1, True
        steps += 1
        if cfg.integrator == "rk4":
            k2 = _evaluate(obj, img_flat, K, x + 0.5 * h * d, cfg, sw)[1]
            k3 = _evaluate(obj, img_flat, K, x + 0.5 * h * k2, cfg, sw)[1]
            k4 = _evaluate(obj, img_flat, K, x + h * k3, cfg, sw)[1]
            step = h / 6 * (d + 2 * k2 + 2 * k3 + k4)
        else:
            step = h * d
        x_new = x + step
        V_new, d_new, H_new = _evaluate(obj, img_flat, K, x_new, cfg, sw)
        if cfg.flow == "gauss-newton" and V_new >= V:
            if V_new <= V * (1 + 1e-9) + 1e-20:
                return x, V, H, steps, True  # no further decrease: at the minimum
            h *= 0.5  # a damped GN step that went uphill: halve it (keeps the flow a descent)
            continue
        x, V, d, H = x_new, V_new, d_new, H_new
        if float(np.abs(step).max()) < cfg.tol_step:
            return x, V, H, steps, True
        if cfg.flow == "gradient" and float(np.abs(d).max()) < cfg.tol_grad:
            return x, V, H, steps, True
    return x, V, H, steps, False


_SQUARE_IPPE = np.array([[-1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [-1.0, -1.0, 0.0]])


def ippe_square_inputs(corners: np.ndarray, tag_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(object (4, 3), image (4, 2)) for ``cv2.SOLVEPNP_IPPE_SQUARE`` from one layer's corners.

    IPPE_SQUARE wants the square centred at the origin as TL, TR, BR, BL; our corners
    (libapriltag's) run BL, BR, TR, TL as printed, so the image points are reversed.
    """
    return tag_size_m / 2 * _SQUARE_IPPE, np.ascontiguousarray(np.asarray(corners, float)[::-1])


def _planar_seeds(obj, img, K):
    """Both IPPE solutions as (rvec, tvec, V), best first (IPPE sorts them by its own RMS).

    Four corners of one square layer use the faster IPPE_SQUARE.
    """
    import cv2

    n_pts = obj.shape[0]
    if n_pts == 4:
        (x0, y0, _), (x1, y1, _), (x2, y2, _), (x3, y3, _) = obj.tolist()
        half = (x1 - x0) / 2
        tol = 1e-9 * abs(half)
        if (half > 0 and abs(y1 - y0) < tol and abs(x2 - x1) < tol and abs(y3 - y2) < tol
                and abs(x3 - x0) < tol and abs((y3 - y0) - 2 * half) < tol):
            cx, cy = (x0 + x2) / 2, (y0 + y2) / 2
            sq_obj, sq_img = ippe_square_inputs(img, 2 * half)
            n, rvecs, tvecs, errs = cv2.solvePnPGeneric(sq_obj, sq_img, K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
            V = n_pts * errs.reshape(-1) ** 2  # errs: RMS over the 2N coordinates; V = sum r^2 / 2
            if cx == 0 and cy == 0:
                return [(rvecs[k], tvecs[k], V[k]) for k in range(n)]
            return [(rvecs[k], tvecs[k].reshape(3) - cv2.Rodrigues(rvecs[k])[0] @ np.array([cx, cy, 0.0]),
                     V[k]) for k in range(n)]
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, K, None, flags=cv2.SOLVEPNP_IPPE)
    V = n_pts * errs.reshape(-1) ** 2
    return [(rvecs[k], tvecs[k], V[k]) for k in range(n)]


def _weighted_V(obj, img, K, rvec, tvec, sw) -> float:
    r, _ = _residuals_jacobian(obj, img, K, rvec, tvec)
    return 0.5 * float(np.sum((r * sw) ** 2))


def _second_seed(obj, img, K, rvec, tvec, V_seed, V_seed_best, V_best, cfg: PnPConfig, sw=None, s2_floor=0.0):
    """The second planar seed, worked only as far as the choice needs: (its error, its
    integrated solution as refine_pose returns it, or None where it was not integrated).

    Its seed error, when that already rules it out (over 4x the ambiguity ratio times
    the first seed's error, and 4x the likelihood margin above it, s2_floor the noise
    variance: seeds far from any minimum can both be poor); the plain flow
    integrates it; Gauss-Newton predicts the error from one evaluation (V - g^T d / 2,
    exact to second order) when that step is short (corners move < 0.5 px RMS), and
    integrates it otherwise or when the prediction is within 1.5x of V_best.
    """
    if V_seed > 4 * cfg.ambiguity_ratio * V_seed_best and V_seed - V_seed_best > 4 * cfg.twin_nll * s2_floor:
        return float(V_seed), None
    if cfg.flow == "gauss-newton":
        x = np.concatenate([np.ravel(rvec), np.ravel(tvec)]).astype(float)
        V, d, H = _evaluate(obj, img.reshape(-1), K, x, cfg, sw)
        gd = float(H @ d @ d)
        V_pred = V - 0.5 * gd
        if gd <= 0.25 * (img.size // 2) and V_pred >= 1.5 * V_best:
            return max(V_pred, 0.0), None
    sol = refine_pose(obj, img, K, rvec, tvec, cfg, sw)
    return sol[1], sol


def unit_vector(v, what: str) -> np.ndarray:
    """v (3 values) scaled to unit length; ConfigError naming ``what`` when it is not 3 finite
    values or is zero."""
    u = np.asarray(v, dtype=np.float64).reshape(-1)
    if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-9:
        raise ConfigError(f"{what} must be 3 finite values, not all zero, got {u.tolist()}")
    return u / np.linalg.norm(u)


def solve_pnp(obj: np.ndarray, img: np.ndarray, K: np.ndarray, cfg: PnPConfig = PnPConfig(),
              prior_R: np.ndarray | None = None, weights: np.ndarray | None = None,
              prior_up: np.ndarray | None = None) -> PnPResult:
    """Pose of a planar target (z = 0 in its frame) from N >= 4 corners.

    obj : (N, 3) pad-frame points with z = 0; img : (N, 2) undistorted pixels;
    K : (3, 3). prior_R breaks planar ambiguity (the previous frame's R).
    prior_up : (3,) unit vector or None: where the target's normal (its +z axis) points in
        the camera frame, as the vehicle's attitude says (the world's up, for a deck about
        level). Where no prior_R is given, it breaks the planar ambiguity: of two solutions
        that both explain the corners, the one whose normal is closer to it.
    weights : (N,) > 0 per corner, or None (all alike, the paper's V). The covariance
        then takes corner i's noise as sigma^2 / (w_i / max w); reproj_px stays the
        plain RMS over all corners.
    """
    import cv2

    obj = np.ascontiguousarray(obj, dtype=np.float64).reshape(-1, 3)
    img = np.ascontiguousarray(img, dtype=np.float64).reshape(-1, 2)
    if obj.shape[0] != img.shape[0] or obj.shape[0] < 4:
        raise ValueError(f"need N >= 4 matching points, got {obj.shape[0]} object and {img.shape[0]} image")
    if np.abs(obj[:, 2]).max() > 1e-9:
        raise ValueError("object points must be planar with z = 0 (pad frame)")
    if prior_up is not None:
        prior_up = unit_vector(prior_up, "prior_up")
    sw = None
    if weights is not None:
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape[0] != obj.shape[0] or not (np.isfinite(w).all() and (w > 0).all()):
            raise ValueError(f"weights must be {obj.shape[0]} finite values > 0, got {w.shape[0]}")
        if not (w == w[0]).all():
            sw = np.repeat(np.sqrt(w / w.max()), 2)
    seeds = _planar_seeds(obj, img, K)
    if not seeds:
        raise ValueError("IPPE found no pose: the corners are degenerate (collinear or repeated)")
    # the better seed is integrated to convergence (sols: (x, V, H, steps, converged));
    # the other only as far as the ambiguity decision needs
    sols = [refine_pose(obj, img, K, seeds[0][0], seeds[0][1], cfg, sw)]
    npts = obj.shape[0]
    dof = 2 * npts - 6

    def noise_var(V_fit: float) -> float:
        # noise variance (of a weight-1 corner: weighted residuals all have it when the weights
        # are right): residuals blended with the prior, which dominates with few corners
        return (2 * V_fit + 4 * cfg.pixel_sigma**2) / (dof + 4)

    def plausible(V_o: float, V_b: float) -> bool:
        # both twins explain the corners: by the error ratio, or (at the noise floor, where the
        # ratio of two tiny errors means nothing) by likelihood, exp(-(V_o - V_b) / s2) > 1e-3
        return V_o < cfg.ambiguity_ratio * V_b or V_o - V_b < cfg.twin_nll * noise_var(V_b)

    ratio, twin_ok = float("inf"), False
    if len(seeds) > 1:
        rv2, tv2, V0_2 = seeds[1]
        V_best = sols[0][1]
        V_other, second = _second_seed(obj, img, K, rv2, tv2, V0_2, seeds[0][2], V_best, cfg, sw, noise_var(V_best))
        decide = prior_R is not None or prior_up is not None  # a prior can choose between twins
        if V_other < V_best or (decide and plausible(V_other, V_best)):
            sols.append(second if second is not None else refine_pose(obj, img, K, rv2, tv2, cfg, sw))
            sols.sort(key=lambda s: s[1])
            V_other = sols[1][1]
        ratio = V_other / max(sols[0][1], 1e-18)
        twin_ok = plausible(V_other, sols[0][1])
        if len(sols) > 1 and twin_ok and decide:
            Ra, Rb = (cv2.Rodrigues(s[0][:3])[0] for s in sols)
            if prior_R is not None:
                flip = angle_between(prior_R, Rb) < angle_between(prior_R, Ra)
            else:  # the up prior decides only twins whose normals are over 2 up_tol_deg apart
                apart = np.degrees(np.arccos(np.clip(float(Ra[:, 2] @ Rb[:, 2]), -1.0, 1.0)))
                flip = apart > 2 * cfg.up_tol_deg and float(Rb[:, 2] @ prior_up) > float(Ra[:, 2] @ prior_up)
            if flip:
                sols.reverse()  # the prior decides; the reported ratio drops below 1
                ratio = 1.0 / ratio
    x, V, H, steps, conv = sols[0]
    R = cv2.Rodrigues(x[:3])[0]
    twin = None  # the other planar solution when both explain the corners
    if twin_ok:
        other = sols[1][0] if len(sols) > 1 else np.concatenate([np.ravel(rv2), np.ravel(tv2)])
        twin = (cv2.Rodrigues(other[:3])[0], other[3:], sols[1][1] if len(sols) > 1 else V_other)
    s2 = noise_var(V)
    ok, H_inv = cv2.invert(H, flags=cv2.DECOMP_CHOLESKY)  # J^T J is symmetric positive definite
    if not ok:
        _, H_inv = cv2.invert(H, flags=cv2.DECOMP_SVD)
    # from chi coordinates to a rotation error in the camera frame, R = exp(psi(d)) R_hat,
    # which stays well-behaved where chi wraps (views from above are rotations near pi):
    # cov = G H^-1 G^T with G = blockdiag(J_l(chi), I)
    Jl = left_jacobian(x[:3])
    H_inv[:3, :] = Jl @ H_inv[:3, :]
    H_inv[:, :3] = H_inv[:, :3] @ Jl.T
    cov = s2 * H_inv
    twin_prob = 0.0
    if twin is not None:
        # an ambiguous planar pose: the covariance of the two-solution mixture, weighted by their
        # likelihoods exp(-V / s2), so that it covers the error when the other twin is the truth
        R_o, t_o, V_o = twin
        twin_prob = float(1.0 / (1.0 + np.exp(np.clip((min(abs(V_o), 1e300) - V) / max(s2, 1e-12), -50, 50))))
        delta = np.concatenate([rotvec_from_rotation(R_o @ R.T), t_o - x[3:]])
        cov = cov + twin_prob * (1.0 - twin_prob) * np.outer(delta, delta)
    rms = float(np.sqrt(2 * V / npts)) if sw is None else reprojection_rms(obj, img, K, R, x[3:])
    return PnPResult(R_cp=R, t_cp=x[3:].copy(), rotvec=x[:3].copy(),
                     reproj_px=rms, cov=cov, ambiguity=float(ratio), twin_prob=twin_prob,
                     steps=steps, converged=conv, n_points=npts,
                     R_twin=None if twin is None else twin[0], t_twin=None if twin is None else np.ravel(twin[1]).copy())


def camera_position_in_pad(R_cp: np.ndarray, t_cp: np.ndarray) -> np.ndarray:
    """Eqs. (36)-(37): tau_c = T^-1 [0, 0, 0, 1]^T with T = [[R, phi], [0, 1]] -> -R^T phi."""
    T = np.eye(4)
    T[:3, :3] = R_cp
    T[:3, 3] = np.ravel(t_cp)
    return (np.linalg.inv(T) @ np.array([0.0, 0.0, 0.0, 1.0]))[:3]
