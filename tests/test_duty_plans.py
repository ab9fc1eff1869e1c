"""Duty and hysteresis plans: their steps and timing, and the runner holding springs through a path."""

from __future__ import annotations

import numpy as np
import pytest

from ruanvision.campaign import session
from ruanvision.campaign.journal import read_journal
from ruanvision.campaign.plan import (
    Heat,
    Plan,
    Step,
    build_duty_plan,
    build_hysteresis_plan,
    measurement_actions,
    parse_point,
    point_code,
)
from ruanvision.configs import Configuration
from ruanvision.errors import CampaignError
from tests.campaign_fakes import two_sides_plan
from tests.test_campaign_runner import make_hardware


def test_a_point_code_round_trips_and_leaves_full_power_out():
    c = Configuration.parse("0/AB")
    assert point_code(c, {"2A": 0.5, "2B": 1.0}) == "0/AB@2A=50"
    assert point_code(c, {"2A": 0.5, "2B": 0.25}) == "0/AB@2A=50+2B=25"
    assert parse_point("0/AB@2A=50+2B=25", 2) == (c, {"2A": 0.5, "2B": 0.25})
    assert parse_point("0/AB", 2) == (c, {"2A": 1.0, "2B": 1.0})
    with pytest.raises(CampaignError, match="1A=50"):
        parse_point("0/AB@1A=50", 2)


def test_the_duty_plan_sweeps_singles_and_pairs_over_the_levels(sim_rig):
    plan = build_duty_plan(2, sim_rig.campaign, levels_pct=(50, 100), pwm_mask=0x3F)
    points = [st.point for st in plan.steps]
    assert points[0] == "0/0"
    # 6 springs x 2 levels, then 6 pairs x 2 x 2 levels
    assert len(points) == 1 + 6 * 2 + 6 * 4 and len(set(points)) == len(points)
    assert "0/CA@2A=50+2C=50" in points and "0/CA@2C=50" in points and "0/CA" in points
    assert all(not st.holds for st in plan.steps)
    # a duty step is not the standard measurement: the journal keeps its actions
    d = plan.to_dict()[1]
    assert d["point"] == "A/0@1A=50" and d["actions"][0] == {"action": "heat", "min_s": 3.0,
                                                            "duty": {"1A": 0.5}}
    again = Step.from_dict(d, 2, sim_rig.campaign)
    assert again == plan.steps[1]


def test_springs_without_pwm_are_swept_on_off_only_and_the_plan_says_so(sim3_rig):
    plan = build_duty_plan(3, sim3_rig.campaign, levels_pct=(50, 100), pwm_mask=0x3F)
    third = [st.point for st in plan.steps if st.config.states[2] != "0"]
    assert third == ["0/0/A", "0/0/B", "0/0/C", "0/0/AB", "0/0/BC", "0/0/CA"]
    assert any("3A 3B 3C have no PWM pin" in n for n in plan.notes)
    assert "no PWM pin" in plan.describe()
    with pytest.raises(CampaignError, match="spring 1A at 50 % but its pin"):
        plan.check_pwm(0x3E)


def test_the_hysteresis_plan_measures_points_from_both_sides_within_the_on_time_limit(sim_rig):
    plan = build_hysteresis_plan(2, sim_rig.campaign, levels_pct=(50, 100), max_on_s=15.0)
    held = [st for st in plan.steps if st.holds]
    # unloading paths (6 springs) and 2 sequences of 3 steps per pair (6 pairs), 2 held each
    assert len(held) == 6 + 6 * 2 * 2
    i = next(i for i, st in enumerate(plan.steps) if st.holds)
    assert (plan.steps[i].point, plan.steps[i + 1].point) == ("A/0", "A/0@1A=50")
    # a spring held through two steps stays within the limit, with its margin
    assert plan.max_on_time_s() <= 14.0
    plan.check_limits(15.0, 8.0)
    assert "held" in plan.describe()
    with pytest.raises(CampaignError, match=r"cuts them at 12\.0 s"):
        plan.check_limits(12.0, 8.0)


def test_a_held_step_carries_its_on_time_into_the_next_for_the_limit_check(sim_rig):
    s = sim_rig.campaign
    a = Configuration.parse("A/0")
    measure = measurement_actions(s, 3.0, 8.0, 15.0)
    steps = (Step(0, a, 1, measure[:3]), Step(1, a, 1, (Heat.at(3.0, {"1A": 0.5}), *measure[1:])))
    plan = Plan(steps, s)
    assert plan.max_on_time_s() == pytest.approx(2 * (8.0 + 0.2))
    with pytest.raises(CampaignError, match="driver cuts"):
        plan.check_limits(15.0, 8.0)


def test_the_runner_holds_springs_through_a_path_and_sets_duties_before_switching(tmp_path, sim_rig):
    # rest, the spring at 50 % from rest (loading), then 100 % held into 50 % (unloading)
    plan = two_sides_plan(sim_rig.campaign)
    hw, driver, _tracker, _ = make_hardware(sim_rig)
    camp = session.create(tmp_path / "h", sim_rig, plan, hw.description)
    assert session.run(camp, hw).failed == []
    calls = driver.calls
    # DUTY before SET; the held step is not switched off before the next one takes it over
    k = calls.index(("duty", (("1A", 0.5),)))
    assert calls[k + 1] == ("set", 1)
    held_set = [j for j, c in enumerate(calls) if c == ("set", 1)][1]
    assert calls[held_set + 1] == ("duty", (("1A", 0.5),)) and calls[held_set + 2] == ("set", 1)
    assert calls[-1] == ("off", 0)
    assert driver.longest_on_s <= plan.max_on_time_s()
    steps = read_journal(tmp_path / "h" / "journal.jsonl").steps
    assert steps[1]["duty"] == {"1A": 0.5} and "duty" not in steps[2]
    tip = [np.asarray(s["truth"]["markers"][1]["position_mm"]) for s in steps]
    # The alloy: coming down from full power to 50 % the spring stays contracted (it relaxes
    # only below the martensite start), heated from rest to 50 % it barely contracts.
    assert np.linalg.norm(tip[3] - tip[2]) < 1.0
    assert np.linalg.norm(tip[3] - tip[1]) > 10.0

    from ruanvision import dataset

    data = dataset.build(read_journal(tmp_path / "h" / "journal.jsonl"))
    assert list(data.table["point"]) == ["0/0", "A/0@1A=50", "A/0"]
    assert data.table.loc[1, "duty_1A"] == 0.5 and data.table.loc[2, "duty_1A"] == 1.0
    row = data.hysteresis.iloc[0]
    assert (row["point"], row["from_a"], row["from_b"], row["kind"]) == ("A/0@1A=50", "rest", "A/0",
                                                                         "unloading")
    assert row["seg2_d_mm"] == pytest.approx(np.linalg.norm(tip[3] - tip[1]), abs=0.2)
    assert set(data.loops["branch"]) == {"loading", "unloading"}


def test_the_report_has_a_hysteresis_section_and_the_loops(tmp_path, sim_rig):
    plan = two_sides_plan(sim_rig.campaign)
    hw, *_ = make_hardware(sim_rig)
    session.run(session.create(tmp_path / "h", sim_rig, plan, hw.description), hw, check_rest=False)

    from ruanvision.commands.report import _hysteresis_of
    from ruanvision.report import make_report
    from ruanvision.workspaces import load_poses

    tables = _hysteresis_of(tmp_path / "h")
    assert tables is not None and len(tables[0]) == 1
    poses = load_poses(tmp_path / "h", sim_rig)
    assert poses.configs == ("0/0", "A/0")  # the point below full power is no workspace point
    report = make_report(poses, poses, tmp_path / "report", sim_rig, recording=False, hysteresis=tables)
    text = (tmp_path / "report" / "report.md").read_text()
    assert "## Hysteresis" in text and "| A/0@1A=50 | unloading | rest | A/0 |" in text
    assert (tmp_path / "report" / "hysteresis_loops.png").stat().st_size > 10_000
    assert tmp_path / "report" / "hysteresis.csv" in report.files


def test_campaign_plan_flags_and_their_mistakes(capsys):
    from ruanvision.cli import main

    assert main(["campaign", "--plan", "duty", "--duty-levels", "50,100", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "A/0@1A=50" in out and "0/CA@2A=50+2C=50" in out and "37 step(s)" in out
    assert main(["campaign", "--plan", "hysteresis", "--dry-run", "--rig", "ruan-3seg-sim"]) == 0
    out = capsys.readouterr().out
    assert "held" in out and "3A 3B 3C have no PWM pin" in out
    with pytest.raises(SystemExit) as exc:
        main(["campaign", "--duty-levels", "50"])
    assert exc.value.code == 2 and "--duty-levels needs --plan duty" in capsys.readouterr().err
    assert main(["campaign", "--plan", "duty", "--duty-levels", "50,x", "--dry-run"]) == 2
    assert "--duty-levels: '50,x'" in capsys.readouterr().err
    assert main(["campaign", "--plan", "duty", "--duty-levels", "150", "--dry-run"]) == 2
    assert "percentages 0-100, got 150" in capsys.readouterr().err
