"""`ruanvision track`: its --json contract (shape, order), table, exit codes, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from ruanvision.cli import main
from ruanvision.sim.scenes import make_scene, pcc_shape
from tests.tracking_helpers import REPO_ROOT


@pytest.fixture(scope="module")
def images(sim_rig, tmp_path_factory):
    """front.png, side.png of a bent pose, their truth, and some bad files."""
    folder = tmp_path_factory.mktemp("track")
    scene = make_scene(sim_rig, pcc_shape(sim_rig, [12.0, 28.0], [20.0, -110.0], [78.0, 73.0]), seed=3)
    paths = {}
    for name, image in scene.images.items():
        paths[name] = folder / f"{name}.png"
        cv2.imwrite(str(paths[name]), image)
    data = paths["front"].read_bytes()
    (folder / "truncated.png").write_bytes(data[: len(data) // 3])
    (folder / "text.png").write_text("not an image\n")
    cv2.imwrite(str(folder / "small.png"), np.zeros((480, 640, 3), np.uint8))
    cv2.imwrite(str(folder / "black.png"), np.zeros((720, 1280, 3), np.uint8))
    return folder, paths, scene


def run(capsys, *argv):
    code = main(["track", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_json_is_the_spec_object(capsys, images, sim_rig):
    _, paths, scene = images
    code, out, err = run(capsys, "--image", f"front={paths['front']}", "--image", f"side={paths['side']}",
                         "--json")
    assert code == 0 and err == ""
    assert out.count("\n") == 1
    data = json.loads(out)
    assert list(data) == ["markers"]
    assert [m["name"] for m in data["markers"]] == list(sim_rig.marker_names)
    for i, m in enumerate(data["markers"]):
        # The contract's keys, then the band's measured radius and the 1-sigma uncertainties.
        assert set(m) == {"name", "found", "position_mm", "axis", "tilt_deg", "direction_deg",
                          "reprojection_px", "radius_mm", "radius_sigma_mm", "position_sigma_mm",
                          "position_cov_mm2", "axis_sigma_deg"}
        assert m["found"] is True
        assert np.linalg.norm(np.array(m["position_mm"]) - scene.positions_mm[i]) < 0.3
        assert m["reprojection_px"] < 0.5
        assert m["radius_mm"] == pytest.approx(scene.radii_mm[i], abs=0.15)


def test_rig_defaults_to_the_simulated_rig_and_can_be_named(capsys, images):
    _, paths, _ = images
    a = run(capsys, "--image", f"side={paths['side']}", "--image", f"front={paths['front']}", "--json")
    b = run(capsys, "--rig", "ruan-sim", "--image", f"front={paths['front']}", "--image",
            f"side={paths['side']}", "--json")
    assert a[0] == b[0] == 0 and json.loads(a[1]) == json.loads(b[1])


def test_table(capsys, images):
    _, paths, _ = images
    code, out, err = run(capsys, "--image", f"front={paths['front']}", "--image", f"side={paths['side']}")
    assert code == 0 and err == ""
    lines = out.strip().splitlines()
    assert lines[0].startswith("ruan-2seg-sim: 2 marker(s)")
    assert lines[1].split()[:3] == ["marker", "found", "x_mm"]
    assert lines[2].split()[:2] == ["seg1", "yes"] and lines[2].endswith("front, side")
    assert lines[3].split()[:2] == ["seg2", "yes"]


def test_markers_not_found_still_exit_0_with_reasons(capsys, images):
    folder, paths, _ = images
    code, out, err = run(capsys, "--image", f"front={paths['front']}", "--image",
                         f"side={folder / 'black.png'}", "--json")
    assert code == 0 and err == ""
    markers = json.loads(out)["markers"]
    assert [m["name"] for m in markers] == ["seg1", "seg2"]
    for m in markers:
        assert m == {"name": m["name"], "found": False,
                     "reason": "not seen by camera side (no pixels of its colour; the image is nearly "
                               "black (brightest 0 of 255))"}
    code, out, _ = run(capsys, "--image", f"front={paths['front']}", "--image",
                       f"side={folder / 'black.png'}")
    assert code == 0 and "not seen by camera side" in out


BAD = [
    ("missing file", ["front={f}/front.png", "side={f}/nope.png"], "nope.png: no such image file"),
    ("a folder", ["front={f}/front.png", "side={f}"], "is a folder"),
    ("unreadable", ["front={f}/front.png", "side={f}/text.png"], "text.png: not a readable image"),
    ("truncated", ["front={f}/truncated.png", "side={f}/side.png"], "truncated"),
    ("wrong size", ["front={f}/front.png", "side={f}/small.png"],
     "image is 640x480, camera side is 1280x720"),
    ("unknown camera", ["front={f}/front.png", "side={f}/side.png", "top={f}/side.png"],
     "no camera named 'top'"),
    ("missing camera", ["front={f}/front.png"], "no image for camera 'side'"),
    ("no camera at all", [], "no image for camera 'front'"),
    ("duplicated camera", ["front={f}/front.png", "front={f}/side.png", "side={f}/side.png"],
     "camera 'front' is given twice"),
    ("malformed", ["front:{f}/front.png", "side={f}/side.png"], "expected CAMERA=PATH"),
]


@pytest.mark.parametrize(("what", "items", "fragment"), BAD, ids=[b[0] for b in BAD])
def test_bad_input_exits_2_with_one_line(capfd, images, what, items, fragment):
    folder = images[0]
    argv = []
    for item in items:
        argv += ["--image", item.format(f=folder)]
    code = main(["track", *argv, "--json"])
    out, err = capfd.readouterr()  # file descriptors too: nothing may leak from the codecs
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("ruanvision: error: "), err
    assert fragment in err, err


def test_bad_rig_file_exits_2(capsys, images, tmp_path):
    _, paths, _ = images
    rig = tmp_path / "bad.toml"
    rig.write_text((REPO_ROOT / "calibration" / "ruan-sim.toml").read_text().replace(
        "[tracker]\n", "[tracker]\nhue = 1\n"))
    code, out, err = run(capsys, "--rig", str(rig), "--image", f"front={paths['front']}",
                         "--image", f"side={paths['side']}")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "bad.toml: tracker.hue: unknown key" in err
    code, _, err = run(capsys, "--rig", str(tmp_path / "none.toml"), "--image", f"front={paths['front']}")
    assert code == 2 and "no such rig file" in err


def test_as_a_subprocess(images):
    folder, paths, _ = images
    proc = subprocess.run([sys.executable, "-m", "ruanvision", "track", "--image", f"front={paths['front']}",
                           "--image", f"side={paths['side']}", "--json"],
                          capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    markers = json.loads(proc.stdout)["markers"]
    assert all(m["found"] for m in markers)
    proc = subprocess.run([sys.executable, "-m", "ruanvision", "track", "--image", f"front={paths['front']}",
                           "--image", f"side={folder / 'truncated.png'}"],
                          capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1, proc.stderr


def test_rig_keys_lists_the_tracker_table(capsys):
    assert main(["rig", "keys"]) == 0
    out = capsys.readouterr().out
    assert "tracker.refine = true  # " in out
    assert "tracker.max_reprojection_px = 1.5  # " in out
