"""The simulated workspace: every configuration's settled pose, summarised per marker.

Also states the paper's measured two-segment workspace, so that the simulated
robot can be checked against it (tests, ``ruanvision sim workspace``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..configs import Configuration
from ..geometry.pcc import tilt_deg
from ..rig import Rig
from .robot import Shape, SimRobot

#: The paper's measured two-segment workspace (design.md): tip x and y ranges,
#: rest height and rise; first segment's end ranges, rise and tilt; the second
#: segment's tilt relative to the first at rest.
PAPER_WORKSPACE: dict[str, float | tuple[float, float]] = {
    "tip_x_min_mm": -40.0, "tip_x_max_mm": 55.0,
    "tip_y_min_mm": -30.0, "tip_y_max_mm": 40.0,
    "tip_rest_z_mm": 160.0, "tip_rise_mm": (25.0, 45.0),
    "seg1_x_min_mm": -8.0, "seg1_x_max_mm": 9.0,
    "seg1_y_min_mm": -3.0, "seg1_y_max_mm": 10.0,
    "seg1_rest_z_mm": 80.0, "seg1_rise_mm": 7.0, "seg1_tilt_max_deg": 20.0,
    "seg2_rel_tilt_max_deg": 35.0,
}


@dataclass(frozen=True)
class Workspace:
    """Settled poses of a sweep: one row per configuration and point (markers, segment ends, tip)."""

    table: pd.DataFrame  # columns: config, point, x_mm, y_mm, z_mm, tilt_deg

    def ranges(self) -> pd.DataFrame:
        """Per point: min and max of x, y, z and tilt, and the rise above the rest pose."""
        t = self.table
        g = t.groupby("point", sort=False)
        out = g[["x_mm", "y_mm", "z_mm", "tilt_deg"]].agg(["min", "max"])
        out.columns = [f"{a.removesuffix('_mm').removesuffix('_deg')}_{b}_{a.split('_')[-1]}"
                       for a, b in out.columns]
        rest = t[t["config"].map(lambda c: Configuration.parse(c).is_rest)].set_index("point")
        out["rest_z_mm"] = rest["z_mm"]
        out["rise_mm"] = out["rest_z_mm"] - out["z_min_mm"]
        return out


def sweep(rig: Rig, robot: SimRobot | None = None) -> Workspace:
    """Settle every configuration (7**n), returning to rest between them as the paper did."""
    robot = robot if robot is not None else SimRobot(rig)
    rows = []
    ends = np.cumsum(rig.robot.segment_lengths_mm)
    for config, shape in robot.workspace():
        rows += _rows(rig, config, shape, ends)
    return Workspace(pd.DataFrame(rows))


def _rows(rig: Rig, config: Configuration, shape: Shape, ends: np.ndarray) -> list[dict]:
    rows = []
    tilts = tilt_deg(shape.marker_axes)
    for i, m in enumerate(rig.markers):
        x, y, z = shape.marker_positions_mm[i]
        rows.append({"config": config.code, "point": m.name, "x_mm": x, "y_mm": y, "z_mm": z,
                     "tilt_deg": tilts[i]})
    pos, rot = shape.at_material(ends)
    end_tilts = tilt_deg(rot[:, :, 2])
    for k in range(len(ends)):
        name = "tip" if k == len(ends) - 1 else f"end{k + 1}"
        x, y, z = pos[k]
        rows.append({"config": config.code, "point": name, "x_mm": x, "y_mm": y, "z_mm": z,
                     "tilt_deg": end_tilts[k]})
    return rows


def paper_comparison(ws: Workspace) -> dict[str, float]:
    """The figures of :data:`PAPER_WORKSPACE` measured on a two-segment sweep."""
    r = ws.ranges()
    t = ws.table
    rel = t[(t["point"] == "tip") & t["config"].str.startswith("0/")]["tilt_deg"].max()
    return {
        "tip_x_min_mm": r.loc["tip", "x_min_mm"], "tip_x_max_mm": r.loc["tip", "x_max_mm"],
        "tip_y_min_mm": r.loc["tip", "y_min_mm"], "tip_y_max_mm": r.loc["tip", "y_max_mm"],
        "tip_rest_z_mm": r.loc["tip", "rest_z_mm"], "tip_rise_mm": r.loc["tip", "rise_mm"],
        "seg1_x_min_mm": r.loc["end1", "x_min_mm"], "seg1_x_max_mm": r.loc["end1", "x_max_mm"],
        "seg1_y_min_mm": r.loc["end1", "y_min_mm"], "seg1_y_max_mm": r.loc["end1", "y_max_mm"],
        "seg1_rest_z_mm": r.loc["end1", "rest_z_mm"], "seg1_rise_mm": r.loc["end1", "rise_mm"],
        "seg1_tilt_max_deg": r.loc["end1", "tilt_max_deg"],
        "seg2_rel_tilt_max_deg": float(rel),
    }
