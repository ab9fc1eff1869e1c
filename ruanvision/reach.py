"""Reach closed by the cameras: duties from the learned model, driven, measured, corrected.

The model (:mod:`ruanvision.model`) picks the configuration and duties for the
target; each iteration measures them as a campaign step (heat at the duties,
settle, capture and track, release, cool to rest: the same runner, the same
safety rules, the same journal) and corrects the duties from the measured miss:
quasi-Newton in duty space, the model's sensitivity to start with, updated by what
each measured move really did (Broyden), within a trust region (a move that made
the miss worse is taken back and the next one from the best duties is half as
long; one that helped lets the region grow again). A loop that stalls asks the
model once more, for an aim moved by the best measured miss (it may choose another
configuration), and starts afresh from there. The model's own choice keeps
each duty between the lowest level it measured the spring at and full power; the
corrections, measured, may go below. It stops when the end
effector is within the tolerance, after the most iterations allowed, or says why
it stopped: the target is outside the workspace (the convex hull of the points
the model was fitted on, or farther than the model can reach), a spring's on-time
limit cut a measurement, the measurement failed, or the miss stopped shrinking.

The folder is a campaign's (``journal.jsonl``, ``frames/``, ``campaign.rrd``,
``measurements.csv``): one step per iteration, and a ``reach`` event per
iteration with the aim, the duties, the prediction and the miss.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .campaign import session
from .campaign.documents import Dispatcher, Document, Event, Measurement
from .campaign.outputs import JournalWriter
from .campaign.plan import Heat, Plan, Step, measurement_actions
from .campaign.records import StepRecord
from .campaign.runner import Runner
from .model import Inverse, LearnedModel, inverse
from .workspaces import json_safe

#: The model's nearest point this far from the aim (in tolerances) means "outside the workspace".
_UNREACHABLE_TOLERANCES = 5.0
#: The miss must shrink by this much (mm) to count as an improvement; after _STALLS moves in
#: a row without one, or with the trust region below _MIN_MOVE, the loop has stalled.
_MIN_GAIN_MM = 0.05
_STALLS = 3
#: The largest change of a duty in one move (0-1), and the smallest worth measuring.
_MAX_MOVE = 0.25
_MIN_MOVE = 0.02
#: Times a stalled loop asks the model again (for an aim moved by the miss) before giving up.
_REPLANS = 1


@dataclass(frozen=True)
class Iteration:
    index: int
    aim_mm: tuple[float, float, float]
    point: str
    duty: dict[str, float]
    predicted_mm: tuple[float, float, float]
    measured_mm: tuple[float, float, float] | None
    miss_mm: float  # distance of the measured end effector from the target (NaN: not measured)
    tilt_deg: float
    direction_deg: float
    status: str  # the step's
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return json_safe({"iteration": self.index, "aim_mm": list(self.aim_mm), "point": self.point,
                          "duty": self.duty, "predicted_mm": list(self.predicted_mm),
                          "measured_mm": list(self.measured_mm) if self.measured_mm else None,
                          "miss_mm": self.miss_mm, "tilt_deg": self.tilt_deg,
                          "direction_deg": self.direction_deg, "status": self.status,
                          "reason": self.reason})


@dataclass
class ReachResult:
    target_mm: tuple[float, float, float]
    reached: bool = False
    stopped: str = ""  # why it stopped, when it did not reach
    inside_hull: bool | None = None
    iterations: list[Iteration] = field(default_factory=list)
    folder: Path | None = None

    @property
    def miss_mm(self) -> float:
        misses = [it.miss_mm for it in self.iterations if math.isfinite(it.miss_mm)]
        return misses[-1] if misses else math.nan

    def to_dict(self) -> dict[str, Any]:
        return json_safe({"target_mm": list(self.target_mm), "reached": self.reached,
                          "stopped": self.stopped, "inside_workspace": self.inside_hull,
                          "miss_mm": self.miss_mm, "iterations": [it.to_dict() for it in self.iterations],
                          "folder": str(self.folder) if self.folder else None})


def inside_hull(points_mm: np.ndarray, target_mm: Sequence[float] | np.ndarray) -> bool | None:
    """Whether the target is inside the convex hull of the points (None: they span no volume)."""
    from scipy.spatial import Delaunay, QhullError

    try:
        return bool(Delaunay(np.asarray(points_mm, float)).find_simplex(
            np.asarray(target_mm, float)[None])[0] >= 0)
    except (QhullError, ValueError):
        return None


def _jacobian(model: LearnedModel, d: np.ndarray, free: list[int], h: float = 0.02) -> np.ndarray:
    """(3, F) the model's end-effector sensitivity to the free springs' duties (mm per unit)."""
    base = model.end_effector_mm(d[None])[0]
    cols = []
    for j in free:
        e = d.copy()
        e[j] = e[j] - h if e[j] + h > 1.0 else e[j] + h
        cols.append((model.end_effector_mm(e[None])[0] - base) / (e[j] - d[j]))
    return np.column_stack(cols)


def _step(J: np.ndarray, d: np.ndarray, miss: np.ndarray, max_move: float = 0.25,
          lowest: np.ndarray | float = 0.0) -> np.ndarray:
    """Duties that move by ``miss`` under ``J``: bounded least squares, within ``lowest``-1
    and ``max_move`` of where they are (the map is only locally linear)."""
    from scipy.optimize import lsq_linear

    lo = np.maximum(lowest, d - max_move) - d
    hi = np.minimum(1.0, d + max_move) - d
    ok = hi > lo
    delta = np.zeros_like(d)
    if ok.any():
        sol = lsq_linear(J[:, ok], miss, bounds=(lo[ok], np.maximum(hi[ok], lo[ok] + 1e-12)))
        delta[ok] = sol.x
    return np.clip(d + delta, lowest, 1.0)


def reach_step(index: int, answer: Inverse, plan_settings: Any) -> Step:
    """One iteration as a campaign step: the standard measurement at the model's duties."""
    s = plan_settings
    actions = measurement_actions(s, s.heat_min_s, s.settle_max_s, s.cool_s)
    return Step(index, answer.config, 1, (Heat.at(s.heat_min_s, answer.duty), *actions[1:]))


def go(model: LearnedModel, hardware: session.Hardware, folder: Path, target_mm: Sequence[float], *,
       tilt_deg: float | None = None, direction_deg: float | None = None, mm_per_deg: float = 1.0,
       tolerance_mm: float = 1.0, max_iterations: int = 10,
       progress: Callable[[Iteration], None] | None = None) -> ReachResult:
    """Drive the end effector to ``target_mm`` (see the module doc); the springs are off when
    this returns or raises."""
    rig = model.rig
    target = np.asarray(target_mm, dtype=float)
    result = ReachResult((float(target[0]), float(target[1]), float(target[2])), folder=folder)
    hull = model.info.get("end_effector_mm")
    result.inside_hull = inside_hull(np.asarray(hull), target) if hull else None
    settings = rig.campaign
    header = {"target_mm": list(result.target_mm), "tilt_deg": tilt_deg, "direction_deg": direction_deg,
              "tolerance_mm": tolerance_mm, "max_iterations": max_iterations,
              "inside_workspace": result.inside_hull}
    camp = session.create(folder, rig, Plan((), settings), hardware.description,
                          extra={"reach": json_safe(header)})
    journal = JournalWriter(folder)
    bus = Dispatcher(journal, session.outputs(camp))
    records: list[StepRecord] = []

    def emit(doc: Document) -> None:
        bus(doc)
        if isinstance(doc, Measurement):
            records.append(doc.record)

    try:
        emit(Event("start", f"reach ({target[0]:g}, {target[1]:g}, {target[2]:g}) mm",
                   {"hardware": hardware.description, "reach": json_safe(header)}))
        try:
            _loop(model, hardware, emit, records, result, target, tilt_deg, direction_deg, mm_per_deg,
                  tolerance_mm, max_iterations, progress)
        except BaseException as exc:
            reason = ("interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt)
                      else f"{type(exc).__name__}: {exc}")
            with contextlib.suppress(Exception):
                emit(Event("interrupted", reason, level="ERROR"))
            raise
        emit(Event("end", "reached" if result.reached else f"stopped: {result.stopped}",
                   {"result": result.to_dict()}))
    finally:
        with contextlib.suppress(Exception):
            hardware.driver.all_off()
        with contextlib.suppress(Exception):
            hardware.close()
        bus.close()
    return result


def _loop(model: LearnedModel, hardware: session.Hardware, emit: Callable[[Document], None],
          records: list[StepRecord], result: ReachResult, target: np.ndarray, tilt_deg: float | None,
          direction_deg: float | None, mm_per_deg: float, tolerance_mm: float, max_iterations: int,
          progress: Callable[[Iteration], None] | None) -> None:
    rig = model.rig
    ee = rig.end_effector
    if result.inside_hull is False:
        result.stopped = ("the target is outside the workspace (the convex hull of the points the "
                          "model was fitted on)")
        return
    limits = hardware.driver.limits
    springs = model.springs
    answer = inverse(model, target, tilt_deg=tilt_deg, direction_deg=direction_deg, mm_per_deg=mm_per_deg)
    if answer.distance_mm > _UNREACHABLE_TOLERANCES * tolerance_mm:
        result.stopped = (f"the target is outside the workspace: the model's nearest point "
                          f"({answer.point}) is {answer.distance_mm:.1f} mm from it")
        return
    config = answer.config
    free = [springs.index(sp) for sp in config.springs if sp in model.pwm]
    d = answer.duty_vector(springs)
    best = math.inf
    stalled = 0
    J: np.ndarray | None = None
    last: tuple[np.ndarray, np.ndarray] | None = None
    # A trust region in duty space: a move that made the miss worse is taken back (the next
    # move starts from the best duties measured) and the region halves; one that helped lets
    # it grow again. The alloy's response to duty is steep, so the linear step can overshoot.
    best_at: tuple[np.ndarray, np.ndarray] | None = None
    radius = _MAX_MOVE
    aim, replans, overall = target.copy(), _REPLANS, math.inf
    for k in range(max_iterations):
        duty = {sp: float(round(d[springs.index(sp)], 4)) for sp in config.springs}
        step = reach_step(k, Inverse(config, duty, answer.position_mm, answer.tilt_deg, answer.direction_deg,
                                     answer.distance_mm, answer.angle_deg), rig.campaign)
        plan = Plan((step,), rig.campaign)
        if limits is not None:
            plan.check_limits(limits.max_on_s, limits.cooldown_s)
            plan.check_pwm(limits.pwm_mask)
        runner = Runner(plan, rig, driver=hardware.driver, cameras=hardware.cameras,
                        tracker=hardware.tracker, clock=hardware.clock, emit=emit)
        runner.run(set())
        record = records[-1]
        s = record.summary.get(ee)
        measured = s.position_mm if s is not None and s.n else None
        miss = float(np.linalg.norm(np.asarray(measured) - target)) if measured is not None else math.nan
        predicted = model.end_effector_mm(d[None])[0]
        it = Iteration(k, (float(target[0]), float(target[1]), float(target[2])), step.point, duty,
                       (float(predicted[0]), float(predicted[1]), float(predicted[2])), measured, miss,
                       s.tilt_deg if s is not None else math.nan,
                       s.direction_deg if s is not None else math.nan, record.status, record.reason)
        result.iterations.append(it)
        emit(Event("reach", f"iteration {k}: {step.point}, miss "
                   + (f"{miss:.2f} mm" if math.isfinite(miss) else "not measured"),
                   {"iteration": it.to_dict()}))
        if progress is not None:
            progress(it)
        if not record.ok or measured is None:
            why = record.reason or "the end effector was not found"
            result.stopped = ("a spring's on-time limit cut the measurement: " + why
                              if "on-time limit" in why else f"the measurement failed: {why}")
            return
        if miss <= tolerance_mm:
            result.reached = True
            return
        p = np.asarray(measured, dtype=float)
        overall = min(overall, miss)
        if miss < best - _MIN_GAIN_MM:
            best, stalled, best_at = miss, 0, (d.copy(), p)
            radius = min(_MAX_MOVE, 2.0 * radius)
        else:
            stalled += 1
            radius *= 0.5
            if stalled >= _STALLS or radius < _MIN_MOVE:
                if replans == 0 or best_at is None:
                    result.stopped = f"no improvement: the miss stays at {overall:.2f} mm or more"
                    return
                # Stuck (a duty at its bound, too few free springs for the target): ask the
                # model once more, for an aim moved by the best measured miss, so that it may
                # choose another configuration; the search starts afresh from there.
                replans -= 1
                aim = aim + (target - best_at[1])
                answer = inverse(model, aim, tilt_deg=tilt_deg, direction_deg=direction_deg,
                                 mm_per_deg=mm_per_deg)
                config = answer.config
                free = [springs.index(sp) for sp in config.springs if sp in model.pwm]
                d = answer.duty_vector(springs)
                best, stalled, best_at, J, last, radius = math.inf, 0, None, None, None, _MAX_MOVE
                continue
        if not free:
            result.stopped = (f"no improvement possible: {config.code}'s springs have no PWM, so their "
                              f"duties cannot be corrected (miss {miss:.2f} mm)")
            return
        # Quasi-Newton in duty space: the model's sensitivity to start, then corrected by what
        # each move really did (Broyden), so a model that is off in gain still converges.
        if J is None:
            J = _jacobian(model, d, free)
        elif last is not None:
            dd, dp = d[free] - last[0][free], p - last[1]
            if float(dd @ dd) > 1e-10:
                J = J + np.outer(dp - J @ dd, dd) / float(dd @ dd)
        last = (d.copy(), p)
        assert best_at is not None
        d = best_at[0].copy()
        # Below the lowest level the model measured a spring at, its guess of the alloy is poor,
        # but a measured move there is not: the corrections may go down to off.
        d[free] = _step(J, d[free], target - best_at[1], max_move=radius)
    result.stopped = f"{max_iterations} iteration(s) without coming within {tolerance_mm:g} mm"

