"""The CLI of the foundation: sim render, sim workspace, rig check/keys, errors, help."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import cv2
import pytest

from ruanvision.cli import build_parser, main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_sim_render_writes_one_png_per_camera_and_the_truth(tmp_path, capsys, sim_rig):
    code, _out, err = run(capsys, "sim", "render", "--config", "A/BC", "--out", str(tmp_path))
    assert code == 0, err
    for cam in sim_rig.cameras:
        img = cv2.imread(str(tmp_path / f"{cam.name}.png"))
        assert img.shape == (cam.size_px[1], cam.size_px[0], 3)
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["config"] == "A/BC"
    assert [m["name"] for m in truth["markers"]] == ["seg1", "seg2"]
    for m in truth["markers"]:
        assert set(m) == {"name", "position_mm", "axis", "tilt_deg", "direction_deg"}
        assert len(m["position_mm"]) == 3 and len(m["axis"]) == 3
    # bent toward spring 1A (+x): the first ring moved toward +x and tilted
    assert truth["markers"][0]["position_mm"][0] > 3.0
    assert truth["markers"][0]["tilt_deg"] > 5.0


@pytest.mark.parametrize(("argv", "fragment"), [
    (["sim", "render", "--config", "ABC/0", "--out", "{tmp}"], "all three springs"),
    (["sim", "render", "--config", "A", "--out", "{tmp}"], "has 1 segment"),
    (["sim", "render", "--rig", "{tmp}/missing.toml", "--out", "{tmp}"], "missing.toml: no such rig file"),
    (["sim", "workspace", "--rig", "{tmp}/missing.toml"], "no such rig file"),
    (["rig", "check", "--rig", "{tmp}/bad.toml"], "bad.toml: not valid TOML"),
    (["sim", "render", "--noise", "-1", "--out", "{tmp}"], "--noise must not be negative"),
])
def test_user_mistakes_get_one_line_and_exit_2(tmp_path, capsys, argv, fragment):
    (tmp_path / "bad.toml").write_text("name = ")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    code, _out, err = run(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("ruanvision: error: ")
    assert fragment in err


def test_sim_workspace_json_compares_with_the_paper(capsys):
    code, out, _ = run(capsys, "sim", "workspace", "--json")
    assert code == 0
    data = json.loads(out)
    assert set(data["points"]) == {"seg1", "seg2", "end1", "tip"}
    assert data["points"]["tip"]["rest_z_mm"] == pytest.approx(160.0, abs=1.0)
    assert data["paper"]["tip_x_max_mm"] > 30.0


def test_rig_check_and_keys(capsys):
    code, out, _ = run(capsys, "rig", "check", "--rig", "ruan-3seg-sim", "--json")
    assert code == 0 and json.loads(out)["segments"] == 3
    code, out, _ = run(capsys, "rig", "keys")
    assert code == 0 and "sim.heat_tau_s = 1.6" in out and "sim.render.noise_std" in out


def test_every_command_has_help(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        text = p.format_help()
        assert name in text


def test_the_console_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "ruanvision", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and "sim" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "ruanvision", "sim", "render", "--config", "Q/0",
                           "--out", "/tmp"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def _parsers(parser, path=()):
    """(command words, parser) of the command and of every subcommand under it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def test_every_subcommand_explains_itself_without_citing_the_spec():
    found = list(_parsers(build_parser()))
    assert len(found) > 25
    for path, parser in found:
        command = " ".join(("ruanvision", *path))
        assert parser.description and len(parser.description) > 30, f"{command}: no description"
        text = parser.format_help()  # description, every option's help and default, epilog
        assert "§" not in text, f"{command} --help cites a section of a document users lack"
        assert "(default: (" not in text, f"{command} --help shows a default as a Python tuple"


def _usage_error(capsys, *argv):
    """A usage mistake: argparse exits with status 2 and one line on stderr."""
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    out, err = capsys.readouterr()
    assert exc.value.code == 2 and out == "" and err.count("\n") == 1
    return err


def test_a_misspelt_command_gets_a_suggestion(capsys):
    assert "'campain'; did you mean 'campaign'?" in _usage_error(capsys, "campain")
    assert "did you mean 'ping'?" in _usage_error(capsys, "driver", "pong")
    err = _usage_error(capsys, "xyzzy")  # nothing close: just the choices
    assert "did you mean" not in err and "choose from campaign, dataset" in err


def test_an_unknown_rig_name_lists_the_shipped_rigs(capsys):
    err = _usage_error(capsys, "rig", "check", "--rig", "ruan-simm")
    assert "'ruan-simm' is neither a rig file here nor a shipped rig" in err
    assert "did you mean 'ruan-sim'?" in err and "(shipped: ruan-3seg-sim, ruan-sim, ruan-sim-3cam)" in err
    # a path is left to the loader, which names the file
    code, _out, err = run(capsys, "rig", "check", "--rig", "nowhere/ruan-simm.toml")
    assert code == 2 and "nowhere/ruan-simm.toml: no such rig file" in err


@pytest.mark.parametrize("flag", ["--repeats", "--frames"])
def test_a_count_below_one_names_its_flag(capsys, flag):
    code, _out, err = run(capsys, "campaign", flag, "0", "--dry-run")
    assert code == 2 and f"{flag} must be at least 1, got 0" in err


def test_the_screenshot_size_default_reads_as_typed(capsys):
    with pytest.raises(SystemExit):
        main(["review", "--help"])
    assert "(default: 1600x900)" in capsys.readouterr().out
