"""How long a campaign will take: the plan's waiting, plus the frames it renders, tracks and keeps.

The waiting is the plan's robot time at the clock's speed (100x on the simulated
rig, where it is the smaller part). Every frame grabbed is tracked; the
simulated rig renders it first; the frames a step keeps are JPEG-encoded. Those
costs depend on the machine and on what else it is doing, so they are measured
here, now, on frames of the rig itself (:func:`measure_costs`), rather than
kept as constants. The estimate assumes the nominal pace: every step settles at
the first chance and no step is measured again.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

from ..configs import Configuration
from ..rig import Rig
from .plan import Capture, Plan, Settle
from .runner import _jpeg


@dataclass(frozen=True)
class FrameCosts:
    """Wall seconds per frame, measured on this machine: rendering both views (None on a
    rig whose cameras are not simulated), tracking them, encoding a kept frame's JPEGs."""

    render_s: float | None
    track_s: float
    encode_s: float


def measure_costs(rig: Rig, plan: Plan, *, simulated: bool) -> FrameCosts:
    """Render (or, for real cameras, take the rendered frames as stand-ins of the same size),
    track and encode frames of ``rig``'s robot at rest, then in two of ``plan``'s configurations.

    The first render and track are not timed (they set things up once per campaign); each
    timed track follows one of another pose, as a step's first frames follow the last step's.
    """
    from ..sim.render import SimCameras
    from ..sim.robot import SimRobot
    from ..tracking import Tracker

    robot = SimRobot(rig)
    cameras = SimCameras(rig)
    tracker = Tracker(rig)
    rest = Configuration.rest(rig.robot.n_segments)
    bent = list(dict.fromkeys(st.config for st in plan.steps if not st.config.is_rest)) or [rest]
    configs = [rest, bent[0], bent[len(bent) // 2]]
    renders, tracks, encodes = [], [], []
    for k, config in enumerate(configs):
        t0 = time.perf_counter()
        images = cameras.render(robot.settled_shape(config))
        t1 = time.perf_counter()
        tracker.track(images)
        t2 = time.perf_counter()
        jpegs = [_jpeg(img, rig.campaign.jpeg_quality) for img in images.values()]
        t3 = time.perf_counter()
        del jpegs
        if k:
            renders.append(t1 - t0)
            tracks.append(t2 - t1)
            encodes.append(t3 - t2)
    return FrameCosts(statistics.median(renders) if simulated else None, statistics.median(tracks),
                      statistics.median(encodes))


@dataclass(frozen=True)
class Estimate:
    """A run's wall time at the nominal pace, and what it is made of."""

    waiting_s: float  # the plan's robot time at the clock's speed
    frames: int  # grabbed and tracked (the rest check's, settling, captured)
    kept: int  # captured frames, JPEG-encoded and written
    costs: FrameCosts

    @property
    def computing_s(self) -> float:
        c = self.costs
        return self.frames * ((c.render_s or 0.0) + c.track_s) + self.kept * c.encode_s

    @property
    def total_s(self) -> float:
        return self.waiting_s + self.computing_s


def estimate(plan: Plan, costs: FrameCosts, *, speed: float, start: int = 0,
             rest_check: bool = True) -> Estimate:
    """The run of ``plan`` from step ``start`` on a clock ``speed`` times real time."""
    frames = plan.settings.frames if rest_check else 0
    kept = 0
    for step in plan.steps[start:]:
        for action in step.actions:
            if isinstance(action, Settle):
                frames += action.frames
            elif isinstance(action, Capture):
                frames += action.frames
                kept += action.frames
    return Estimate(plan.duration_s(start=start) / speed, frames, kept, costs)
