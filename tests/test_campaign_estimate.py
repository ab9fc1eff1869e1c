"""The dry run's estimate: the frames and the waiting it counts are what the runner does."""

from __future__ import annotations

import json

import pytest

from ruanvision.campaign import session
from ruanvision.campaign.estimate import FrameCosts, estimate
from ruanvision.campaign.plan import build_plan, format_duration
from ruanvision.cli import main
from ruanvision.clock import ManualClock
from ruanvision.configs import Configuration
from ruanvision.sim.robot import SimRobot
from tests.campaign_fakes import BlankCameraSource, FakeDriver, TruthTracker

CODES = ("0/0", "A/0", "0/BC", "CA/B")


@pytest.mark.parametrize("rest_check", [True, False])
def test_the_estimate_counts_the_frames_and_the_waiting_of_a_run(tmp_path, sim_rig, rest_check):
    clock = ManualClock()
    robot = SimRobot(sim_rig)
    source = BlankCameraSource(sim_rig, robot, clock)
    tracker = TruthTracker(source, sim_rig)
    hw = session.Hardware(driver=FakeDriver(robot, clock), cameras=source, tracker=tracker, clock=clock,
                          description={}, close=lambda: None)
    plan = build_plan(2, sim_rig.campaign, [Configuration.parse(c) for c in CODES], repeats=2)
    camp = session.create(tmp_path / "c", sim_rig, plan, {})
    session.run(camp, hw, check_rest=rest_check)
    est = estimate(plan, FrameCosts(0.25, 0.05, 0.02), speed=100.0, rest_check=rest_check)
    assert est.frames == source.grabs == tracker.calls  # every step settled at its first chance
    assert est.kept == len(CODES) * 2 * sim_rig.campaign.frames
    assert est.waiting_s * 100.0 == pytest.approx(clock.slept_s, abs=1e-6)
    assert est.total_s == pytest.approx(est.waiting_s + est.frames * 0.30 + est.kept * 0.02)


def test_a_resumed_run_is_estimated_from_where_it_goes_on(sim_rig):
    plan = build_plan(2, sim_rig.campaign, [Configuration.parse(c) for c in CODES])
    whole = estimate(plan, FrameCosts(None, 0.05, 0.02), speed=1.0)
    rest = estimate(plan, FrameCosts(None, 0.05, 0.02), speed=1.0, start=2)
    per_step = sim_rig.campaign.settle_frames + sim_rig.campaign.frames
    assert whole.frames - rest.frames == 2 * per_step
    assert rest.waiting_s == pytest.approx(plan.duration_s(start=2))
    assert rest.computing_s == pytest.approx(rest.frames * 0.05 + rest.kept * 0.02)  # no rendering


def test_the_dry_run_adds_up_what_it_measured(capsys):
    assert main(["campaign", "--dry-run", "--configs", "A/0,0/B", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    e = out["estimate"]
    s = 3  # the rig's frames: the rest check's, and each step's after 3 settling frames
    assert out["steps"] == 2 and e["frames"] == s + 2 * (3 + s) and e["kept_frames"] == 2 * s
    assert e["waiting_s"] == pytest.approx(out["robot_time_s"] / 100.0, abs=0.01)
    total = e["waiting_s"] + e["frames"] * (e["render_s"] + e["track_s"]) + e["kept_frames"] * e["encode_s"]
    assert e["total_s"] == pytest.approx(total, abs=0.02)
    assert 0 < e["render_s"] < 30 and 0 < e["track_s"] < 30 and 0 < e["encode_s"] < 30
    # real cameras: nothing rendered, the robot's own time waited (measured on stand-in frames)
    assert main(["campaign", "--dry-run", "--configs", "A/0,0/B", "--port", "/dev/ttyNOPE"]) == 0
    text = capsys.readouterr().out
    assert "estimated run: about " in text and f"for {e['frames']} frames tracked at " in text
    assert f"{format_duration(out['robot_time_s'])} waiting (the robot time)" in text
    assert "add the cameras' own capture time" in text
