"""The optional keys of the rig's [driver] table."""

from __future__ import annotations

import pytest

from ruanvision.errors import RigFileError
from ruanvision.rig import default_rig_path, parse_rig
from ruanvision.settings import DriverSettings


def rig_text(extra: str) -> str:
    return default_rig_path().read_text().replace("baudrate = 115200", "baudrate = 115200\n" + extra)


def test_defaults_without_the_optional_keys() -> None:
    spec = parse_rig(rig_text("")).driver
    assert spec.port == "sim" and spec.baudrate == 115200 and spec.settings == DriverSettings()


def test_optional_keys_are_read() -> None:
    spec = parse_rig(rig_text("timeout_s = 0.2\nretries = 5\nheartbeat_s = 0.1\nduty = [1.0, 0.5]")).driver
    assert (spec.settings.timeout_s, spec.settings.retries, spec.settings.heartbeat_s) == (0.2, 5, 0.1)
    assert spec.settings.duty == (1.0, 0.5)


@pytest.mark.parametrize(("extra", "message"), [
    ("foo = 1", "rig.toml: driver.foo: unknown key"),
    ("timeout_s = 0", "rig.toml: driver.timeout_s: must be positive"),
    ("duty = [1.5]", "rig.toml: driver.duty: must be at most 1"),
    ("retries = 1.5", "rig.toml: driver.retries: expected an integer"),
])
def test_bad_keys_name_the_key(extra: str, message: str) -> None:
    with pytest.raises(RigFileError, match=message.replace(".", r"\.")):
        parse_rig(rig_text(extra), "rig.toml")
