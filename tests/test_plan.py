from __future__ import annotations

import dataclasses

import pytest

from ruanvision.campaign.plan import build_plan
from ruanvision.configs import Configuration
from ruanvision.errors import CampaignError
from ruanvision.settings import CampaignSettings

S = CampaignSettings()


def test_the_sweep_is_49_steps_in_listed_order_returning_to_rest():
    plan = build_plan(2, S)
    assert len(plan) == 49
    assert [st.config.code for st in plan.steps[:3]] == ["0/0", "0/A", "0/B"]
    assert plan.steps[0].cool_s == 0.0  # rest heats nothing
    assert all(st.cool_s == S.cool_s for st in plan.steps[1:])
    nominal = S.heat_min_s + (S.settle_frames - 1) * S.settle_interval_s + (S.frames - 1) * S.frame_interval_s
    assert plan.duration_s() == pytest.approx(48 * (nominal + S.cool_s) + nominal - S.heat_min_s)
    assert plan.duration_s(worst=True) > plan.duration_s()
    assert plan.max_on_time_s() == pytest.approx(S.settle_max_s + (S.frames - 1) * S.frame_interval_s)


def test_repeats_and_seeded_shuffles():
    configs = [Configuration.parse(c) for c in ("A/0", "B/0", "C/0", "0/A")]
    a = build_plan(2, S, configs, repeats=3, order="shuffled", seed=7)
    b = build_plan(2, S, configs, repeats=3, order="shuffled", seed=7)
    c = build_plan(2, S, configs, repeats=3, order="shuffled", seed=8)
    codes = lambda p: [st.config.code for st in p.steps]  # noqa: E731
    assert codes(a) == codes(b) and codes(a) != codes(c)
    assert len(a) == 12 and [st.repeat for st in a.steps] == [1] * 4 + [2] * 4 + [3] * 4
    for r in (1, 2, 3):  # each repeat measures every configuration once
        assert sorted(st.config.code for st in a.steps if st.repeat == r) == sorted(c.code for c in configs)


def test_limits_are_checked_before_anything_heats():
    plan = build_plan(2, dataclasses.replace(S, settle_max_s=20.0))
    with pytest.raises(CampaignError, match=r"driver cuts them at 15\.0 s"):
        plan.check_limits(15.0, 8.0)
    short = build_plan(2, dataclasses.replace(S, cool_s=2.0), [Configuration.parse("A/0"),
                                                                  Configuration.parse("AB/0")])
    with pytest.raises(CampaignError, match="reheats spring 1A"):
        short.check_limits(15.0, 8.0)
    build_plan(2, S).check_limits(15.0, 8.0)


def test_going_straight_on_still_waits_for_the_cool_down():
    plan = build_plan(2, S, return_to_rest=False)
    plan.check_limits(15.0, 8.0)
    assert plan.duration_s() < build_plan(2, S).duration_s()
    assert any(st.cool_s == 0.0 for st in plan.steps[1:-1])


def test_dry_run_describes_every_step():
    text = build_plan(2, S, [Configuration.parse("A/BC")]).describe()
    assert "A/BC" in text and "1 step(s)" in text and "springs on at most" in text


def test_bad_plans_are_refused():
    with pytest.raises(CampaignError, match="no configuration"):
        build_plan(2, S, [])
    with pytest.raises(CampaignError, match="not for a 2-segment robot"):
        build_plan(2, S, [Configuration.parse("A/0/0")])
    with pytest.raises(CampaignError, match="repeats"):
        build_plan(2, S, repeats=0)
