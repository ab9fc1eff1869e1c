"""``ruanvision driver`` on the simulated device, and its one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ruanvision.cli import main


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_ping_and_status_on_the_simulated_device(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "driver", "--json", "ping")
    assert code == 0
    data = json.loads(out)
    assert data["port"] == "sim" and data["limits"]["watchdog_s"] == 1.0
    code, out, _ = run(capsys, "driver", "status", "--port", "sim")
    assert code == 0 and "sim: 0/0" in out and "2C" in out


def test_set_holds_then_switches_off(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "driver", "set", "A/BC", "--hold", "0.3", "--json")
    assert code == 0
    data = json.loads(out)
    assert data["before_off"]["springs_on"] == ["1A", "2B", "2C"]
    assert 0.25 < data["before_off"]["springs"]["1A"]["on_time_s"] < 1.0


def test_off_and_ports(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(capsys, "driver", "off")[1] == "sim: all off\n"
    code, out, _ = run(capsys, "driver", "ports", "--json", "--all")
    assert code == 0 and isinstance(json.loads(out)["ports"], list)


@pytest.mark.parametrize(("argv", "needle"), [
    (["driver", "--port", "/dev/nonexistent", "ping"], "'/dev/nonexistent'"),
    (["driver", "set", "ABC/0"], "all three springs"),
    (["driver", "set", "A/B/C"], "the robot has 2 segment(s)"),
    (["driver", "set", "A/X"], "'X' is not a segment state"),
    (["driver", "set", "A/0", "--hold", "99"], "on-time limit"),
    (["driver", "set", "A/0", "--hold", "-1"], "--hold"),
])
def test_user_mistakes_are_one_line(capsys: pytest.CaptureFixture[str], argv: list[str],
                                    needle: str) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("ruanvision: error: ") and needle in err


def test_rig_driver_port_is_the_default(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from ruanvision.rig import default_rig_path

    text = default_rig_path().read_text().replace('port = "sim"', 'port = "/dev/ruan-missing"')
    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    code, _, err = run(capsys, "driver", "--rig", str(rig), "ping")
    assert code == 2 and "/dev/ruan-missing" in err
    assert run(capsys, "driver", "--rig", str(rig), "--port", "sim", "ping")[0] == 0
