"""The learned model (fit, JSON round trip, cross-validation, inverse) and reach --go, on a small
duty sweep of the simulated robot run on the manual clock."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ruanvision import dataset, model, reach
from ruanvision.campaign import session
from ruanvision.campaign.journal import read_journal
from ruanvision.campaign.plan import build_duty_plan
from ruanvision.cli import main
from ruanvision.configs import Configuration, spring_names
from tests.campaign_fakes import pure_pcc_rig
from tests.test_campaign_runner import make_hardware

CONFIGS = [Configuration.parse(c) for c in ("0/A", "0/B", "0/AB")]


@pytest.fixture(scope="module")
def duty_run(tmp_path_factory, sim_rig):
    """A duty sweep of segment 2's springs A and B (rest, each at 50 and 100 %, the pair at all
    four combinations: 9 points) on the robot without gravity, scatter or play."""
    rig = pure_pcc_rig(sim_rig)
    plan = build_duty_plan(2, rig.campaign, CONFIGS, levels_pct=(50, 100))
    folder = tmp_path_factory.mktemp("duty") / "run"
    hw, *_ = make_hardware(rig)
    session.run(session.create(folder, rig, plan, hw.description), hw, check_rest=False)
    data = dataset.build(read_journal(folder / "journal.jsonl"))
    return folder, model.training_data(data.rig, [(str(folder), data.table)])


def test_the_model_learns_the_alloys_response_and_reproduces_its_points(duty_run, tmp_path):
    _, data = duty_run
    assert len(data.points) == 9 and data.full_power.sum() == 4  # rest, A, B, AB
    m = model.fit(data)
    assert m.pwm == ("2A", "2B")
    # The alloy barely contracts at half power: the activation there is far below linear.
    for sp in ("2A", "2B"):
        a50 = float(m.curves[sp](0.5))
        assert 0.05 < a50 < 0.45, (sp, a50)
        assert float(m.curves[sp](1.0)) == 1.0
    assert float(m.curves["1A"](0.5)) == 0.5  # never below full power: linear
    ee = m.end_effector_mm(data.duty)
    assert np.max(np.linalg.norm(ee - data.positions_mm[:, 1], axis=1)) < 0.3
    # The file rebuilds the same predictor (JSON, no pickle).
    path = tmp_path / "m.json"
    m.save(path)
    again = model.LearnedModel.load(path)
    probe = np.array([[0, 0, 0, 0.7, 0.3, 0], [0, 0, 0, 0.6, 0, 0]])
    np.testing.assert_allclose(again.forward(probe).positions_mm, m.forward(probe).positions_mm, atol=1e-9)
    assert json.loads(path.read_text())["format"] == model.FORMAT


def test_cross_validation_holds_out_whole_points_and_beats_pcc_with_duty_as_activation(duty_run):
    _, data = duty_run
    cv = model.cross_validate(data, folds=3)
    assert sorted(cv["point"]) == sorted(data.points)  # each point held out exactly once
    s = model.cv_summary(cv)
    assert s["points"] == 9
    below = cv["point"].str.contains("@")
    # At partial duty the linear PCC baseline is far off; the learned activation is not.
    assert cv.loc[below, "learned_error_mm"].mean() < cv.loc[below, "pcc_error_mm"].mean()


def test_the_inverse_finds_duties_that_the_model_says_reach_a_measured_point(duty_run):
    _, data = duty_run
    m = model.fit(data)
    i = data.points.index("0/AB@2A=50")
    target = data.positions_mm[i, 1]
    ans = model.inverse(m, target)
    assert ans.distance_mm < 0.3
    assert ans.config.code in ("0/AB", "0/A", "0/B", "A/AB", "B/AB", "C/AB") or ans.distance_mm < 0.3
    far = model.inverse(m, target + np.array([200.0, 0.0, 0.0]))
    assert far.distance_mm > 100


class _TwoConfigModel:
    """A stand-in model: every configuration predicts the end effector 50 mm off the
    target, but for two. A/0 (spring 1A alone) comes within 0.80-0.83 mm at every duty
    and no nearer; 0/B (2B alone) moves 1000 mm per unit of duty and passes through the
    target at 0.55, so nearly all of its random samples are far."""

    def __init__(self, rig, target):
        self.rig, self.target = rig, np.asarray(target, float)
        self.pwm = spring_names(rig.robot.n_segments)

    @property
    def springs(self):
        return self.pwm

    def lowest_duty(self, spring):
        return 0.5

    def forward(self, duty):
        D = np.atleast_2d(duty)
        i1a, i2b = self.springs.index("1A"), self.springs.index("2B")
        only = lambda j: (D[:, j] > 0) & ((D > 0).sum(axis=1) == 1)  # noqa: E731
        off = np.full(len(D), 50.0)
        off = np.where(only(i1a), 0.8 + 0.4 * (D[:, i1a] - 0.75) ** 2, off)
        off = np.where(only(i2b), 1000.0 * (D[:, i2b] - 0.55), off)
        M = len(self.rig.markers)
        pos = np.repeat(self.target[None, None, :], M, axis=1).repeat(len(D), axis=0)
        pos[:, :, 0] += off[:, None]
        axes = np.zeros_like(pos)
        axes[..., 2] = 1.0
        return model.Forward(pos, axes, np.zeros((len(D), self.rig.robot.n_segments, 3)))


def test_the_inverse_refines_more_configurations_than_the_one_nearest_at_random(sim_rig):
    """The nearest random samples are all one configuration's; another one, sampled far
    from the target, refines onto it, and the search must find that one."""
    target = np.array([10.0, -5.0, 140.0])
    ans = model.inverse(_TwoConfigModel(sim_rig, target), target)
    assert ans.config.code == "0/B"
    assert ans.duty["2B"] == pytest.approx(0.55, abs=1e-3)
    assert ans.distance_mm < 0.01


def test_reach_go_closes_the_loop_and_records_every_iteration(duty_run, tmp_path):
    folder, data = duty_run
    m = model.fit(data)
    m = model.LearnedModel(m.rig, m.pcc, m.curves, m.gp, m.pwm,
                           model.provenance([str(folder)], data, None, 0))
    i = data.points.index("0/AB@2A=50+2B=50")
    target = data.positions_mm[i, 1] + np.array([0.4, -0.3, 0.0])
    hw, driver, *_ = make_hardware(m.rig)
    result = reach.go(m, hw, tmp_path / "r", target, tolerance_mm=0.5, max_iterations=5)
    assert result.reached, result.to_dict()
    assert result.miss_mm <= 0.5 and 1 <= len(result.iterations) <= 4
    assert driver.calls[-1] == ("off", 0)
    contents = read_journal(tmp_path / "r" / "journal.jsonl")
    assert len(contents.steps) == len(result.iterations)
    assert [e["kind"] for e in contents.events if e["kind"] == "reach"] == ["reach"] * len(result.iterations)
    assert contents.header["reach"]["tolerance_mm"] == 0.5 and contents.ended


def test_reach_go_says_a_target_outside_the_workspace_is_outside_and_drives_nothing(duty_run, tmp_path):
    folder, data = duty_run
    m = model.fit(data, gp=False)
    m = model.LearnedModel(m.rig, m.pcc, m.curves, m.gp, m.pwm,
                           model.provenance([str(folder)], data, None, 0))
    hw, driver, *_ = make_hardware(m.rig)
    result = reach.go(m, hw, tmp_path / "r", (60.0, 0.0, 120.0))
    assert not result.reached and result.inside_hull is False
    assert "outside the workspace" in result.stopped and result.iterations == []
    assert not [c for c in driver.calls if c[0] == "set" and c[1]]


def test_model_commands_fit_show_and_predict(duty_run, tmp_path, capsys):
    folder, _ = duty_run
    out = tmp_path / "m" / "model.json"
    assert main(["model", "fit", str(folder), "--out", str(out), "--folds", "3"]) == 0
    text = capsys.readouterr().out
    assert "learned model" in text and "fitted PCC" in text and "nearest point" in text
    assert (tmp_path / "m" / "model.cv.csv").exists() and (tmp_path / "m" / "model.data.csv").exists()
    assert main(["model", "show", str(out)]) == 0
    assert "activation against duty" in capsys.readouterr().out
    assert main(["model", "predict", str(out), "--point", "0/AB@2A=50", "--json"]) == 0
    pred = json.loads(capsys.readouterr().out)
    assert [mk["name"] for mk in pred["markers"]] == ["seg1", "seg2"]
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["model", "show", str(bad)]) == 2
    assert "not a ruanvision-model/1 file" in capsys.readouterr().err


def test_reach_go_on_the_command_line(duty_run, tmp_path, capsys):
    folder, _ = duty_run
    out = tmp_path / "model.json"
    assert main(["model", "fit", str(folder), "--out", str(out), "--folds", "0"]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["reach", "1", "2", "150", "--go"])
    assert exc.value.code == 2 and "--go needs --model" in capsys.readouterr().err
    # Outside the measured workspace: said so, nothing driven, springs off, exit 1.
    assert main(["reach", "60", "0", "120", "--go", "--model", str(out), "--out", str(tmp_path / "r")]) == 1
    said = capsys.readouterr().out
    assert "not reached: the target is outside the workspace" in said and "springs off" in said
    assert read_journal(tmp_path / "r" / "journal.jsonl").steps == []
