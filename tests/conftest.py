"""Shared fixtures: the shipped rigs, a temporary rig writer."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from ruanvision.rig import Rig, calibration_dir, load_rig

REPO = Path(__file__).resolve().parent.parent

# A suite started in the background of a non-interactive shell (`cmd &`, nohup) inherits
# SIGINT ignored, and so would every ruanvision the tests start: Python then installs no
# KeyboardInterrupt handler, and the tests that stop a command with Ctrl-C would wait for
# it forever. A handler set here is reset to the default in the children, which is
# what a terminal's Ctrl-C reaches.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session")
def sim_rig() -> Rig:
    return load_rig(calibration_dir() / "ruan-sim.toml")


@pytest.fixture(scope="session")
def sim3_rig() -> Rig:
    return load_rig(calibration_dir() / "ruan-3seg-sim.toml")


@pytest.fixture(scope="session")
def sim_3cam_rig() -> Rig:
    """The sim rig watched by a third camera too (tests/test_rig.py holds it to the sim rig)."""
    return load_rig(calibration_dir() / "ruan-sim-3cam.toml")


@pytest.fixture(scope="session")
def sim_rig_text() -> str:
    return (calibration_dir() / "ruan-sim.toml").read_text()
