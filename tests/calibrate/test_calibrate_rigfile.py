"""Writing results into a rig file: values change, everything else stays byte for byte."""

from __future__ import annotations

import difflib
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from ruanvision.calibrate.rigfile import changed_lines, is_shipped, update_cameras, write_text_atomic
from ruanvision.errors import RigFileError
from ruanvision.rig import default_rig_path, load_rig, parse_rig

K = [[1490.123456789, 0.0, 641.98765], [0.0, 1491.5, 358.25], [0.0, 0.0, 1.0]]
DIST = [-0.0912345678912, 0.0612, 1.23456789e-05, -0.0003, 0.004]


def _sim_text() -> str:
    return default_rig_path().read_text(encoding="utf-8")


def test_only_the_updated_lines_change() -> None:
    text = _sim_text()
    new, rig = update_cameras(text, "lab.toml", {"front": {"K": K, "dist": DIST}},
                              {"front": {"K": "calibrated on Tuesday"}})
    diff = [d for d in difflib.ndiff(text.splitlines(), new.splitlines()) if d[:1] in "+-"]
    assert len(diff) == 4  # two lines out, two in
    assert all("K =" in d or "dist =" in d for d in diff)
    # Comments, other cameras and the other tables are untouched.
    assert "# Two calibrated 1280x720 cameras" in new and "[sim.render]" in new
    assert new.count("# calibrated on Tuesday") == 1
    front = rig.camera("front")
    np.testing.assert_allclose(front.K, K, atol=1e-4)
    np.testing.assert_allclose(front.dist, DIST, rtol=1e-7)
    assert rig.camera("side") == parse_rig(text).camera("side")
    changed = list(changed_lines(text, new))
    assert len(changed) == 2
    assert changed[0].startswith("K = [[1490.1235, 0.0, 641.9877], [0.0, 1491.5, 358.25]")
    assert changed[1] == "dist = [-0.091234568, 0.0612, 1.2345679e-05, -0.0003, 0.004]"


def test_pose_update_round_trips_through_the_loader(tmp_path: Path) -> None:
    rvec = [-1.5702, 0.0012345678912, -0.00031]
    tvec = [0.123456789, -84.9, 460.2]
    new, _ = update_cameras(_sim_text(), "lab.toml", {"side": {"rvec": rvec, "tvec_mm": tvec}})
    path = tmp_path / "lab.toml"
    write_text_atomic(path, new)
    side = load_rig(path).camera("side")
    np.testing.assert_allclose(side.rvec, rvec, atol=1e-9)
    np.testing.assert_allclose(side.tvec_mm, tvec, atol=1e-5)


def test_a_trailing_comment_survives_an_update_without_a_note() -> None:
    text = _sim_text().replace("tvec_mm = [0.0, -85.0, 460.0]\n\n[cameras.side]",
                               "tvec_mm = [0.0, -85.0, 460.0]  # taped to the bench\n\n[cameras.side]")
    new, _ = update_cameras(text, "lab.toml", {"front": {"tvec_mm": [1.0, -85.0, 460.0]}})
    assert "tvec_mm = [1.0, -85.0, 460.0]  # taped to the bench" in new


def test_unknown_camera_and_invalid_results() -> None:
    with pytest.raises(RigFileError, match=r"lab.toml: no camera named 'top' \(cameras: front, side\)"):
        update_cameras(_sim_text(), "lab.toml", {"top": {"K": K}})
    with pytest.raises(RigFileError, match=r"lab.toml: cameras.front.K: expected 3x3 numbers"):
        update_cameras(_sim_text(), "lab.toml", {"front": {"K": [[1.0, 0.0], [0.0, 1.0]]}})
    with pytest.raises(RigFileError, match="not valid TOML"):
        update_cameras("[cameras\n", "lab.toml", {"front": {"K": K}})


def test_atomic_write_keeps_the_mode(tmp_path: Path) -> None:
    path = tmp_path / "lab.toml"
    path.write_text("old")
    os.chmod(path, 0o640)
    write_text_atomic(path, "new")
    assert path.read_text() == "new"
    assert stat.S_IMODE(path.stat().st_mode) == 0o640
    assert [p.name for p in tmp_path.iterdir()] == ["lab.toml"]
    with pytest.raises(RigFileError, match="cannot write"):
        write_text_atomic(tmp_path / "no" / "such" / "lab.toml", "x")


def test_shipped_rigs_are_recognised(tmp_path: Path) -> None:
    assert is_shipped(default_rig_path())
    copy = tmp_path / "ruan-sim.toml"
    copy.write_text(_sim_text())
    assert not is_shipped(copy)
