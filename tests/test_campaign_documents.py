"""The campaign's documents and subscribers: the journal first, outputs that fail without losing
a step, outputs rebuilt from the journal, and a protocol that is a new plan, not a new runner."""

from __future__ import annotations

import logging

import pytest

from ruanvision.campaign import session
from ruanvision.campaign.documents import (
    CapturedFrame,
    Dispatcher,
    Event,
    FunctionSubscriber,
    Measurement,
    Stage,
    StepEnded,
    StepStarted,
)
from ruanvision.campaign.journal import read_journal
from ruanvision.campaign.outputs import MEASUREMENTS_NAME, MeasurementsTable, step_dir
from ruanvision.campaign.plan import Capture, Cool, Heat, Plan, Release, Step, build_plan
from ruanvision.clock import ManualClock
from ruanvision.configs import Configuration
from ruanvision.sim.robot import SimRobot
from tests.campaign_fakes import BlankCameraSource, FakeDriver, TruthTracker

CONFIGS = [Configuration.parse(c) for c in ("0/0", "A/0", "0/BC")]


def hardware(rig):
    clock = ManualClock()
    robot = SimRobot(rig)
    source = BlankCameraSource(rig, robot, clock)
    driver = FakeDriver(robot, clock)
    return session.Hardware(driver=driver, cameras=source, tracker=TruthTracker(source, rig), clock=clock,
                            description={"driver": "fake"}, close=driver.close), driver, clock


class Recorder:
    """A subscriber that keeps every document, and can be told to fail."""

    def __init__(self, fail_on: type | None = None):
        self.docs: list[object] = []
        self.fail_on = fail_on
        self.closed = False

    def __call__(self, doc):
        self.docs.append(doc)
        if self.fail_on is not None and isinstance(doc, self.fail_on):
            raise OSError("disk full")

    def close(self):
        self.closed = True


def test_documents_come_in_order_and_the_journal_has_each_step_first(tmp_path, sim_rig):
    hw, _, _ = hardware(sim_rig)
    camp = session.create(tmp_path / "c", sim_rig, build_plan(2, sim_rig.campaign, CONFIGS), {})
    seen = []

    def check(doc):
        # Whatever a subscriber sees of a step is on disk already.
        if isinstance(doc, (CapturedFrame, Measurement)):
            index = doc.index if isinstance(doc, CapturedFrame) else doc.record.index
            assert index in read_journal(camp.folder / "journal.jsonl").done
            assert (step_dir(camp.folder, index) / f"front-{0}.jpg").is_file()
        seen.append(doc)

    session.run(camp, hw, subscribers=[FunctionSubscriber(check)])
    kinds = [type(d).__name__ for d in seen]
    per_step = kinds[kinds.index("StepStarted"):kinds.index("StepEnded") + 1]
    assert per_step[0] == "StepStarted" and per_step[-3:] == ["Measurement", "Stage", "StepEnded"]
    assert per_step.count("CapturedFrame") == sim_rig.campaign.frames
    assert [d.name for d in seen if isinstance(d, Stage) and d.step.index == 1] == [
        "heat", "settle", "capture", "cool"]
    assert [d.kind for d in seen if isinstance(d, Event)] == ["start", "rest_check", "end"]
    assert [d.step.index for d in seen if isinstance(d, StepStarted)] == [0, 1, 2]


def test_a_failing_output_is_logged_and_loses_no_step(tmp_path, sim_rig, caplog):
    hw, _, _ = hardware(sim_rig)
    camp = session.create(tmp_path / "c", sim_rig, build_plan(2, sim_rig.campaign, CONFIGS), {})
    broken = Recorder(fail_on=Measurement)
    with caplog.at_level(logging.WARNING, logger="ruanvision.campaign"):
        result = session.run(camp, hw, subscribers=[broken])
    assert result.measured == [0, 1, 2]
    contents = read_journal(camp.folder / "journal.jsonl")
    assert sorted(contents.done) == [0, 1, 2] and contents.ended
    assert sum("Recorder failed on Measurement: OSError: disk full" in r.message for r in caplog.records) == 3
    assert broken.closed
    # the other outputs did not suffer from it
    assert len((camp.folder / MEASUREMENTS_NAME).read_text().splitlines()) == 1 + 3 * 3 * 2


def test_a_failing_journal_stops_the_campaign():
    class Full(Recorder):
        pass

    bus = Dispatcher(Full(fail_on=Event), [Recorder()])
    with pytest.raises(OSError, match="disk full"):
        bus(Event("start", "0 of 1 steps done"))
    assert bus.others[0].docs == []  # nobody saw what the journal did not keep


def test_outputs_rebuilt_from_the_journal_match_the_live_ones(tmp_path, sim_rig):
    hw, _, _ = hardware(sim_rig)
    camp = session.create(tmp_path / "c", sim_rig, build_plan(2, sim_rig.campaign, CONFIGS), {})
    session.run(camp, hw)
    live = (camp.folder / MEASUREMENTS_NAME).read_bytes()
    again = tmp_path / "again.csv"
    loaded, contents = session.load(camp.folder)
    session.replay(loaded, contents, Dispatcher(None, [MeasurementsTable(again)]))
    assert again.read_bytes() == live


def test_a_protocol_is_a_plan_of_actions(tmp_path, sim_rig):
    """No settling, two frames, a short cool: a new protocol, run by the same runner, timed exactly."""
    hw, driver, clock = hardware(sim_rig)
    a0 = Configuration.parse("A/0")
    steps = tuple(Step(i, a0, i + 1, (Heat(1.0), Capture(2, 0.5), Release(), Cool(2.0))) for i in range(2))
    plan = Plan(steps, sim_rig.campaign)
    camp = session.create(tmp_path / "c", sim_rig, plan, {})
    docs = Recorder()
    session.run(camp, hw, subscribers=[docs], check_rest=False)
    assert clock.now() == pytest.approx(plan.duration_s()) == pytest.approx(2 * (1.0 + 0.5 + 2.0))
    assert [c for c in driver.calls if c[0] == "set"] == [("set", a0.mask)] * 2
    steps_done = read_journal(camp.folder / "journal.jsonl").steps
    assert [len(s["frames"]) for s in steps_done] == [2, 2]
    assert [a["on_s"] for s in steps_done for a in s["attempts"]] == [1.5, 1.5]  # heat + capture
    assert [d.record.status for d in docs.docs if isinstance(d, StepEnded)] == ["ok", "ok"]
    # the journal keeps the actions of a plan that is not the standard one: a resume runs it again
    loaded, _ = session.load(camp.folder)
    assert loaded.plan.steps == plan.steps


def test_the_step_log_says_each_result_and_the_time_left(tmp_path, sim_rig):
    """The display without a terminal: a line per step with its configuration, result (the
    end effector, or why it failed) and ETA, from the documents of a real run."""
    import io

    from ruanvision.commands.campaign import StepLog

    hw, _, _ = hardware(sim_rig)
    hw.tracker.fail_names = {"seg1"}  # every frame: a failed step, measured again twice
    plan = build_plan(2, sim_rig.campaign, CONFIGS[:2])
    camp = session.create(tmp_path / "c", sim_rig, plan, {})
    out = io.StringIO()
    log = StepLog(sim_rig, plan, out)
    ends = Recorder()
    session.run(camp, hw, subscribers=[log, ends], check_rest=False)
    lines = [line.split("  ", 1)[1] for line in out.getvalue().splitlines()]
    assert lines[0] == "start: 0 of 2 steps done" and lines[-1].startswith("end: 2 of 2 steps done")
    steps = [line for line in lines if line.startswith("step ")]
    assert steps[0].startswith("step 1/2  0/0     failed (attempt 3): ") and "seg1" in steps[0]
    etas = [d.eta_s for d in ends.docs if isinstance(d, StepEnded)]
    assert etas[-1] == 0.0 and etas[0] > 0  # the time left after each step
    assert steps[-1].endswith("; ETA 0m00s")


def test_the_step_log_shows_a_measured_step(tmp_path, sim_rig):
    import io

    from ruanvision.commands.campaign import StepLog

    hw, _, _ = hardware(sim_rig)
    plan = build_plan(2, sim_rig.campaign, CONFIGS[1:2])
    camp = session.create(tmp_path / "c", sim_rig, plan, {})
    out = io.StringIO()
    session.run(camp, hw, subscribers=[StepLog(sim_rig, plan, out)], check_rest=False)
    step = next(line for line in out.getvalue().splitlines() if "step 1/1" in line)
    record = read_journal(tmp_path / "c" / "journal.jsonl").steps[0]
    x, y, z = record["summary"]["seg2"]["position_mm"]
    assert step.endswith(f"step 1/1  A/0     ok: seg2 at ({x:.1f}, {y:.1f}, {z:.1f}) mm, tilt "
                         f"{record['summary']['seg2']['tilt_deg']:.1f} deg; ETA 0m00s")
