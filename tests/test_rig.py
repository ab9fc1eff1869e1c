from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from ruanvision.errors import RigFileError
from ruanvision.rig import default_rig_path, load_rig, parse_rig, resolve_rig, resolve_rig_path

DATA = Path(__file__).parent / "data"


def test_spec_example_loads():
    rig = load_rig(DATA / "rig.example.toml")
    assert rig.name == "ruan-2seg-example"
    assert rig.robot.segment_lengths_mm == (80.0, 80.0)
    assert rig.camera_names == ("front", "side")
    assert rig.camera("side").rvec == (-1.2091996, -1.2091996, -1.2091996)
    assert rig.marker("seg2").color_rgb == (40, 90, 230)
    assert rig.driver.port == "sim" and rig.driver.baudrate == 115200
    # optional tables absent: documented defaults
    assert rig.sim.seed == 0 and rig.sim.spring_bend_deg is None


def test_shipped_rigs_load(sim_rig, sim3_rig):
    assert sim_rig.robot.n_segments == 2 and len(sim_rig.markers) == 2
    assert sim3_rig.robot.n_segments == 3 and len(sim3_rig.markers) == 3
    assert sim3_rig.robot.spring_angle_deg(3, 0) == pytest.approx(80.0)
    colours = [m.color_rgb for m in sim3_rig.markers]
    assert len(set(colours)) == 3


def test_the_three_camera_rig_is_the_sim_rig_and_a_third_camera(sim_rig, sim_3cam_rig):
    rig = sim_3cam_rig
    assert resolve_rig("ruan-sim-3cam") == rig  # by its shipped name too
    assert rig.name == "ruan-sim-3cam"
    assert rig.camera_names == ("front", "side", "diag")
    assert rig.cameras[:2] == sim_rig.cameras
    assert (rig.robot, rig.markers, rig.tracker, rig.sim) == (sim_rig.robot, sim_rig.markers, sim_rig.tracker,
                                                              sim_rig.sim)
    diag = rig.cameras[2]
    R, _ = cv2.Rodrigues(np.array(diag.rvec))
    centre = -R.T @ np.array(diag.tvec_mm)
    assert centre == pytest.approx([330.0, -330.0, 150.0], abs=0.01)
    # It looks at the robot's axis at z = 110 mm.
    assert np.cross(R[2], np.array([0.0, 0.0, 110.0]) - centre) == pytest.approx([0.0, 0.0, 0.0], abs=0.01)


def test_default_rig_is_found_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_rig_path(None) == default_rig_path()
    assert resolve_rig_path("ruan-3seg-sim").name == "ruan-3seg-sim.toml"
    assert load_rig(resolve_rig_path(None)).name == "ruan-2seg-sim"


def _mutate(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


BASE = (DATA / "rig.example.toml").read_text()

CASES = [
    # (description, old, new, expected key path, expected message fragment)
    ("unknown top key", 'name = "ruan-2seg-example"', 'name = "x"\ncolour = 1', "colour", "unknown key"),
    ("missing name", 'name = "ruan-2seg-example"', "", "name", "missing"),
    ("unknown robot key", "diameter_mm = 30.0", "diameter_mm = 30.0\nmass_g = 3", "robot.mass_g",
     "unknown key"),
    ("non-positive length", "segment_lengths_mm = [80.0, 80.0]", "segment_lengths_mm = [80.0, 0.0]",
     "robot.segment_lengths_mm", "must be positive"),
    ("wrong type", "diameter_mm = 30.0", 'diameter_mm = "thirty"', "robot.diameter_mm",
     "expected a number"),
    ("three spring angles", "spring_angles_deg = [0.0, 120.0, 240.0]", "spring_angles_deg = [0.0, 120.0]",
     "robot.spring_angles_deg", "expected 3 numbers"),
    ("K shape",
     "K = [[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]]\n"
     "dist = [0.0, 0.0, 0.0, 0.0, 0.0]\nrvec = [-1.2091996",
     "K = [[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0]]\ndist = [0.0, 0.0, 0.0, 0.0, 0.0]\nrvec = [-1.2091996",
     "cameras.side.K", "expected 3x3 numbers"),
    ("dist length", "dist = [0.0, 0.0, 0.0, 0.0, 0.0]", "dist = [0.0, 0.0, 0.0]", "cameras.front.dist",
     "expected 4 or 5 or 8 or 12 or 14 numbers"),
    ("missing tvec", "tvec_mm = [0.0, -100.0, 450.0]\n\n[cameras.side]", "\n[cameras.side]",
     "cameras.front.tvec_mm", "missing"),
    ("unknown camera key", "size_px = [1280, 720]", "size_px = [1280, 720]\nfps = 30", "cameras.front.fps",
     "unknown key"),
    ("fractional size", "size_px = [1280, 720]", "size_px = [1280.5, 720]", "cameras.front.size_px",
     "whole pixels"),
    ("marker segment", "segment = 2", "segment = 3", "markers[1].segment", "2 segment(s)"),
    ("marker beyond its segment", "at_mm = 75.0", "at_mm = 95.0", "markers[0].at_mm", "at most 80"),
    ("colour range", "color_rgb = [230, 50, 40]", "color_rgb = [230, 50, 400]", "markers[0].color_rgb",
     "at most 255"),
    ("duplicate marker", 'name = "seg2"', 'name = "seg1"', "markers[1].name", "used twice"),
    ("baudrate type", "baudrate = 115200", 'baudrate = "fast"', "driver.baudrate", "expected an integer"),
    ("unknown sim key", "baudrate = 115200", "baudrate = 115200\n[sim]\nwarp = 9", "sim.warp",
     "unknown key"),
    ("sim render type", "baudrate = 115200", "baudrate = 115200\n[sim.render]\nnoise_std = true",
     "sim.render.noise_std", "expected a number"),
    ("sim jpeg chroma", "baudrate = 115200", 'baudrate = 115200\n[sim.render]\njpeg_chroma = "4:1:1"',
     "sim.render.jpeg_chroma", "expected one of '4:2:0', '4:2:2', '4:4:4', got '4:1:1'"),
    ("sim rows", "baudrate = 115200", "baudrate = 115200\n[sim]\nspring_bend_deg = [[1.0, 2.0, 3.0]]",
     "sim.spring_bend_deg", "2 rows"),
    ("sim pair rows", "baudrate = 115200",
     "baudrate = 115200\n[sim]\nspring_pair_gain = [[1.0, 1.0], [1.0, 1.0]]", "sim.spring_pair_gain",
     "2 rows"),
    ("sim taper count", "baudrate = 115200", "baudrate = 115200\n[sim]\nbend_taper = [0.1, 0.2, 0.3]",
     "sim.bend_taper", "expected 2 numbers"),
    ("sim taper range", "baudrate = 115200", "baudrate = 115200\n[sim]\nbend_taper = [0.1, 1.5]",
     "sim.bend_taper", "at most 1"),
]


@pytest.mark.parametrize(("what", "old", "new", "key", "fragment"), CASES, ids=[c[0] for c in CASES])
def test_each_mistake_names_file_and_key(what, old, new, key, fragment):
    text = _mutate(BASE, old, new)
    with pytest.raises(RigFileError) as info:
        parse_rig(text, "rig.toml")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"rig.toml: {key}: "), message
    assert fragment in message, message


def test_one_camera_is_not_enough():
    text = BASE[: BASE.index("[cameras.side]")] + BASE[BASE.index("# The SMA driver"):]
    with pytest.raises(RigFileError, match=re.escape("rig.toml: cameras: expected two or more cameras")):
        parse_rig(text, "rig.toml")


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(RigFileError, match=r"rig\.toml: not valid TOML"):
        parse_rig("name = ", "rig.toml")
    with pytest.raises(RigFileError, match="no such rig file"):
        load_rig(tmp_path / "nope.toml")
    bad = tmp_path / "bin.toml"
    bad.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(RigFileError, match="cannot read"):
        load_rig(bad)


def test_integers_accepted_where_numbers_expected():
    rig = parse_rig(_mutate(BASE, "diameter_mm = 30.0", "diameter_mm = 30"), "rig.toml")
    assert rig.robot.diameter_mm == 30.0


def test_booleans_are_not_numbers():
    with pytest.raises(RigFileError, match=r"robot\.diameter_mm: expected a number"):
        parse_rig(_mutate(BASE, "diameter_mm = 30.0", "diameter_mm = true"), "rig.toml")
