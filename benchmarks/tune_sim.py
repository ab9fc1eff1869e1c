"""Tune the simulated robot's spring tables to the paper's measured workspace.

    python benchmarks/tune_sim.py [--rig calibration/ruan-sim.toml] [--max-nfev 60]
        [--start JSON] [--stage 1|2|both] [--soft 0.2] [--pair-gains]

Fits, per spring of both segments, the bend, the bending-direction offset and the
shortening, per segment the bend's taper (and with --pair-gains each pair's
gain), by least squares, so that the
49-configuration sweep matches the paper's figures
(ruanvision.sim.workspace.PAPER_WORKSPACE) within 5 % each; then prints the
fitted tables (to paste into ruanvision/sim/robot.py and the rig's [sim]), the
parameter vector as JSON (for --start) and the resulting comparison, with each
figure's distance from the paper. The sweep is the one `ruanvision sim workspace`
runs: the rig's scatter (seeded) and play stay on. The paper's own explanation
of its asymmetric workspace is unequal springs; a spring's direction offset is
the other way the real body is not the drawing.

An extreme is a maximum over 49 configurations, whose argument jumps as the
tables move; the fit works on soft extremes (log-sum-exp, a few tenths of a mm
wide) so that the least squares sees a gradient from every configuration near the
extreme, and a last run with --soft 0 fits the hard ones from there (a soft
extreme over the seven near-equal poses of segment 1 that segment 2 leaves it
with lies a few tenths beyond the hard one). Stage 1 fits segment 1's tables to
segment 1's figures, stage 2 segment 2's to the tip's (segment 1 moves the tip
too, but the tip barely moves segment 1). The defaults came from stage 1 then 2,
each soft then hard.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
from scipy.optimize import least_squares

from ruanvision.configs import Configuration
from ruanvision.rig import load_rig
from ruanvision.sim.robot import SimRobot
from ruanvision.sim.workspace import PAPER_WORKSPACE, Workspace, paper_comparison, sweep

# (figure, point, column, sense): the extreme of column over all configurations.
EXTREMES = {
    "tip_x_min_mm": ("tip", "x_mm", -1), "tip_x_max_mm": ("tip", "x_mm", 1),
    "tip_y_min_mm": ("tip", "y_mm", -1), "tip_y_max_mm": ("tip", "y_mm", 1),
    "seg1_x_min_mm": ("end1", "x_mm", -1), "seg1_x_max_mm": ("end1", "x_mm", 1),
    "seg1_y_min_mm": ("end1", "y_mm", -1), "seg1_y_max_mm": ("end1", "y_mm", 1),
    "seg1_tilt_max_deg": ("end1", "tilt_deg", 1),
}
# The scale is 5 % of the paper's figure (issue 15: every extreme within 5 %), so a
# residual within +-1 is within the tolerance; the tip's rise is a range (25-45 mm).
SEG1 = ["seg1_x_min_mm", "seg1_x_max_mm", "seg1_y_min_mm", "seg1_y_max_mm", "seg1_rise_mm",
        "seg1_tilt_max_deg"]
TIP = ["tip_x_min_mm", "tip_x_max_mm", "tip_y_min_mm", "tip_y_max_mm", "seg2_rel_tilt_max_deg",
       "tip_rise_mm"]
TARGET = {k: (35.0 if k == "tip_rise_mm" else float(PAPER_WORKSPACE[k])) for k in SEG1 + TIP}
SCALE = {k: (10.0 if k == "tip_rise_mm" else 0.05 * abs(TARGET[k])) for k in TARGET}
# Fitting within 5 % is not enough margin for the figures' rounding: aim at 3 %.
AIM = 0.6


def soft_figures(ws: Workspace, soft: float) -> dict[str, float]:
    """The figures with each extreme softened over a width ``soft`` (mm, deg; 0: hard)."""
    def _soft(values: np.ndarray, sense: int) -> float:
        v = sense * np.asarray(values, dtype=np.float64)
        top = v.max()
        if soft <= 0.0:
            return float(sense * top)
        return float(sense * (top + soft * np.log(np.exp((v - top) / soft).sum())))

    t = ws.table
    out = {}
    for key, (point, col, sense) in EXTREMES.items():
        out[key] = _soft(t.loc[t["point"] == point, col].to_numpy(), sense)
    rest = t["config"].map(lambda c: Configuration.parse(c).is_rest)
    for key, point in (("seg1_rise_mm", "end1"), ("tip_rise_mm", "tip")):
        z = t.loc[t["point"] == point, "z_mm"].to_numpy()
        out[key] = float(t.loc[(t["point"] == point) & rest, "z_mm"].iloc[0]) - _soft(z, -1)
    tilt = t.loc[(t["point"] == "tip") & t["config"].str.startswith("0/"), "tilt_deg"].to_numpy()
    out["seg2_rel_tilt_max_deg"] = _soft(tilt, 1)
    return out


def rows(v: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(x) for x in r) for r in v.reshape(2, 3))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="calibration/ruan-sim.toml")
    ap.add_argument("--max-nfev", type=int, default=60, help="per stage")
    ap.add_argument("--start", help="the 26 numbers a previous run printed, as JSON")
    ap.add_argument("--stage", choices=["1", "2", "both"], default="both")
    ap.add_argument("--pair-gains", action="store_true",
                    help="fit each pair's gain too (by default they stay as the start has them: "
                         "the defaults need none, and a PCC model has one gain for every pair)")
    ap.add_argument("--soft", type=float, default=0.2,
                    help="width of the soft extremes (mm, deg); 0 fits the hard ones")
    args = ap.parse_args()
    rig = load_rig(args.rig)
    base = rig.sim

    # x: per segment k, [bend A B C, offset A B C, shortening A B C, gain AB BC CA, taper].
    def settings(x: np.ndarray):
        x = x.reshape(2, 13)
        t = x[:, :12].reshape(2, 4, 3)
        return dataclasses.replace(base, spring_bend_deg=rows(t[:, 0]),
                                   spring_direction_offset_deg=rows(t[:, 1]),
                                   spring_shortening_mm=rows(t[:, 2]),
                                   spring_pair_gain=rows(t[:, 3]),
                                   bend_taper=tuple(float(v) for v in x[:, 12]))

    if args.start:
        x = np.asarray(json.loads(args.start), dtype=np.float64)
    else:
        tables = np.stack([np.asarray(base.spring_bend_deg or [[30.0] * 3] * 2),
                           np.asarray(base.spring_direction_offset_deg or [[0.0] * 3] * 2),
                           np.asarray(base.spring_shortening_mm or [[5.0] * 3] * 2),
                           np.asarray(base.spring_pair_gain or [[1.0] * 3] * 2)], axis=1)
        x = np.column_stack([tables.reshape(2, 12), base.bend_taper or (0.0, 0.0)]).ravel()
    lo = np.tile(np.concatenate([np.full(3, 3.0), np.full(3, -45.0), np.full(3, 0.0),
                                 np.full(3, 0.4), [-0.9]]), 2)
    hi = np.tile(np.concatenate([np.full(3, 80.0), np.full(3, 45.0), np.full(3, 15.0),
                                 np.full(3, 2.5), [0.9]]), 2)
    scale = np.tile(np.concatenate([np.full(3, 2.0), np.full(3, 5.0), np.full(3, 1.0),
                                    np.full(3, 0.1), [0.1]]), 2)
    x = np.clip(x, lo, hi)
    stages = {"1": [(slice(0, 13), SEG1)], "2": [(slice(13, 26), TIP)],
              "both": [(slice(0, 13), SEG1), (slice(13, 26), TIP)]}[args.stage]
    for block, keys in stages:
        part = np.arange(26)[block]
        if not args.pair_gains:
            part = part[(part % 13 < 9) | (part % 13 > 11)]

        def residuals(p: np.ndarray, part: np.ndarray = part, keys: list[str] = keys) -> np.ndarray:
            full = x.copy()
            full[part] = p
            fig = soft_figures(sweep(rig, SimRobot(rig, settings(full))), args.soft)
            return np.array([(fig[k] - TARGET[k]) / (AIM * SCALE[k]) for k in keys])

        sol = least_squares(residuals, x[part], bounds=(lo[part], hi[part]), diff_step=1e-3,
                            x_scale=scale[part], max_nfev=args.max_nfev, verbose=2)
        x[part] = sol.x
    s = settings(x)
    print("spring_bend_deg =", [[round(v, 2) for v in r] for r in s.spring_bend_deg])
    print("spring_direction_offset_deg =",
          [[round(v, 2) for v in r] for r in s.spring_direction_offset_deg])
    print("spring_shortening_mm =", [[round(v, 2) for v in r] for r in s.spring_shortening_mm])
    print("spring_pair_gain =", [[round(v, 3) for v in r] for r in s.spring_pair_gain])
    print("bend_taper =", [round(v, 3) for v in s.bend_taper])
    print("start =", json.dumps([round(float(v), 4) for v in x]))
    fig = paper_comparison(sweep(rig, SimRobot(rig, s)))
    worst = 0.0
    for key, value in fig.items():
        paper = PAPER_WORKSPACE[key]
        if isinstance(paper, tuple):
            print(f"{key:24s} {value:8.2f}   paper {paper[0]:g} to {paper[1]:g}")
            continue
        off = (value - paper) / abs(paper)
        worst = max(worst, abs(off))
        print(f"{key:24s} {value:8.2f}   paper {paper:g}  {100 * off:+6.1f} %")
    print(f"worst figure off the paper by {100 * worst:.1f} %")


if __name__ == "__main__":
    main()
