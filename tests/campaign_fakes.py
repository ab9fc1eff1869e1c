"""Test doubles for the campaign runner: a driver that checks safety, a tracker that reads the
truth, camera sources that render the simulated robot or only carry its truth."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ruanvision.campaign.plan import Plan, Step, build_hysteresis_plan
from ruanvision.configs import Configuration, check_mask
from ruanvision.errors import DriverDisconnected
from ruanvision.geometry.camera import Camera
from ruanvision.hardware.cameras import Frames
from ruanvision.sim.cameras import SimCameraSource


@dataclass
class FakeDriver:
    """Drives the simulated robot directly and logs every command; refuses unsafe masks."""

    robot: object
    clock: object
    n_segments: int = 2
    limits: None = None  # not a board: no handshake, no limits reported
    calls: list[tuple[str, int]] = field(default_factory=list)
    on_since: float | None = None
    longest_on_s: float = 0.0
    unplug_at: int | None = None  # the n-th set_springs finds the cable pulled
    duty: dict = field(default_factory=dict)  # spring name -> 0-1, as DUTY set it
    mask: int = 0

    def _duties(self):
        from ruanvision.configs import spring_names

        return [self.duty.get(sp, 1.0) for sp in spring_names(self.n_segments)]

    def set_duty(self, duty) -> None:
        self.calls.append(("duty", tuple(sorted(duty.items()))))
        self.duty.update(duty)
        self.robot.set_springs(self.mask, self.clock.now(), self._duties())

    def set_springs(self, config: Configuration) -> None:
        check_mask(config.mask, config.n_segments)
        if self.unplug_at is not None and sum(c[0] == "set" for c in self.calls) + 1 >= self.unplug_at:
            self.robot.set_springs(0, self.clock.now())  # the board's watchdog
            raise DriverDisconnected("/dev/ttyACM0: the port went away (cable pulled?)")
        self.calls.append(("set", config.mask))
        self.robot.set_springs(config.mask, self.clock.now(), self._duties())
        if config.mask & ~self.mask or not config.mask:
            self.on_since = self.clock.now() if config.mask else None
        self.mask = config.mask

    def all_off(self) -> None:
        self.calls.append(("off", 0))
        self.mask = 0
        self.robot.set_springs(0, self.clock.now())
        if self.on_since is not None:
            self.longest_on_s = max(self.longest_on_s, self.clock.now() - self.on_since)
        self.on_since = None

    def close(self) -> None:
        self.all_off()


@dataclass(frozen=True)
class _Marker:
    d: dict

    def to_dict(self):
        return self.d


@dataclass(frozen=True)
class FakeBand:
    marker: str
    corners_px: np.ndarray


class TruthTracker:
    """Reports the simulated truth of the frame last grabbed from ``source`` (plus noise)."""

    def __init__(self, source: RecordingSource, rig, noise_mm: float = 0.02, fail_names=(),
                 bias_mm=(0.0, 0.0, 0.0)):
        self.source = source
        self.rig = rig
        self.rng = np.random.default_rng(0)
        self.noise_mm = noise_mm
        self.fail_names = set(fail_names)
        self.bias_mm = np.asarray(bias_mm, dtype=float)  # a calibration that has drifted
        self.calls = 0
        self.raise_at: int | None = None
        self.exc: BaseException | None = None

    def track(self, images):
        self.calls += 1
        if self.raise_at is not None and self.calls == self.raise_at:
            raise self.exc
        truth = self.source.last.truth
        markers = []
        for m in truth["markers"]:
            if m["name"] in self.fail_names:
                markers.append({"name": m["name"], "found": False, "reason": "not seen by camera side"})
                continue
            p = np.asarray(m["position_mm"]) + self.bias_mm + self.rng.normal(0, self.noise_mm, 3)
            markers.append({**m, "found": True, "position_mm": p.tolist(), "reprojection_px": 0.2})
        # A band-sized box around each marker's projection, as the tracker would draw it.
        dets = {}
        for spec in self.rig.cameras:
            cam = Camera.from_spec(spec)
            boxes = []
            for m in truth["markers"]:
                u, v = cam.project(np.asarray(m["position_mm"]))[0]
                if np.isfinite(u):
                    boxes.append(FakeBand(m["name"], np.array([[u - 45, v - 9], [u + 45, v - 9],
                                                           [u + 45, v + 9], [u - 45, v + 9]])))
            dets[spec.name] = tuple(boxes)
        return FakeResult(markers, dets)


@dataclass(frozen=True)
class FakeResult:
    markers: list
    detections: dict

    def to_dict(self):
        return {"markers": self.markers}


class BlankCameraSource:
    """A camera source that does not render: black frames carrying the simulated truth.

    Frames are 8 x 8 pixels, or the rig's size with ``full_size`` (for a recording of
    a realistic size); the truth tracker reads only the truth.
    """

    def __init__(self, rig, robot, clock, full_size: bool = False):
        self.rig, self.robot, self.clock = rig, robot, clock
        self.names = rig.camera_names
        self.last: Frames | None = None
        self.grabs = 0
        self._images = {c.name: np.zeros((c.size_px[1], c.size_px[0], 3) if full_size else (8, 8, 3),
                                         np.uint8) for c in rig.cameras}

    def grab(self) -> Frames:
        t = self.clock.now()
        shape = self.robot.shape(t)
        self.grabs += 1
        self.last = Frames(dict(self._images), t, time.time(), truth=shape.truth(self.rig.marker_names))
        return self.last

    def close(self) -> None:
        pass


class RecordingSource:
    """A SimCameraSource that remembers its last frames (for the truth tracker)."""

    def __init__(self, rig, robot, clock):
        self.inner = SimCameraSource(rig, robot, clock)
        self.names = self.inner.names
        self.last: Frames | None = None
        self.grabs = 0

    def grab(self) -> Frames:
        self.last = self.inner.grab()
        self.grabs += 1
        return self.last

    def close(self) -> None:
        pass


def rig_with_sim(rig, **sim_changes):
    """The rig with some [sim] keys changed, in its text too, so that a campaign's
    journal records the rig that was really simulated."""
    import tomlkit

    from ruanvision.rig import parse_rig

    doc = tomlkit.parse(rig.text)
    sim = doc.setdefault("sim", tomlkit.table())
    def plain(v):
        return [plain(x) for x in v] if isinstance(v, (tuple, list)) else v

    for key, value in sim_changes.items():
        sim[key] = plain(value)
    return parse_rig(tomlkit.dumps(doc), rig.source)


def pure_pcc_rig(rig, **sim_changes):
    """The simulated rig without gravity, scatter or play, its springs bending straight toward
    themselves, every pair by one gain, each segment uniformly: the robot then obeys PCC exactly."""
    n = rig.robot.n_segments
    pcc = {"weight_n_per_mm": 0.0, "tip_load_n": 0.0, "scatter_strength": 0.0, "scatter_bend_deg": 0.0,
           "hysteresis_bend_deg": 0.0, "spring_direction_offset_deg": ((0.0,) * 3,) * n,
           "spring_pair_gain": ((1.0,) * 3,) * n, "bend_taper": (0.0,) * n}
    return rig_with_sim(rig, **{**pcc, **sim_changes})


def two_sides_plan(settings):
    """Rest, 1A at 50 % from rest (loading), then 1A at full power held into 50 % (unloading):
    the smallest plan that measures a point from two sides."""
    plan = build_hysteresis_plan(2, settings, levels_pct=(50, 100))
    i = next(i for i, st in enumerate(plan.steps) if st.holds)
    loading = next(st for st in plan.steps if st.point == "A/0@1A=50" and not st.holds)
    steps = [plan.steps[0], loading, plan.steps[i], plan.steps[i + 1]]
    return Plan(tuple(Step(k, st.config, 1, st.actions) for k, st in enumerate(steps)), plan.settings)
