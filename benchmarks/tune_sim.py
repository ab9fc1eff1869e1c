"""Tune the simulated robot's spring tables to the paper's measured workspace.

    python benchmarks/tune_sim.py [--rig calibration/ruan-sim.toml]

Fits the per-spring bend and shortening of both segments, the bending stiffness
and the two-spring gain by least squares so that the 49-configuration sweep
matches the paper's figures (ruanvision.sim.workspace.PAPER_WORKSPACE), then prints the
fitted tables (to paste into ruanvision/sim/robot.py and the rig's [sim]) and
the resulting comparison. Scatter and hysteresis are off while tuning.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from scipy.optimize import least_squares

from ruanvision.rig import load_rig
from ruanvision.sim.robot import SimRobot
from ruanvision.sim.workspace import PAPER_WORKSPACE, paper_comparison, sweep

# (figure, target, scale): residual = (simulated - target) / scale
TARGETS = [
    ("tip_x_min_mm", -40.0, 9.5), ("tip_x_max_mm", 55.0, 9.5),
    ("tip_y_min_mm", -30.0, 7.0), ("tip_y_max_mm", 40.0, 7.0),
    ("tip_rise_mm", 35.0, 5.0),
    ("seg1_x_min_mm", -8.0, 3.0), ("seg1_x_max_mm", 9.0, 3.0),
    ("seg1_y_min_mm", -3.0, 3.0), ("seg1_y_max_mm", 10.0, 3.0),
    ("seg1_rise_mm", 7.0, 2.0), ("seg1_tilt_max_deg", 20.0, 2.0),
    ("seg2_rel_tilt_max_deg", 35.0, 3.5),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="calibration/ruan-sim.toml")
    args = ap.parse_args()
    rig = load_rig(args.rig)
    base = dataclasses.replace(rig.sim, scatter_strength=0.0, scatter_bend_deg=0.0,
                               hysteresis_bend_deg=0.0)

    def settings(x: np.ndarray):
        bend = tuple(tuple(float(v) for v in row) for row in x[:6].reshape(2, 3))
        short = tuple(tuple(float(v) for v in row) for row in x[6:12].reshape(2, 3))
        return dataclasses.replace(base, spring_bend_deg=bend, spring_shortening_mm=short,
                                   bending_stiffness_nmm2=float(x[12]) * 1e4,
                                   pair_gain=float(x[13]))

    def residuals(x: np.ndarray) -> np.ndarray:
        fig = paper_comparison(sweep(rig, SimRobot(rig, settings(x))))
        return np.array([(fig[k] - t) / s for k, t, s in TARGETS])

    x0 = np.concatenate([np.ravel(base.spring_bend_deg or [[30.0] * 3] * 2),
                         np.ravel(base.spring_shortening_mm or [[5.0] * 3] * 2),
                         [base.bending_stiffness_nmm2 / 1e4, base.pair_gain]])
    lo = np.concatenate([np.full(6, 5.0), np.full(6, 0.0), [1.0, 0.7]])
    hi = np.concatenate([np.full(6, 80.0), np.full(6, 20.0), [50.0, 1.6]])
    sol = least_squares(residuals, np.clip(x0, lo, hi), bounds=(lo, hi), diff_step=1e-3,
                        max_nfev=400)
    s = settings(sol.x)
    print("spring_bend_deg =", [[round(v, 1) for v in r] for r in s.spring_bend_deg])
    print("spring_shortening_mm =", [[round(v, 2) for v in r] for r in s.spring_shortening_mm])
    print("bending_stiffness_nmm2 =", round(s.bending_stiffness_nmm2, -2))
    print("pair_gain =", round(s.pair_gain, 3))
    fig = paper_comparison(sweep(rig, SimRobot(rig, s)))
    for key, value in fig.items():
        print(f"{key:24s} {value:8.2f}   paper {PAPER_WORKSPACE[key]}")


if __name__ == "__main__":
    main()
