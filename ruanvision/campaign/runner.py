"""The one runner that executes a campaign plan: it owns the driver, the cameras and the clock.

Each step of the plan is a sequence of actions (:mod:`ruanvision.campaign.plan`):
heat, settle (judged from the markers), capture (grab, track), release, cool.
The runner executes them and emits documents (:mod:`ruanvision.campaign.documents`)
as it goes; it writes nothing itself: the journal, the recording and the
measurements table are subscribers. A step whose rings are not all found, or
whose reprojection is over the limit, is measured again (bounded), then
recorded as failed with its reason; the cooling after a step runs while its
documents are written.

Whatever stops the run (Ctrl-C, SIGTERM, an exception, a lost serial link), the
springs are switched off first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np

from ..clock import Clock
from ..configs import spring_names
from ..errors import CampaignError, SpringCoolingDown
from ..hardware.cameras import CameraSource, Frames
from ..hardware.driver import SpringDriver
from ..rig import Rig
from ..tracking import FrameResult
from . import measure
from .documents import CapturedFrame, Document, Measurement, Stage, StepEnded, StepStarted
from .folder import digest
from .journal import now_iso
from .outputs import frame_file, frame_files
from .plan import Action, Capture, Cool, Heat, Plan, Release, Settle, Step
from .records import Attempt, FrameRecord, SettleSample, StepRecord, TrackedMarker


class Terminated(BaseException):
    """SIGTERM: stop like Ctrl-C (springs off, data kept), but say why."""


class FrameTracker(Protocol):
    """What the runner needs of the ring tracker (:class:`ruanvision.tracking.Tracker`):
    one image per camera in, the rig's markers out (their ``track --json`` form via
    ``to_dict()``, and the bands each camera gave in ``detections``)."""

    def track(self, images: Mapping[str, np.ndarray]) -> FrameResult: ...


@dataclass
class RunResult:
    measured: list[int] = field(default_factory=list)  # step indices committed in this run
    failed: list[int] = field(default_factory=list)


@dataclass
class _Attempt:
    """What executing a step's actions up to the release gave."""

    captured: list[tuple[Frames, FrameRecord]] = field(default_factory=list)
    settle: list[SettleSample] = field(default_factory=list)
    settled: bool = False
    t_on: float = 0.0  # robot time the springs went on
    on_s: float = 0.0
    released_at: float | None = None  # robot time they were all switched off
    problems: list[str] = field(default_factory=list)  # beside the frames' (a spring cut)


class Runner:
    """Executes ``plan`` from where the journal left off; every document goes to ``emit``."""

    def __init__(self, plan: Plan, rig: Rig, *, driver: SpringDriver, cameras: CameraSource,
                 tracker: FrameTracker, clock: Clock, emit: Callable[[Document], None]) -> None:
        self.plan = plan
        self.rig = rig
        self.driver = driver
        self.cameras = cameras
        self.tracker = tracker
        self.clock = clock
        self.emit = emit
        self.settings = plan.settings
        self._step_wall_s: list[float] = []
        self._duty: dict[str, float] = {}  # duties set on the driver below full power
        self._held = 0  # springs a held step left on for the next one (bitmask)

    # -- the loop -----------------------------------------------------------
    def run(self, done: set[int]) -> RunResult:
        result = RunResult()
        remaining = [st for st in self.plan.steps if st.index not in done]
        try:
            for step in remaining:
                t0 = time.monotonic()
                with self._still():
                    self.emit(StepStarted(step, self.eta_s(step)))
                record, captured, backbone = self.measure(step)
                # The cooling runs while the step is written; a held step's springs stay on, so
                # on the simulated rig its robot time stands still meanwhile.
                with self._still():
                    q = self.settings.jpeg_quality
                    kept = [CapturedFrame(step.index, rec, {name: _jpeg(img, q)
                                                            for name, img in frames.images.items()})
                            for frames, rec in captured]
                    record = with_digests(record, kept)
                    after = _Attempt(released_at=self.clock.now())
                    for doc in kept:
                        self.emit(doc)
                    self.emit(Measurement(record, backbone))
                    result.measured.append(step.index)
                    if not record.ok:
                        result.failed.append(step.index)
                    for action in _after_release(step.actions):
                        self._execute(step, action, after)
                self._step_wall_s.append(time.monotonic() - t0)
                with self._still():
                    self.emit(StepEnded(step, record, self.eta_s(step, after=True)))
        finally:
            self._safe_off()
        return result

    def _safe_off(self) -> None:
        # If even this fails (link gone), the driver's own watchdog switches everything off.
        with contextlib.suppress(Exception):
            self.driver.all_off()

    def _sleep_until(self, t: float) -> None:
        delay = t - self.clock.now()
        if delay > 0:
            self.clock.sleep(delay)

    def eta_s(self, step: Step, *, after: bool = False) -> float:
        """Wall seconds left from ``step`` on (``after``: once it is done): the plan's robot
        time at the clock's speed, or the pace so far."""
        start = step.index + 1 if after else step.index
        if self._step_wall_s:
            return float(np.median(self._step_wall_s)) * (len(self.plan.steps) - start)
        return self.plan.duration_s(start=start) / getattr(self.clock, "speed", 1.0)

    def _stage(self, step: Step, name: str) -> None:
        with self._still():
            self.emit(Stage(step, name, self.eta_s(step)))

    def _still(self) -> contextlib.AbstractContextManager[None]:
        """Robot time stands still (simulated rig) while springs a held step left on wait for
        the host's bookkeeping: it is no part of the path's heating."""
        return self.clock.paused() if self._held else contextlib.nullcontext()

    # -- the calibration check ---------------------------------------------
    def check_rest(self, held_radii_mm: Mapping[str, tuple[float, ...]] | None = None
                   ) -> dict[str, Any]:
        """Measure the rest pose (springs off) and compare it with the rig's geometry.

        A drifted calibration, or a robot moved on its mount, shows as markers away
        from where the rig puts them at rest. At rest the rings' radii are measured
        too (the band's and the body's beside it: tape stands proud, a cast body is
        off its diameter) and the tracker holds them for the run, so that every
        pose is fitted with the same bands; ``held_radii_mm`` (an earlier run's,
        from the journal) are held instead of measured. Returns the check as a
        journal-ready dict, the radii under ``ring_radii_mm``, and under
        ``jpeg_frames`` whether each camera's frames were JPEG (where the tracker says).
        """
        from ..calibrate.check import check_rest_pose
        from .records import clean

        self._safe_off()
        hold = getattr(self.tracker, "hold_radii", None)
        release = getattr(self.tracker, "release_radii", None)
        if held_radii_mm and hold is not None:
            hold(dict(held_radii_mm))
        elif release is not None:
            release()
        results: list[FrameResult] = []
        frames = []
        for k in range(self.settings.frames):
            with self.clock.paused():
                grabbed = self.cameras.grab()
                result = self.tracker.track(grabbed.images)
            results.append(result)
            frames.append((grabbed, FrameRecord.from_tracking(result, grabbed, k)))
        names = self.rig.marker_names
        summary = measure.summarize(names, [rec.markers for _, rec in frames])
        nan3 = (math.nan,) * 3
        pos = np.array([summary[n].position_mm or nan3 for n in names], dtype=float)
        ax = np.array([summary[n].axis or nan3 for n in names], dtype=float)
        check = dict(clean(check_rest_pose(self.rig, pos, ax).to_dict()))
        radii = dict(held_radii_mm) if held_radii_mm else measure.rest_radii(names, results)
        if radii and hold is not None:
            hold(radii)
            check["ring_radii_mm"] = {k: [round(float(v[0]), 4), round(float(v[1]), 4)]
                                      for k, v in radii.items()}
            sigmas = {k: round(float(v[2]), 4) for k, v in radii.items() if len(v) > 2}
            if sigmas:
                check["ring_radius_sigma_mm"] = sigmas
            check["ring_radii_from"] = "an earlier run's rest pose" if held_radii_mm else "the rest pose"
        # Whether each camera's frames were JPEG, as the tracker told (a re-processing
        # of the kept frames, re-encoded as JPEG, measures them as these were measured).
        flags = getattr(self.tracker, "jpeg_frames", None)
        if isinstance(flags, Mapping) and flags:
            check["jpeg_frames"] = {str(k): bool(v) for k, v in flags.items()}
        return check

    # -- one step -----------------------------------------------------------
    def measure(self, step: Step) -> tuple[StepRecord, list[tuple[Frames, FrameRecord]], np.ndarray | None]:
        """Measure ``step`` (with its retries): its record, the kept frames and the fitted backbone.

        The springs are off when this returns.
        """
        s = self.settings
        attempts: list[Attempt] = []
        outcome = _Attempt()
        problems: list[str] = []
        for attempt in range(1, s.retries + 2):
            if attempt > 1 and step.heats:
                self.driver.all_off()  # a held step keeps its springs on: never cool them heated
                self._stage(step, f"cool before retry {attempt}")
                self.clock.sleep(max(step.cool_s, s.cool_s))
            outcome = self._attempt(step)
            problems = sorted({p for _, rec in outcome.captured
                               for p in measure.frame_problems(rec.markers, s.max_reprojection_px)}
                              | set(outcome.problems))
            attempts.append(Attempt(attempt, tuple(problems), outcome.settled, round(outcome.on_s, 3),
                                    tuple(outcome.settle)))
            if not problems:
                break
        with self._still():
            return self._record(step, attempts, outcome, problems)

    def _record(self, step: Step, attempts: list[Attempt], outcome: _Attempt, problems: list[str]
                ) -> tuple[StepRecord, list[tuple[Frames, FrameRecord]], np.ndarray | None]:
        names = self.rig.marker_names
        summary = measure.summarize(names, [rec.markers for _, rec in outcome.captured])
        arcs, backbone = measure.fit_step(self.rig, summary)
        truth = outcome.captured[-1][0].truth if outcome.captured else None
        jpeg_names = frame_files([fr.images.keys() for fr, _ in outcome.captured])
        duty = step.duty
        record = StepRecord(
            index=step.index, config=step.config.code, repeat=step.repeat,
            status="ok" if not problems else "failed", reason="; ".join(problems),
            attempts=tuple(attempts), time=now_iso(), frames=tuple(rec for _, rec in outcome.captured),
            summary=summary, arcs=arcs, frame_files=jpeg_names, truth=truth,
            duty=duty if any(d < 1.0 for d in duty.values()) else None)
        return record, outcome.captured, backbone

    def _grab_and_track(self, index: int) -> tuple[Frames, FrameRecord]:
        # Robot time stands still while the simulation renders and the tracker runs.
        with self.clock.paused():
            frames = self.cameras.grab()
            result = self.tracker.track(frames.images)
            return frames, FrameRecord.from_tracking(result, frames, index)

    def _attempt(self, step: Step) -> _Attempt:
        """Execute the step's actions up to (and including) the release; a step that holds
        (no release: a hysteresis path) leaves its springs on for the next step."""
        out = _Attempt()
        completed = False
        try:
            for action in _until_release(step.actions):
                self._execute(step, action, out)
            completed = True
        finally:
            self._held = step.config.mask if completed and step.holds else 0
            if out.released_at is None and not self._held:
                self.driver.all_off()
        out.on_s = self.clock.now() - out.t_on
        return out

    def _execute(self, step: Step, action: Action, out: _Attempt) -> None:
        match action:
            case Heat(min_s=min_s):
                self._stage(step, "heat" if step.heats else "settle")
                out.problems += self._check_held(step)
                self._switch_on(step)
                out.t_on = self.clock.now()
                if step.heats:
                    self.clock.sleep(min_s)
            case Settle():
                self._stage(step, "settle")
                out.settled = self._settle(step, action, out)
            case Capture(frames=n, interval_s=interval):
                self._stage(step, "capture")
                for k in range(n):
                    if k:
                        self.clock.sleep(interval)
                    out.captured.append(self._grab_and_track(k))
                out.problems += self._check_still_on(step)
            case Release():
                with self.clock.paused():  # a command's round trip is no robot time (see _switch_on)
                    self.driver.all_off()
                out.released_at = self.clock.now()
            case Cool(s=cool_s):
                self._stage(step, "cool")
                released = out.released_at if out.released_at is not None else self.clock.now()
                self._sleep_until(released + cool_s)
            case _:
                raise CampaignError(f"step {step.index}: the runner cannot execute {action!r}")

    def _settle(self, step: Step, settle: Settle, out: _Attempt) -> bool:
        """Grab frames until the markers hold still, or the time is up; True if they did."""
        history: list[list[TrackedMarker]] = []
        while True:
            frames, rec = self._grab_and_track(-1)
            history.append(list(rec.markers))
            window = history[-settle.frames:]
            moved = measure.movement_mm(window) if len(window) >= settle.frames else math.inf
            t = self.clock.now() - out.t_on
            out.settle.append(SettleSample(round(t, 3), frames.wall_time,
                                           None if math.isinf(moved) else round(moved, 4)))
            if moved < settle.threshold_mm:
                return True
            if t + settle.interval_s > settle.max_s:
                return False
            self.clock.sleep(settle.interval_s)

    def _check_held(self, step: Step) -> list[str]:
        """A step that takes over held springs is measured from the held side only if they
        are still on (the driver's on-time limit may have cut them in between)."""
        held, self._held = self._held & step.config.mask, 0
        status_of = getattr(self.driver, "status", None)
        if not held or status_of is None:
            return []
        with self.clock.paused():
            status = status_of()
        off = held & ~status.on_mask
        if not off:
            return []
        names = [sp for i, sp in enumerate(spring_names(step.config.n_segments)) if off >> i & 1]
        return [f"held spring(s) {' '.join(names)} went off before this step (the driver's on-time "
                "limit): it was not measured coming from the step before"]

    def _check_still_on(self, step: Step) -> list[str]:
        """A spring the driver cut (its on-time limit) during the step makes the frames wrong:
        say so rather than record them as the step's pose."""
        status_of = getattr(self.driver, "status", None)
        if not step.heats or status_of is None:
            return []
        with self.clock.paused():
            status = status_of()
        off = step.config.mask & ~status.on_mask
        if not off:
            return []
        names = [sp for i, sp in enumerate(spring_names(step.config.n_segments)) if off >> i & 1]
        return [f"spring(s) {' '.join(names)} went off before the capture ended (the driver's "
                "on-time limit)"]

    def _set_duty(self, step: Step) -> None:
        """The step's duties on the driver (DUTY before SET), changing only what differs."""
        change = {sp: d for sp, d in step.duty.items() if self._duty.get(sp, 1.0) != d}
        if not change:
            return
        set_duty = getattr(self.driver, "set_duty", None)
        if set_duty is None:
            raise CampaignError(f"step {step.index} ({step.point}) heats below full power, but "
                                f"the driver {type(self.driver).__name__} cannot set a duty")
        with self.clock.paused():
            set_duty(change)
        self._duty.update(change)
        for sp in [sp for sp, d in self._duty.items() if d >= 1.0]:
            del self._duty[sp]

    def _switch_on(self, step: Step) -> None:
        """Heat the step's springs; a spring still in the driver's cool-down is waited for."""
        self._set_duty(step)
        for _ in range(3):
            try:
                # Robot time stands still during the command's round trip: on the simulated
                # rig at 100x a 10 ms exchange would otherwise be a second of heating.
                with self.clock.paused():
                    self.driver.set_springs(step.config)
                return
            except SpringCoolingDown as exc:
                self._stage(step, f"wait for {', '.join(exc.springs)} to cool")
                self.clock.sleep(exc.remaining_s + 0.05)
        self.driver.set_springs(step.config)


def _until_release(actions: tuple[Action, ...]) -> tuple[Action, ...]:
    """The actions of one attempt: everything up to the first release (a step without one
    holds its springs on into the next step; they come off if anything goes wrong)."""
    for i, a in enumerate(actions):
        if isinstance(a, Release):
            return actions[: i + 1]
    return actions


def _after_release(actions: tuple[Action, ...]) -> tuple[Action, ...]:
    return actions[len(_until_release(actions)):]


def with_digests(record: StepRecord, kept: Sequence[CapturedFrame]) -> StepRecord:
    """``record`` with the size and SHA-256 of every JPEG its step keeps (checked on resume)."""
    return dataclasses.replace(record, frame_digests={
        frame_file(cam, doc.record.frame): digest(data) for doc in kept for cam, data in doc.jpegs.items()})


def decode_jpeg(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise CampaignError("a kept frame is not a readable JPEG")
    return img


def _jpeg(image: np.ndarray, quality: int) -> bytes:
    # Full-resolution chroma (4:4:4): the tracker finds band edges in the colour signal,
    # which the usual 4:2:0 subsampling blurs. Measured on re-tracked frames at quality 92:
    # 0.056 mm RMS with 4:4:4 against 0.075 mm with 4:2:0 (0.034 mm on the raw frames),
    # for 0.73 MB of recording per configuration instead of 0.56.
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality),
              cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
    ok, buf = cv2.imencode(".jpg", image, params)
    if not ok:
        raise CampaignError("cannot encode a frame as JPEG")
    return buf.tobytes()
