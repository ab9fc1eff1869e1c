"""Shared fixtures: the shipped rigs, a temporary rig writer."""

from __future__ import annotations

from pathlib import Path

import pytest

from ruanvision.rig import Rig, calibration_dir, load_rig

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def sim_rig() -> Rig:
    return load_rig(calibration_dir() / "ruan-sim.toml")


@pytest.fixture(scope="session")
def sim3_rig() -> Rig:
    return load_rig(calibration_dir() / "ruan-3seg-sim.toml")


@pytest.fixture(scope="session")
def sim_rig_text() -> str:
    return (calibration_dir() / "ruan-sim.toml").read_text()
