"""``ruanvision calibrate``: end to end on image files, and one clear line for bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from ruanvision.calibrate.poses import rotation_angle_deg
from ruanvision.cli import main
from ruanvision.rig import default_rig_path, load_rig
from ruanvision.sim.robot import SimRobot

from .conftest import CHARUCO, CHESS, TRUE_K


def _pose_arg(pose) -> str:
    return "--board-pose=" + ",".join(f"{v:.6f}" for v in [*pose.origin_mm, *pose.rotation_deg])


@pytest.fixture()
def lab(tmp_path: Path) -> Path:
    path = tmp_path / "lab.toml"
    shutil.copy(default_rig_path(), path)
    return path


@pytest.fixture(scope="module")
def intrinsic_files(tmp_path_factory, chess_scene) -> Path:
    folder = tmp_path_factory.mktemp("intrinsics")
    for k, img in enumerate(chess_scene.images):
        cv2.imwrite(str(folder / f"view{k:02d}.png"), img)
    return folder


@pytest.fixture(scope="module")
def stereo_files(tmp_path_factory, stereo_scene) -> Path:
    folder = tmp_path_factory.mktemp("stereo")
    for name, img in stereo_scene.fixture_images.items():
        cv2.imwrite(str(folder / f"fixture_{name}.png"), img)
    for k, view in enumerate(stereo_scene.moving_images):
        for name, img in view.items():
            (folder / name).mkdir(exist_ok=True)
            cv2.imwrite(str(folder / name / f"{k:02d}.png"), img)
    return folder


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(capsys, *argv: str) -> str:
    code, _, err = _run(capsys, *argv)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("ruanvision: error: ")
    return lines[0].removeprefix("ruanvision: error: ")


# -- intrinsics ---------------------------------------------------------------------------

def test_intrinsics_writes_the_rig(capsys, lab: Path, intrinsic_files: Path) -> None:
    before = lab.read_text()
    code, out, _ = _run(capsys, "calibrate", "intrinsics", "--camera", "front", "--board", CHESS,
                        str(intrinsic_files), "--rig", str(lab))
    assert code == 0
    assert out.startswith("front: 12 of 12 views used, RMS ")
    assert f"wrote K and dist of cameras.front to {lab}" in out
    front = load_rig(lab).camera("front")
    assert abs(front.K[0][0] / TRUE_K[0][0] - 1) < 0.003
    assert abs(front.K[0][2] - TRUE_K[0][2]) < 1.5
    after = lab.read_text()
    assert "# ruanvision calibrate intrinsics " in after
    # Everything but the two lines of cameras.front is as it was.
    assert next(ln for ln in after.splitlines() if ln not in before.splitlines()).startswith("K = ")
    assert len(set(after.splitlines()) - set(before.splitlines())) == 2


def test_intrinsics_json_and_out(capsys, lab: Path, intrinsic_files: Path, tmp_path: Path) -> None:
    before = lab.read_text()
    out_path = tmp_path / "new.toml"
    code, out, _ = _run(capsys, "calibrate", "intrinsics", "--camera", "side", "--board", CHESS,
                        str(intrinsic_files), "--rig", str(lab), "--json", "--out", str(out_path))
    assert code == 0
    data = json.loads(out)
    assert data["camera"] == "side" and data["written"] == str(out_path) and data["views_used"] == 12
    assert len(data["views"]) == 12 and data["rms_px"] < 0.1
    assert lab.read_text() == before
    assert load_rig(out_path).camera("side").K != load_rig(lab).camera("side").K


def test_intrinsics_from_a_video(capsys, lab: Path, chess_scene, tmp_path: Path) -> None:
    video = tmp_path / "board.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (1280, 720), False)
    for img in chess_scene.images[:9]:
        writer.write(img)
        writer.write(img)  # each pose held for two frames
    writer.release()
    saved = tmp_path / "kept"
    code, out, _ = _run(capsys, "calibrate", "intrinsics", "--camera", "front", "--board", CHESS,
                        "--video", str(video), "--every", "1", "--rig", str(lab), "--dry-run",
                        "--save-views", str(saved))
    assert code == 0, out
    n = len(list(saved.glob("view*.png")))
    assert 8 <= n <= 9  # still, distinct poses only: one of the nine may add too little
    assert f"front: {n} of {n} views used" in out
    assert "dry run: K and dist of cameras.front not written" in out
    assert "--every must be at least 1" in _one_line_error(
        capsys, "calibrate", "intrinsics", "--camera", "front", "--board", CHESS, "--video", str(video),
        "--every", "0", "--rig", str(lab), "--dry-run")


def test_intrinsics_live_asks_for_a_pixel_format(capsys, lab: Path, chess_scene, tmp_path: Path) -> None:
    # A video file stands in for the capture device (OpenCV reads its codec, MJPG, as the
    # format it delivers); --live takes a device path as well as an index.
    video = tmp_path / "board.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (1280, 720), False)
    for img in chess_scene.images[:9]:
        writer.write(img)
        writer.write(img)
    writer.release()
    live = ("calibrate", "intrinsics", "--camera", "front", "--board", CHESS, "--live", str(video),
            "--rig", str(lab), "--dry-run")
    code, out, _ = _run(capsys, *live, "--camera-format", "MJPG", "--max-frames", "18")
    assert code == 0, out
    assert "dry run: K and dist of cameras.front not written" in out
    assert f"camera 'front': device '{video}' gives MJPG, not YUYV, at 1280x720" in _one_line_error(
        capsys, *live, "--camera-format", "YUYV", "--max-frames", "18")
    assert "--camera-format YUV: expected a pixel format of four characters" in _one_line_error(
        capsys, *live, "--camera-format", "YUV")
    assert "--camera-format is asked of a live camera: it goes with --live" in _one_line_error(
        capsys, "calibrate", "intrinsics", "--camera", "front", "--board", CHESS, "--video", str(video),
        "--camera-format", "MJPG", "--rig", str(lab), "--dry-run")


def test_the_shipped_rig_is_not_rewritten(capsys, intrinsic_files: Path) -> None:
    before = default_rig_path().read_text()
    msg = _one_line_error(capsys, "calibrate", "intrinsics", "--camera", "front", "--board", CHESS,
                          str(intrinsic_files))
    assert "is a rig file shipped with ruanvision: write the result to your own rig with --out" in msg
    assert default_rig_path().read_text() == before


def test_intrinsics_bad_input(capsys, lab: Path, tmp_path: Path, intrinsic_files: Path) -> None:
    base = ["calibrate", "intrinsics", "--rig", str(lab), "--board", CHESS]
    assert "give the views as IMAGE files" in _one_line_error(capsys, *base, "--camera", "front")
    assert "no camera named 'top' (cameras: front, side)" in _one_line_error(
        capsys, *base, "--camera", "top", str(intrinsic_files))
    missing = tmp_path / "missing.png"
    assert f"{missing}: no such image file or folder" in _one_line_error(
        capsys, *base, "--camera", "front", str(missing))
    blank = tmp_path / "blank"
    blank.mkdir()
    for k in range(3):
        cv2.imwrite(str(blank / f"b{k}.png"), np.full((720, 1280), 90, np.uint8))
    assert "front: none of the 3 views shows the board chessboard:9x6:10" in _one_line_error(
        capsys, *base, "--camera", "front", str(blank))
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(next(intrinsic_files.iterdir()))), (640, 360)))
    msg = _one_line_error(capsys, *base, "--camera", "front", str(intrinsic_files), str(small))
    assert msg == (f"front: {small} is 640x360 pixels but the camera's size_px is 1280x720: "
                   "capture every view at the camera's resolution")
    text = tmp_path / "notes.png"
    text.write_text("not an image")
    assert f"{text}: not a readable image" in _one_line_error(
        capsys, *base, "--camera", "front", str(text))
    assert "board spec 'chessboard:9x6'" in _one_line_error(
        capsys, "calibrate", "intrinsics", "--rig", str(lab), "--board", "chessboard:9x6", "--camera",
        "front", str(intrinsic_files))
    assert "camera 97: cannot open it" in _one_line_error(capsys, *base, "--camera", "front", "--live", "97")


# -- extrinsics ---------------------------------------------------------------------------

def test_extrinsics_writes_every_camera(capsys, lab: Path, stereo_files: Path, stereo_scene) -> None:
    s = stereo_scene
    code, out, _ = _run(capsys, "calibrate", "extrinsics", "--board", CHARUCO, _pose_arg(s.fixture_pose),
                        "--image", f"front={stereo_files / 'fixture_front.png'}",
                        "--image", f"side={stereo_files / 'fixture_side.png'}",
                        "--moving", f"front={stereo_files / 'front'}",
                        "--moving", f"side={stereo_files / 'side'}", "--rig", str(lab), "--json")
    assert code == 0
    data = json.loads(out)
    assert data["moving_views"] == len(s.moving) and data["written"] == str(lab)
    rig = load_rig(lab)
    for cam in s.cameras:
        spec = rig.camera(cam.name)
        assert rotation_angle_deg(spec.rvec, cam.rvec) < 0.1
        assert np.linalg.norm(np.asarray(spec.tvec_mm) - cam.tvec_mm) < 0.5
        assert data["cameras"][cam.name]["change_from_rig"]["moved_mm"] < 0.5
    assert lab.read_text().count("# ruanvision calibrate extrinsics ") == 2


def test_extrinsics_text_output(capsys, lab: Path, stereo_files: Path, stereo_scene) -> None:
    code, out, _ = _run(capsys, "calibrate", "extrinsics", "--board", CHARUCO,
                        _pose_arg(stereo_scene.fixture_pose),
                        "--image", f"front={stereo_files / 'fixture_front.png'}", "--rig", str(lab),
                        "--dry-run")
    assert code == 0
    assert out.startswith("1 camera(s) posed from the fixture view, RMS ")
    assert "  not calibrated (no view): side" in out
    assert "warning" not in out
    assert "dry run: rvec and tvec_mm of cameras.front not written" in out


def test_extrinsics_warns_of_a_swapped_image(capsys, lab: Path, stereo_files: Path, stereo_scene) -> None:
    """The side camera given the front camera's fixture image: posed, but far from where it was."""
    code, out, _ = _run(capsys, "calibrate", "extrinsics", "--board", CHARUCO,
                        _pose_arg(stereo_scene.fixture_pose),
                        "--image", f"side={stereo_files / 'fixture_front.png'}", "--rig", str(lab),
                        "--dry-run")
    assert code == 0
    assert "  warning: side: moved " in out
    assert "check that --image side= is that camera's image" in out


def test_extrinsics_bad_input(capsys, lab: Path, stereo_files: Path, stereo_scene) -> None:
    pose = _pose_arg(stereo_scene.fixture_pose)
    base = ["calibrate", "extrinsics", "--rig", str(lab), "--board", CHARUCO]
    fix = f"front={stereo_files / 'fixture_front.png'}"
    assert "--image 'front': expected NAME=PATH" in _one_line_error(capsys, *base, pose, "--image", "front")
    assert "--board-pose '1,2,3': expected X,Y,Z,RX,RY,RZ" in _one_line_error(
        capsys, *base, "--board-pose", "1,2,3", "--image", fix)
    assert "not a folder of images" in _one_line_error(
        capsys, *base, pose, "--image", fix, "--moving", f"side={stereo_files / 'fixture_side.png'}")
    assert "chessboard:8x6:10 looks the same turned by 180 degrees" in _one_line_error(
        capsys, "calibrate", "extrinsics", "--rig", str(lab), "--board", "chessboard:8x6:10", pose,
        "--image", fix)
    blank = stereo_files / "blank.png"
    cv2.imwrite(str(blank), np.full((720, 1280), 90, np.uint8))
    assert "side: the fixture image" in _one_line_error(capsys, *base, pose, "--image", fix,
                                                        "--image", f"side={blank}")


# -- check ----------------------------------------------------------------------------------

def _rest_json(rig, path: Path, shift_mm: float = 0.0) -> Path:
    truth = SimRobot(rig).settled_shape("0/0").truth(rig.marker_names)
    markers = []
    for m in truth["markers"]:
        m = dict(m, found=True)
        m["position_mm"] = [m["position_mm"][0] + shift_mm, *m["position_mm"][1:]]
        markers.append(m)
    path.write_text(json.dumps({"markers": markers}))
    return path


def test_check_board_and_rest(capsys, stereo_files: Path, stereo_scene, tmp_path: Path) -> None:
    rest = _rest_json(stereo_scene.rig, tmp_path / "rest.json")
    code, out, _ = _run(capsys, "calibrate", "check", "--board", CHARUCO,
                        "--image", f"front={stereo_files / 'front'}",
                        "--image", f"side={stereo_files / 'side'}",
                        "--rest-track", str(rest), "--json")
    assert code == 0
    data = json.loads(out)
    assert data["ok"] and data["failures"] == []
    assert data["board"]["views"] == len(stereo_scene.moving)
    assert data["board"]["distance_rms_mm"] < 0.1
    assert data["rest_pose"]["status"] == "ok"


def test_check_fixture_text_and_drift(capsys, stereo_files: Path, stereo_scene, tmp_path: Path) -> None:
    rest = _rest_json(stereo_scene.rig, tmp_path / "rest.json", shift_mm=3.0)
    argv = ["calibrate", "check", "--board", CHARUCO, _pose_arg(stereo_scene.fixture_pose),
            "--image", f"front={stereo_files / 'fixture_front.png'}",
            "--image", f"side={stereo_files / 'fixture_side.png'}", "--rest-track", str(rest)]
    code, out, _ = _run(capsys, *argv)
    assert code == 0
    assert "world frame (board at --board-pose): RMS " in out
    assert "rest pose: drifted: seg1 3.00 mm, seg2 3.00 mm" in out
    assert "warning: calibration drift? at rest seg1 is 3.0 mm; seg2 is 3.0 mm" in out
    assert out.strip().endswith("1 measure(s) failed")
    code, _, _ = _run(capsys, *argv, "--strict")
    assert code == 1


def test_check_bad_input(capsys, stereo_files: Path, tmp_path: Path) -> None:
    assert "nothing to check" in _one_line_error(capsys, "calibrate", "check")
    assert "--board SPEC is needed" in _one_line_error(
        capsys, "calibrate", "check", "--image", f"front={stereo_files / 'fixture_front.png'}")
    assert "give every camera a file (one view) or every camera a folder" in _one_line_error(
        capsys, "calibrate", "check", "--board", CHARUCO, "--image", f"front={stereo_files / 'front'}",
        "--image", f"side={stereo_files / 'fixture_side.png'}")
    assert "no board view was seen by two or more cameras" in _one_line_error(
        capsys, "calibrate", "check", "--board", CHARUCO, "--image", f"front={stereo_files / 'front'}")
    bad = tmp_path / "rest.json"
    bad.write_text("{")
    assert f"{bad}: cannot read it as JSON" in _one_line_error(capsys, "calibrate", "check",
                                                                "--rest-track", str(bad))
    assert "no such file" in _one_line_error(capsys, "calibrate", "check", "--rest-track",
                                             str(tmp_path / "none.json"))


# -- simulate ---------------------------------------------------------------------------

def test_simulate_writes_a_session_the_commands_accept(capsys, tmp_path: Path) -> None:
    out = tmp_path / "session"
    code, text, _ = _run(capsys, "calibrate", "simulate", "--out", str(out), "--views", "3",
                         "--moving", "1", "--check-views", "1")
    assert code == 0
    assert len(list((out / "intrinsics" / "front").glob("*.png"))) == 3
    assert (out / "fixture" / "side.png").is_file() and (out / "rest.json").is_file()
    lab = load_rig(out / "lab.toml")
    assert lab.camera("front").dist == (0.0, 0.0, 0.0, 0.0, 0.0)  # spoiled: to be calibrated
    commands = [line.strip() for line in text.splitlines() if line.startswith("  ruanvision ")]
    assert len(commands) == 4
    # The printed extrinsics and check commands run as they stand (intrinsics need more views).
    for line in commands[2:]:
        code, _, err = _run(capsys, *line.split()[1:])
        assert code == 0, err


def test_the_example_board_pose_file_is_the_documented_one() -> None:
    from ruanvision.calibrate.poses import BoardPose
    from ruanvision.rig import calibration_dir

    a = BoardPose.parse(str(calibration_dir() / "board-pose.example.toml"))
    b = BoardPose.parse("-49.4975,-49.4975,35,90,0,45")
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)
    np.testing.assert_allclose(a.to_world([[70.0, 50.0, 0.0]]), [[0.0, 0.0, 85.0]], atol=1e-3)
