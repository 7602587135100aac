"""Design horizontal and vertical gains for a vehicle whose autopilot achieves the commanded
acceleration late: the `autopilot` preset of nestedtag.guidance.presets.

With a first-order lag tau between command and achieved acceleration, the horizontal loop
(9)-(10) has the characteristic polynomial tau s^5 + s^4 + k2 s^3 + k1 s^2 + k4 s + k3 and the
vertical cascade (42) tau s^3 + s^2 + k6 s + k5 k6. The gains minimise the largest
Re(p) + 0.7 |Im(p)| over the poles (fast and well damped: every pole inside a 55-degree
sector). Measured on ArduPilot 4.6 SITL in GUIDED: 0.35-0.5 s of lag (an acceleration step),
2.5 m/s^2 at most (WPNAV_ACCEL); the preset uses tau = 0.3 s, the fastest design that still
landed in the simulator with 0.4 s (`nestedtag land --sim --scenario autopilot`).

Usage: python tools/design_autopilot_gains.py [--tau 0.3]   (needs scipy, from the train extra)
"""

from __future__ import annotations

import argparse

import numpy as np


def _cost(roots: np.ndarray) -> float:
    return float((roots.real + 0.7 * np.abs(roots.imag)).max())


def design(tau: float):
    from scipy.optimize import minimize

    def horizontal(logk):
        k1, k2, k3, k4 = np.exp(logk)
        return _cost(np.roots([tau, 1, k2, k1, k4, k3]))

    best = None
    for bw in (0.3, 0.5, 0.7):  # start from four poles at -bw, keep the best optimum
        p = np.poly([-bw] * 4).real
        res = minimize(horizontal, np.log([p[2], p[1], p[4], p[3]]), method="Nelder-Mead",
                       options=dict(maxiter=8000, xatol=1e-7, fatol=1e-9))
        best = res if best is None or res.fun < best.fun else best
    k = np.exp(best.x)

    def vertical(logk):
        k5, k6 = np.exp(logk)
        return _cost(np.roots([tau, 1, k6, k5 * k6]))

    v = np.exp(minimize(vertical, np.log([0.5, 1.5]), method="Nelder-Mead").x)
    return k, v


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tau", type=float, default=0.3, help="acceleration lag of the autopilot, s")
    a = ap.parse_args()
    k, v = design(a.tau)
    print(f"tau {a.tau:g} s: HorizontalGains({k[0]:.4f}, {k[1]:.4f}, {k[2]:.4f}, {k[3]:.4f}), "
          f"VerticalGains({v[0]:.3f}, {v[1]:.3f})")
    print("  horizontal poles", np.round(np.roots([a.tau, 1, k[1], k[0], k[3], k[2]]), 3).tolist())
    print("  vertical poles  ", np.round(np.roots([a.tau, 1, v[1], v[0] * v[1]]), 3).tolist())


if __name__ == "__main__":
    main()
