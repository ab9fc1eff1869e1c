from __future__ import annotations

import csv
import dataclasses
import json

import pytest

from ruanvision.campaign import session
from ruanvision.campaign.journal import read_journal
from ruanvision.campaign.plan import build_plan
from ruanvision.clock import ManualClock, SimClock
from ruanvision.configs import Configuration
from ruanvision.sim.robot import SimRobot
from tests.campaign_fakes import BlankCameraSource, FakeDriver, RecordingSource, TruthTracker

CONFIGS = [Configuration.parse(c) for c in ("0/0", "A/0", "0/BC", "CA/AB")]


def make_hardware(rig, **tracker_kw):
    """The fake driver on the simulated robot, black frames with its truth, a manual clock:
    a campaign takes no wall time waiting, and every time it records is exact."""
    clock = ManualClock()
    robot = SimRobot(rig)
    source = BlankCameraSource(rig, robot, clock, full_size=True)
    tracker = TruthTracker(source, rig, **tracker_kw)
    driver = FakeDriver(robot, clock)
    hw = session.Hardware(driver=driver, cameras=source, tracker=tracker, clock=clock,
                          description={"driver": "fake", "cameras": "sim"}, close=driver.close)
    return hw, driver, tracker, source


def test_a_small_campaign_measures_every_step_once(tmp_path, sim_rig):
    plan = build_plan(2, sim_rig.campaign, CONFIGS)
    hw, driver, _tracker, _ = make_hardware(sim_rig)
    camp = session.create(tmp_path / "c", sim_rig, plan, hw.description)
    result = session.run(camp, hw)
    assert result.measured == [0, 1, 2, 3] and result.failed == []
    contents = read_journal(tmp_path / "c" / "journal.jsonl")
    assert [s["config"] for s in contents.steps] == ["0/0", "A/0", "0/BC", "CA/AB"]
    assert contents.ended
    step = contents.steps[1]
    assert step["status"] == "ok" and len(step["frames"]) == 3
    # the median of the captured frames is near the truth (tracker noise is 0.02 mm)
    truth = {m["name"]: m["position_mm"] for m in step["truth"]["markers"]}
    for name, s in step["summary"].items():
        assert s["n"] == 3
        assert max(abs(a - b) for a, b in zip(s["position_mm"], truth[name], strict=True)) < 0.3
    assert step["attempts"][0]["settled"]
    assert step["arcs"][0]["phi_defined"]
    # springs: each step switched on once and off at least once; never left on
    assert driver.calls[-1] == ("off", 0)
    # On the manual clock the plan's bound holds exactly (the driver's own cut is at 15 s).
    assert driver.longest_on_s <= plan.max_on_time_s()
    with open(tmp_path / "c" / "measurements.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 3 * 2  # steps x frames x markers
    assert (tmp_path / "c" / "campaign.rrd").stat().st_size > 10_000
    assert (tmp_path / "c" / "frames" / "step-0003" / "side-2.jpg").exists()


def test_a_step_that_never_finds_its_rings_is_retried_then_recorded_as_failed(tmp_path, sim_rig):
    plan = build_plan(2, sim_rig.campaign, CONFIGS[:2])
    hw, driver, _tracker, _ = make_hardware(sim_rig, fail_names=("seg2",))
    camp = session.create(tmp_path / "c", sim_rig, plan, hw.description)
    result = session.run(camp, hw)
    assert result.failed == [0, 1]
    steps = read_journal(tmp_path / "c" / "journal.jsonl").steps
    assert steps[1]["status"] == "failed"
    assert len(steps[1]["attempts"]) == sim_rig.campaign.retries + 1
    assert "seg2 not found (not seen by camera side)" in steps[1]["reason"]
    sets = [c for c in driver.calls if c[0] == "set" and c[1]]
    assert len(sets) == sim_rig.campaign.retries + 1  # A/0 heated once per attempt


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), RuntimeError("camera exploded")])
def test_an_interrupted_campaign_keeps_its_steps_and_resumes_without_repeating(tmp_path, sim_rig, exc):
    plan = build_plan(2, sim_rig.campaign, CONFIGS)
    hw, driver, tracker, _source = make_hardware(sim_rig)
    # stop during the third step's frames
    tracker.raise_at, tracker.exc = 16, exc
    camp = session.create(tmp_path / "c", sim_rig, plan, hw.description)
    with pytest.raises(type(exc)):
        session.run(camp, hw)
    assert driver.calls[-1] == ("off", 0)  # springs off on the way out
    contents = read_journal(tmp_path / "c" / "journal.jsonl")
    done = sorted(contents.done)
    assert 0 < len(done) < 4
    assert contents.events[-1]["kind"] == "interrupted"
    camp2, contents2 = session.load(tmp_path / "c")
    hw2, driver2, _, _ = make_hardware(camp2.rig)
    session.run(camp2, hw2, resumed=contents2)
    final = read_journal(tmp_path / "c" / "journal.jsonl")
    assert sorted(s["index"] for s in final.steps) == [0, 1, 2, 3]
    # steps done before the interruption were not measured again
    assert next(c for c in driver2.calls if c[0] == "set")[1] == CONFIGS[len(done)].mask
    with open(tmp_path / "c" / "measurements.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 4 * 3 * 2


def test_a_partial_last_journal_line_is_cut_on_resume(tmp_path, sim_rig):
    plan = build_plan(2, sim_rig.campaign, CONFIGS[:2])
    hw, *_ = make_hardware(sim_rig)
    camp = session.create(tmp_path / "c", sim_rig, plan, hw.description)
    session.run(camp, hw)
    path = tmp_path / "c" / "journal.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    # drop the end and the last step, leave half a step record as a crash would
    step_lines = [i for i, ln in enumerate(lines) if b'"type":"step"' in ln]
    path.write_bytes(b"".join(lines[: step_lines[-1]]) + lines[step_lines[-1]][:100])
    contents = read_journal(path)
    assert contents.truncated_bytes == 100 and sorted(contents.done) == [0]
    camp2, contents2 = session.load(tmp_path / "c")
    hw2, *_ = make_hardware(camp2.rig)
    session.run(camp2, hw2, resumed=contents2)
    assert sorted(read_journal(path).done) == [0, 1]
    json.loads(path.read_bytes().splitlines()[-1])  # the file ends with a whole record


def test_the_campaign_runs_through_the_real_driver_on_a_pty(tmp_path, sim_rig):
    """The same serial client as on the lab's UNO, against the simulated board."""
    from ruanvision.devices import open_driver

    clock = SimClock(300.0)
    robot = SimRobot(sim_rig)
    source = RecordingSource(sim_rig, robot, clock)
    driver = open_driver(sim_rig.driver, 2, robot=robot, clock=clock)
    seen_masks = []
    original = robot.set_springs

    def spy(mask, t, duty=None):
        seen_masks.append(mask)
        original(mask, t, duty)

    robot.set_springs = spy
    hw = session.Hardware(driver=driver, cameras=source, tracker=TruthTracker(source, sim_rig),
                          clock=clock, description={"driver": "sim"}, close=driver.close)
    plan = build_plan(2, sim_rig.campaign, CONFIGS[1:3])
    plan.check_limits(driver.limits.max_on_s, driver.limits.cooldown_s)
    camp = session.create(tmp_path / "c", sim_rig, plan, hw.description)
    result = session.run(camp, hw)
    assert result.measured == [0, 1] and result.failed == []
    assert CONFIGS[1].mask in seen_masks and CONFIGS[2].mask in seen_masks
    assert robot.mask == 0  # closed: everything off


def test_the_campaign_starts_by_checking_the_rest_pose(tmp_path, sim_rig):
    plan = build_plan(2, sim_rig.campaign, CONFIGS[:1])
    hw, *_ = make_hardware(sim_rig)
    camp = session.create(tmp_path / "ok", sim_rig, plan, hw.description)
    warnings: list[str] = []
    session.run(camp, hw, warn=warnings.append)
    check = next(e for e in read_journal(tmp_path / "ok" / "journal.jsonl").events
                 if e["kind"] == "rest_check")
    assert check["check"]["status"] == "ok" and check["check"]["max_error_mm"] < 0.5
    assert warnings == []
    # the same rig seen through a calibration that moved 3 mm: warned, journalled, measured anyway
    hw, *_ = make_hardware(sim_rig, bias_mm=(3.0, 0.0, 0.0))
    camp = session.create(tmp_path / "drift", sim_rig, plan, hw.description)
    result = session.run(camp, hw, warn=warnings.append)
    assert result.measured == [0]
    assert len(warnings) == 1 and "drift" in warnings[0].lower()
    events = read_journal(tmp_path / "drift" / "journal.jsonl").events
    assert next(e for e in events if e["kind"] == "rest_check")["check"]["status"] == "drifted"


def test_a_pulled_cable_stops_the_campaign_with_its_steps_kept(tmp_path, sim_rig, capsys):
    from ruanvision.errors import DriverDisconnected

    plan = build_plan(2, sim_rig.campaign, CONFIGS)
    hw, driver, *_ = make_hardware(sim_rig)
    driver.unplug_at = 3
    camp = session.create(tmp_path / "c", sim_rig, plan, hw.description)
    with pytest.raises(DriverDisconnected):
        session.run(camp, hw)
    contents = read_journal(tmp_path / "c" / "journal.jsonl")
    assert sorted(contents.done) == [0, 1]
    assert "cable pulled" in contents.events[-1]["detail"]
    assert driver.robot.mask == 0
    camp2, contents2 = session.load(tmp_path / "c")
    hw2, *_ = make_hardware(camp2.rig)
    session.run(camp2, hw2, resumed=contents2)
    assert sorted(read_journal(tmp_path / "c" / "journal.jsonl").done) == [0, 1, 2, 3]


class RadiusTracker(TruthTracker):
    """The truth tracker, with the real tracker's radius holding: it reports a fitted
    radius (band 15.3, body 15.1 mm, 1-sigma 0.06) until radii are held, then the held
    ones."""

    def __init__(self, source, rig):
        super().__init__(source, rig)
        self.held: dict | None = None
        self.holds: list[dict] = []

    def hold_radii(self, radii):
        self.held = dict(radii)
        self.holds.append(dict(radii))

    def release_radii(self):
        self.held = None

    def track(self, images):
        result = super().track(images)
        markers = []
        for d in result.markers:
            band, body, sigma = (self.held or {}).get(d["name"], (15.3, 15.1, 0.06))
            markers.append(RadiusMarker({**d, "radius_mm": band, "radius_sigma_mm": sigma}, body))
        return dataclasses.replace(result, markers=markers)


class RadiusMarker(dict):
    """A marker of the fake's result: its track --json form, plus the attributes the
    runner reads off a real tracker's markers at rest."""

    def __init__(self, d, body_mm):
        super().__init__(d)
        self.found = bool(d.get("found"))
        self.radius_mm, self.body_radius_mm = d["radius_mm"], body_mm
        self.radius_sigma_mm = d["radius_sigma_mm"]


def test_the_rings_radii_are_measured_at_rest_and_held_across_a_resume(tmp_path, sim_rig):
    plan = build_plan(2, sim_rig.campaign, CONFIGS)
    hw, _, _, source = make_hardware(sim_rig)
    tracker = RadiusTracker(source, sim_rig)
    hw = session.Hardware(driver=hw.driver, cameras=source, tracker=tracker, clock=hw.clock,
                          description=hw.description, close=hw.close)
    folder = tmp_path / "c"
    camp = session.create(folder, sim_rig, plan, hw.description)
    tracker.raise_at, tracker.exc = 12, KeyboardInterrupt()  # stop mid-campaign
    with pytest.raises(KeyboardInterrupt):
        session.run(camp, hw)
    contents = read_journal(folder / "journal.jsonl")
    first = next(e for e in contents.events if e["kind"] == "rest_check")["check"]
    assert first["ring_radii_mm"] == {"seg1": [15.3, 15.1], "seg2": [15.3, 15.1]}
    # With the rest fit's sigma: every later pose's uncertainty counts that the held band
    # may be off by that much.
    assert first["ring_radius_sigma_mm"] == {"seg1": 0.06, "seg2": 0.06}
    assert first["ring_radii_from"] == "the rest pose"
    assert tracker.holds == [{"seg1": (15.3, 15.1, 0.06), "seg2": (15.3, 15.1, 0.06)}]
    assert session.held_radii(contents) == {"seg1": (15.3, 15.1, 0.06), "seg2": (15.3, 15.1, 0.06)}
    # Resumed without a rest check (--no-rest-check), it holds them all the same, and
    # its resume event says so.
    hw_n, _, _, source_n = make_hardware(sim_rig)
    tracker_n = RadiusTracker(source_n, sim_rig)
    tracker_n.raise_at, tracker_n.exc = 4, KeyboardInterrupt()
    hw_n = session.Hardware(driver=hw_n.driver, cameras=source_n, tracker=tracker_n, clock=hw_n.clock,
                            description=hw_n.description, close=hw_n.close)
    camp_n, resumed_n = session.load(folder)
    with pytest.raises(KeyboardInterrupt):
        session.run(camp_n, hw_n, resumed=resumed_n, check_rest=False)
    assert tracker_n.holds == [{"seg1": (15.3, 15.1, 0.06), "seg2": (15.3, 15.1, 0.06)}]
    events = read_journal(folder / "journal.jsonl").events
    assert not [e for e in events if e["kind"] == "rest_check"][1:]  # no second check
    resume = [e for e in events if e["kind"] == "resume"][-1]
    assert resume["held_radii_mm"] == {"seg1": [15.3, 15.1, 0.06], "seg2": [15.3, 15.1, 0.06]}
    # The resumed run holds what the first one measured, before it tracks anything.
    tracker.raise_at, tracker.held = None, None
    tracker.holds.clear()
    hw2, _, _, source2 = make_hardware(sim_rig)
    tracker2 = RadiusTracker(source2, sim_rig)
    hw2 = session.Hardware(driver=hw2.driver, cameras=source2, tracker=tracker2, clock=hw2.clock,
                           description=hw2.description, close=hw2.close)
    camp2, resumed = session.load(folder)
    session.run(camp2, hw2, resumed=resumed)
    later = [e["check"] for e in read_journal(folder / "journal.jsonl").events if e["kind"] == "rest_check"]
    assert later[-1]["ring_radii_from"] == "an earlier run's rest pose"
    assert tracker2.holds[0] == {"seg1": (15.3, 15.1, 0.06), "seg2": (15.3, 15.1, 0.06)}
    # A journal from before the sigmas were kept holds its radii as exact.
    assert session.held_radii(type(contents)({}, [], [{"kind": "rest_check", "check": {
        "ring_radii_mm": {"seg1": [15.3, 15.1]}}}])) == {"seg1": (15.3, 15.1)}
    # A journal whose radii are not numbers holds nothing (the radii are fitted again).
    assert session.held_radii(type(contents)({}, [], [{"kind": "rest_check", "check": {
        "ring_radii_mm": {"seg1": ["a", 1]}}}])) is None
