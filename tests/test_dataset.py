from __future__ import annotations

import copy
import json
import math

import numpy as np
import pandas as pd
import pytest

from ruanvision import dataset as ds
from ruanvision.campaign import session
from ruanvision.campaign.journal import read_journal
from ruanvision.campaign.plan import build_plan
from ruanvision.cli import main
from ruanvision.clock import ManualClock
from ruanvision.configs import Configuration
from ruanvision.sim.robot import SimRobot
from tests.campaign_fakes import BlankCameraSource, FakeDriver, TruthTracker, pure_pcc_rig, two_sides_plan

CODES = ("0/0", "A/0", "B/0", "0/AB", "A/BC", "CA/C")


def run_campaign(folder, rig, codes=CODES, repeats=2, fail_names=()):
    clock = ManualClock()
    robot = SimRobot(rig)
    source = BlankCameraSource(rig, robot, clock)
    hw = session.Hardware(driver=FakeDriver(robot, clock), cameras=source,
                          tracker=TruthTracker(source, rig, fail_names=fail_names), clock=clock,
                          description={}, close=lambda: None)
    plan = build_plan(2, rig.campaign, [Configuration.parse(c) for c in codes], repeats=repeats)
    camp = session.create(folder, rig, plan, {})
    session.run(camp, hw)
    return read_journal(folder / "journal.jsonl"), robot


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, sim_rig):
    rig = pure_pcc_rig(sim_rig)
    folder = tmp_path_factory.mktemp("campaign")
    contents, _robot = run_campaign(folder, rig)
    return folder, contents, rig


def test_one_row_per_configuration_with_spring_columns(campaign):
    _folder, contents, _ = campaign
    data = ds.build(contents)
    t = data.table
    assert list(t["config"]) == list(CODES)
    assert (t["status"] == "ok").all() and (t["steps"] == 2).all()
    row = t.set_index("config").loc["A/BC"]
    assert [row[s] for s in ("1A", "1B", "1C", "2A", "2B", "2C")] == [1, 0, 0, 0, 1, 1]
    assert (t["seg1_n"] == 6).all()  # 3 frames x 2 repeats
    rest = t.set_index("config").loc["0/0"]
    assert rest["seg2_dx_mm"] == 0.0 and rest["seg2_z_mm"] == pytest.approx(155.0, abs=0.3)
    assert (t["seg1_spread_mm"] < 0.2).all()  # tracker noise is 0.02 mm


def test_arc_parameters_match_the_simulated_robot_where_pcc_holds(campaign, sim_rig):
    _, contents, rig = campaign
    t = ds.build(contents).table.set_index("config")
    robot = SimRobot(rig)
    for code in CODES:
        truth = robot.settled_shape(code).base_arcs(2)
        for k in (1, 2):
            kappa, phi, s = truth[k - 1]
            row = t.loc[code]
            assert row[f"s{k}_kappa_per_mm"] == pytest.approx(kappa, abs=2e-4)
            assert row[f"s{k}_s_mm"] == pytest.approx(s, abs=0.5)
            if row[f"s{k}_phi_defined"]:
                d = (row[f"s{k}_phi_deg"] - math.degrees(phi) + 180) % 360 - 180
                assert abs(d) < 2.0
                assert row[f"s{k}_sin_phi"] == pytest.approx(math.sin(math.radians(row[f"s{k}_phi_deg"])))
            else:
                assert kappa * s < math.radians(1.5)  # only near-straight segments are undefined
                assert np.isnan(row[f"s{k}_phi_deg"]) and np.isnan(row[f"s{k}_cos_phi"])
    assert t.loc["0/0", "s1_phi_defined"] == 0


def test_reach_finds_the_configuration_measured_at_a_matrix_target(campaign, capsys):
    folder, contents, _ = campaign
    data = ds.build(contents)
    ds.write(data, folder)
    m = ds.load_matrix(folder / "matrix.csv")
    for _, row in m.iterrows():
        answer = ds.reach(m, (row.ee_x_mm, row.ee_y_mm, row.ee_z_mm))
        assert answer.best.config == row.config and answer.best.distance_mm < 1e-6
    row = m.set_index("config").loc["A/BC"]
    code = main(["reach", "--matrix", str(folder), str(row.ee_x_mm), str(row.ee_y_mm),
                 str(row.ee_z_mm), "--tilt", str(row.ee_tilt_deg), "--direction",
                 str(row.ee_direction_deg), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["best"]["config"] == "A/BC" and out["best"]["angle_deg"] < 1e-3
    assert out["best"]["springs"] == ["1A", "2B", "2C"] and len(out["next"]) == 3


def test_reach_warns_outside_the_workspace(campaign, capsys):
    folder, contents, _ = campaign
    ds.write(ds.build(contents), folder)
    assert main(["reach", "--matrix", str(folder / "matrix.csv"), "0", "0", "400"]) == 0
    out = capsys.readouterr().out
    assert "outside the measured workspace" in out
    m = ds.load_matrix(folder)
    inside = m[["ee_x_mm", "ee_y_mm", "ee_z_mm"]].mean().to_numpy()
    assert ds.reach(m, inside).inside_hull is True


def test_a_resumed_journal_gives_the_same_dataset(campaign):
    _, contents, _ = campaign
    shuffled = copy.deepcopy(contents)
    shuffled.steps = list(reversed(shuffled.steps))  # order of records and events do not matter
    shuffled.events.insert(1, {"type": "event", "kind": "interrupted"})
    a, b = ds.build(contents).table, ds.build(shuffled).table
    pd.testing.assert_frame_equal(a, b)


def test_failed_steps_are_listed_not_dropped(tmp_path, sim_rig):
    contents, _ = run_campaign(tmp_path / "f", sim_rig, codes=("0/0", "A/0"), repeats=1,
                               fail_names=("seg2",))
    data = ds.build(contents)
    assert list(data.table["status"]) == ["failed", "failed"]
    assert len(data.failed) == 2 and "seg2 not found" in data.failed["reason"].iloc[0]
    assert np.isnan(data.matrix["ee_x_mm"]).all()


def test_dataset_command_writes_every_format(campaign, tmp_path, capsys):
    folder, _, _ = campaign
    code = main(["dataset", str(folder), "--format", "csv,parquet,xlsx", "--out", str(tmp_path),
                 "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["configurations"] == len(CODES)
    names = {p.split("/")[-1] for p in out["files"]}
    assert {"dataset.csv", "matrix.csv", "failed.csv", "dataset.parquet", "dataset.xlsx"} <= names
    back = pd.read_excel(tmp_path / "dataset.xlsx", sheet_name="matrix")
    assert list(back["config"]) == list(CODES)


@pytest.mark.parametrize(("argv", "fragment"), [
    (["dataset", "{tmp}/nope"], "no such campaign folder"),
    (["dataset", "{tmp}"], "no journal here"),
    (["reach", "--matrix", "{tmp}/nope.csv", "1", "2", "3"], "no such matrix file"),
    (["reach", "--matrix", "{tmp}/bad.csv", "1", "2", "3"], "column 'springs' is missing"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, fragment):
    (tmp_path / "bad.csv").write_text("config,ee_x_mm\nA/0,1\n")
    code = main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and err.count("\n") == 1


# -- the dataset explains itself ---------------------------------------------------

@pytest.fixture(scope="module")
def partly_failed(tmp_path_factory, sim_rig):
    """A dataset with failed steps (failed.csv has rows), rest left out (no displacements)."""
    contents, _ = run_campaign(tmp_path_factory.mktemp("partly"), sim_rig, codes=("A/0", "0/B"),
                               repeats=1, fail_names=("seg2",))
    return ds.build(contents)


@pytest.fixture(scope="module")
def from_two_sides(tmp_path_factory, sim_rig):
    """A dataset with a point measured from two sides (rest, 1A at 50 % from rest, 1A at full power
    held into 50 %): duties, hysteresis.csv and hysteresis_loops.csv."""
    from tests.test_campaign_runner import make_hardware

    plan = two_sides_plan(sim_rig.campaign)
    hw, *_ = make_hardware(sim_rig)
    folder = tmp_path_factory.mktemp("sides") / "h"
    session.run(session.create(folder, sim_rig, plan, hw.description), hw)
    data = ds.build(read_journal(folder / "journal.jsonl"))
    assert not data.hysteresis.empty and not data.loops.empty
    return data


def test_every_column_the_dataset_writes_is_described(campaign, partly_failed, from_two_sides):
    """A new column in any file the dataset writes needs its entry in ds.COLUMNS."""
    used: dict[str, set[str]] = {file: set() for file in ds.COLUMNS}
    for data in (ds.build(campaign[1]), partly_failed, from_two_sides):
        for file, table in ds.dataset_files(data).items():
            described, missing = ds.describe_columns(file, list(table.columns), data.rig)
            assert missing == [], f"{file}: columns without a description in ds.COLUMNS: {missing}"
            assert [d.name for d in described] == list(table.columns)
            used[file] |= {d.kind for d in described}
    for file, kinds in ds.COLUMNS.items():  # and no description outlives its column
        assert {k.pattern for k in kinds} == used[file], file


def test_the_column_check_sees_an_undescribed_column(campaign):
    data = ds.build(campaign[1])
    cols = [*data.table.columns, "seg1_bias_x_mm", "seg3_x_mm"]  # a new kind; an unknown marker
    _, missing = ds.describe_columns(ds.DATASET_NAME, cols, data.rig)
    assert missing == ["seg1_bias_x_mm", "seg3_x_mm"]
    extra = data.table.assign(seg1_bias_x_mm=0.1)
    rows = ds.describe(ds.Dataset(data.rig, extra, data.matrix, data.failed, data.end_effector))
    assert [(d.name, d.meaning) for d in rows if not d.kind] == [("seg1_bias_x_mm", "(no description)")]


def test_columns_md_is_written_beside_the_dataset_with_units(campaign, tmp_path):
    data = ds.build(campaign[1])
    files = ds.write(data, tmp_path)
    assert tmp_path / "COLUMNS.md" in files
    text = (tmp_path / "COLUMNS.md").read_text()
    sections = {}
    for part in text.split("\n## ")[1:]:
        lines = part.splitlines()
        sections[lines[0].split(":")[0]] = {
            line.split("|")[1].strip(" `"): (line.split("|")[2].strip(), line.split("|")[3].strip())
            for line in lines if line.startswith("| `")}
    for name in ("dataset.csv", "matrix.csv", "failed.csv"):
        assert list(sections[name]) == list(pd.read_csv(tmp_path / name, nrows=0).columns)
    rows = sections["dataset.csv"]
    assert rows["seg2_dz_mm"][0] == "mm" and "rest configuration" in rows["seg2_dz_mm"][1]
    assert rows["s1_kappa_per_mm"][0] == "1/mm" and rows["seg1_tilt_deg"][0] == "deg"
    assert rows["2C"] == ("0/1", "1 when spring 2C (segment, spring letter) is heated in this configuration")
    assert "marker seg2, the most distal" in sections["matrix.csv"]["ee_x_mm"][1]
    assert "world frame" in text


def test_dataset_describe_command(campaign, capsys):
    folder = campaign[0]
    assert main(["dataset", "--describe"]) == 0
    out = capsys.readouterr().out
    for kinds in ds.COLUMNS.values():
        assert all(k.pattern in out for k in kinds)
    assert main(["dataset", str(folder), "--describe", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    data = ds.build(campaign[1])
    assert [d["column"] for d in listed if d["file"] == "dataset.csv"] == list(data.table.columns)
    assert {d["unit"] for d in listed if d["column"].endswith("_deg")} == {"deg"}
    before = sorted(p.name for p in folder.iterdir())
    assert main(["dataset", str(folder), "--describe"]) == 0
    assert "| `seg1_x_mm` | mm |" in capsys.readouterr().out
    assert sorted(p.name for p in folder.iterdir()) == before
    with pytest.raises(SystemExit) as exit_:
        main(["dataset", str(folder), "--describe", "--out", str(folder)])
    assert exit_.value.code == 2 and "--describe writes nothing" in capsys.readouterr().err
