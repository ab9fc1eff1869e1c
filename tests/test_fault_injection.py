"""Fault injection: issue 16's defects outside the campaign folder, one test each.

Every test here failed on main before the change it covers: a traceback, a hang,
a rig accepted that later fails, a message naming the wrong file. Each bad input
must now give one line on stderr that names the file and the key (exit 2), and
never block. (The campaign folder's own faults, a resume that destroys the
recording, two writers, corrupt frames, journals of another rig, come with the
campaign refactor.)
"""

from __future__ import annotations

import json
import os
import re
import shutil
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from ruanvision.cli import main
from ruanvision.errors import RecordingError
from ruanvision.rig import calibration_dir, load_rig
from tests.conftest import REPO

SPEC_EXAMPLE = Path("/work/shared/spec/rig.example.toml")
EXAMPLE = REPO / "recordings" / "example"


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    """The single error line, with no traceback (notes aside: the example campaign's journal,
    from before frame hashes, is resumed with a note that its frames cannot be verified)."""
    assert "Traceback" not in err, err
    err = "".join(ln for ln in err.splitlines(keepends=True) if not ln.startswith("ruanvision: note: "))
    assert err.count("\n") == 1, err
    assert err.startswith("ruanvision: error: "), err
    return err.strip()


def write(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.fixture(scope="module")
def views(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The simulated rig's rest views, front.png and side.png."""
    folder = tmp_path_factory.mktemp("views")
    assert main(["sim", "render", "--out", str(folder)]) == 0
    return {"front": folder / "front.png", "side": folder / "side.png"}


def call_with_timeout(argv: list[str], release: Path, timeout_s: float = 10.0) -> int:
    """main(argv) in a thread; if it blocks (on the FIFO ``release``), unblock it and fail."""
    result: dict[str, int] = {}
    thread = threading.Thread(target=lambda: result.setdefault("code", main(argv)), daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        fd = os.open(release, os.O_WRONLY | os.O_NONBLOCK)  # a writer: the blocked open returns
        os.close(fd)
        thread.join(timeout_s)
        pytest.fail(f"{' '.join(argv)} blocked on the FIFO {release}")
    return result["code"]


# -- defect 4: camera and marker names are identifiers ----------------------------------

BAD_NAMES = ["../../escaped", "/tmp/anywhere", "x/y", "", " ", ".", "..", "a\nb", "-x", "x" * 65,
             "caméra"]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_a_camera_name_that_is_not_an_identifier_is_refused_by_every_command(
        tmp_path, capsys, sim_rig_text, views, name):
    from ruanvision.tables import toml_key

    rig = write(tmp_path, edit(sim_rig_text, "[cameras.front]", f"[cameras.{json.dumps(name)}]"))
    key = f"{rig}: cameras.{toml_key(name)}: camera name"
    for argv in (["rig", "check", "--rig", rig],
                 ["track", "--rig", rig, f"--image={name}={views['front']}",
                  f"--image=side={views['side']}"],
                 ["campaign", "--rig", rig, "--dry-run"],
                 ["campaign", "--rig", rig, "--max-configs", "1", "--out", tmp_path / "c"]):
        code, out, err = run(capsys, *argv)
        assert code == 2 and out == ""
        assert one_line(err).startswith(f"ruanvision: error: {key}"), err
    assert not (tmp_path / "c").exists() and not list(tmp_path.parent.glob("escaped*"))


@pytest.mark.parametrize("name", ["../seg1", "a b", "", "seg/1"])
def test_a_marker_name_that_is_not_an_identifier_is_refused(tmp_path, capsys, sim_rig_text, name):
    rig = write(tmp_path, edit(sim_rig_text, 'name = "seg1"', f"name = {json.dumps(name)}"))
    code, _, err = run(capsys, "rig", "check", "--rig", rig)
    assert code == 2
    assert f"{rig}: markers[0].name: marker name {name!r} is not allowed" in one_line(err)


def test_camera_names_that_differ_only_by_case_are_refused(tmp_path, capsys, sim_rig_text):
    rig = write(tmp_path, edit(sim_rig_text, "[cameras.front]", "[cameras.Side]"))
    code, _, err = run(capsys, "rig", "check", "--rig", rig)
    assert code == 2 and "differs from 'Side' only by case" in one_line(err)


def test_every_name_the_shipped_rigs_the_spec_and_the_tests_use_still_passes():
    from ruanvision.rig import NAME_PATTERN

    rigs = [load_rig(p) for p in sorted(calibration_dir().glob("ruan-*.toml"))]
    if SPEC_EXAMPLE.is_file():
        rigs.append(load_rig(SPEC_EXAMPLE))
    names = {n for r in rigs for n in (*r.camera_names, *r.marker_names)}
    names |= {"front", "side", "diag", "top", "c", "m", "seg1", "mid2", "ring1", "tip", "cam_0", "Cam-2"}
    assert {"front", "side", "seg1", "seg2", "seg3"} <= names
    assert all(NAME_PATTERN.fullmatch(n) for n in names), sorted(names)


# -- defect 6: tracebacks instead of one line --------------------------------------------

def test_a_baudrate_beyond_serial_ports_is_refused_at_loading(tmp_path, capsys, sim_rig_text):
    rig = write(tmp_path, re.sub(r"baudrate = \d+", "baudrate = 3000000000", sim_rig_text))
    for argv in (["rig", "check", "--rig", rig], ["driver", "--rig", rig, "ping"],
                 ["campaign", "--rig", rig, "--max-configs", "1", "--out", tmp_path / "c"]):
        code, _, err = run(capsys, *argv)
        assert code == 2
        assert f"{rig}: driver.baudrate: 3000000000 baud is outside 50 to 4000000" in one_line(err)


def test_a_huge_rotation_vector_is_refused_not_a_linalg_error(tmp_path, capsys, sim_rig_text, views):
    rig = write(tmp_path, edit(sim_rig_text, "rvec = [-1.5707963, 0.0, 0.0]", "rvec = [1e300, 0.0, 0.0]"))
    code, _, err = run(capsys, "track", "--rig", rig, "--image", f"front={views['front']}",
                       "--image", f"side={views['side']}")
    assert code == 2 and f"{rig}: cameras.front.rvec: a rotation vector's length" in one_line(err)


def test_deeply_nested_brackets_are_one_line_naming_the_file(tmp_path, capsys, sim_rig_text):
    rig = write(tmp_path, sim_rig_text + "\n[extra]\nx = " + "[" * 50_000 + "]" * 50_000 + "\n")
    code, _, err = run(capsys, "rig", "check", "--rig", rig)
    assert code == 2 and one_line(err) == (f"ruanvision: error: {rig}: arrays or tables nested too "
                                           "deeply to read: not a rig file")


def _png_claiming(path: Path, source: Path, width: int, height: int) -> Path:
    data = source.read_bytes()
    ihdr = struct.pack(">II", width, height) + data[24:29]
    path.write_bytes(data[:16] + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)) + data[33:])
    return path


def _jpeg_claiming(path: Path, width: int, height: int) -> Path:
    _, buf = cv2.imencode(".jpg", np.zeros((720, 1280, 3), np.uint8))
    data = bytearray(buf.tobytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = struct.pack(">HH", height, width)
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize("kind", ["png", "jpeg"])
def test_an_image_whose_header_claims_60000x60000_is_refused_before_decoding(
        tmp_path, capsys, views, monkeypatch, kind):
    image = (_png_claiming(tmp_path / "huge.png", views["front"], 60000, 60000) if kind == "png"
             else _jpeg_claiming(tmp_path / "huge.jpg", 60000, 60000))

    def no_decoding(*args: object, **kwargs: object) -> None:
        raise AssertionError("decoded an image whose header is over the limit")

    monkeypatch.setattr(cv2, "imdecode", no_decoding)
    code, _, err = run(capsys, "track", "--image", f"front={image}", "--image", f"side={views['side']}")
    assert code == 2
    assert f"{image}: the {kind.upper()} header says 60000x60000 pixels, more than the 50-megapixel" \
        in one_line(err)


def test_an_image_of_the_wrong_size_is_refused_from_its_header(tmp_path, capsys, views, monkeypatch):
    image = _png_claiming(tmp_path / "odd.png", views["front"], 1281, 720)
    monkeypatch.setattr(cv2, "imdecode", lambda *a, **k: pytest.fail("decoded it"))
    code, _, err = run(capsys, "track", "--image", f"front={image}", "--image", f"side={views['side']}")
    assert code == 2 and f"{image}: image is 1281x720, camera front is 1280x720" in one_line(err)


def test_a_2_gb_sparse_file_given_as_an_image_is_refused_unread(tmp_path, capsys, views):
    big = tmp_path / "big.png"
    with open(big, "wb") as fh:
        fh.truncate(2 * 1024**3)
    t0 = time.monotonic()
    code, _, err = run(capsys, "track", "--image", f"front={big}", "--image", f"side={views['side']}")
    assert code == 2 and f"{big}: 2.1 GB is over the 250.0 MB limit for image files" in one_line(err)
    assert time.monotonic() - t0 < 5.0


# -- defect 7: non-regular files --------------------------------------------------------

def test_a_fifo_given_as_an_image_is_refused_without_blocking(tmp_path, capsys, views):
    fifo = tmp_path / "front.png"
    os.mkfifo(fifo)
    code = call_with_timeout(["track", "--image", f"front={fifo}", "--image", f"side={views['side']}"], fifo)
    err = capsys.readouterr().err
    assert code == 2
    assert f"{fifo}: is a FIFO (named pipe), not a regular file: give the image file itself" in one_line(err)


def test_a_fifo_given_as_a_rig_file_is_refused_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "rig.toml"
    os.mkfifo(fifo)
    code = call_with_timeout(["rig", "check", "--rig", str(fifo)], fifo)
    assert code == 2 and "is a FIFO (named pipe), not a regular file" in one_line(capsys.readouterr().err)


def test_a_character_device_given_as_an_image_is_refused_unopened(capsys, views):
    code, _, err = run(capsys, "track", "--image", "front=/dev/zero", "--image", f"side={views['side']}")
    assert code == 2 and "/dev/zero: is a character device, not a regular file" in one_line(err)


# -- defect 10, the review part; RERUN=off; read-only folders ------------------------------

def test_review_of_a_100_byte_recording_names_the_users_file(tmp_path, capsys):
    stub = tmp_path / "stub.rrd"
    stub.write_bytes((EXAMPLE / "campaign.rrd").read_bytes()[:100])
    code, _, err = run(capsys, "review", "--summary", stub)
    line = one_line(err)
    assert code == 2 and line.startswith(f"ruanvision: error: {stub}") and "ruanvision-repair-" not in line


def test_a_recording_rerun_crashes_on_is_refused_not_an_abort(tmp_path):
    """One flipped bit in a chunk's schema makes Rerun's reader panic in a worker thread,
    which aborts the process (found by benchmarks/fuzz_inputs.py)."""
    data = bytearray((EXAMPLE / "campaign.rrd").read_bytes())
    data[325384] ^= 0x20
    bad = tmp_path / "flipped.rrd"
    bad.write_bytes(bytes(data))
    from ruanvision.review.rerun_tool import rerun_executable

    verify = subprocess.run([str(rerun_executable()), "rrd", "verify", str(bad)], capture_output=True,
                            env={**os.environ, "CI": "1"}, timeout=60)
    if verify.returncode in (0, 1):
        pytest.skip("this Rerun reads the flipped file without crashing")
    # In a child process: on main this aborted the interpreter (exit 134).
    done = subprocess.run([sys.executable, "-m", "ruanvision", "review", "--summary", str(bad)],
                          capture_output=True, text=True, timeout=120, cwd=REPO)
    assert done.returncode == 2, done.stderr[-2000:]
    assert one_line(done.stderr).startswith(f"ruanvision: error: {bad}: damaged: Rerun's reader "
                                            "crashes on it")


def test_a_step_record_of_the_wrong_shape_is_damage_not_a_traceback(tmp_path):
    from ruanvision.review.rrd import parse_step_record

    for text, what in (('{"index": 2, "config": "A/0"', "not valid JSON"), ("[1, 2, 3]", "no step index"),
                       ('{"index": "two", "config": "A/0"}', "no step index"),
                       ('{"index": 2, "config": "A/0", "repeat": null}', "repeat = None"),
                       ('{"index": 2, "config": "A/0", "summary": {"seg1": 3}}', "malformed marker"),
                       ('{"index": 2}', "no configuration")):
        with pytest.raises(RecordingError, match=rf"^x\.rrd: the record of step 2 .*{re.escape(what)}"):
            parse_step_record(text, Path("x.rrd"), 2)


def test_with_rerun_switched_off_a_campaign_refuses_to_run_without_its_recording(tmp_path, capsys,
                                                                                 monkeypatch):
    monkeypatch.setenv("RERUN", "off")
    folder = tmp_path / "c"
    code, out, err = run(capsys, "campaign", "--max-configs", "1", "--out", folder, "--no-progress")
    assert code == 2 and out == ""
    assert "RERUN=off is set in the environment, which switches the Rerun SDK off" in one_line(err)
    assert not folder.exists()


def test_with_rerun_switched_off_a_resume_leaves_the_recording_alone(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "example"
    shutil.copytree(EXAMPLE, folder)
    before = (folder / "campaign.rrd").read_bytes()
    monkeypatch.setenv("RERUN", "0")
    code, _, err = run(capsys, "campaign", "--resume", folder, "--no-progress")
    assert code == 2 and "RERUN=0 is set" in one_line(err)
    assert (folder / "campaign.rrd").read_bytes() == before


def test_with_rerun_switched_off_a_report_asks_for_no_recording(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("RERUN", "false")
    code, _, err = run(capsys, "report", EXAMPLE, EXAMPLE, "--out", tmp_path / "r")
    assert code == 2 and "or pass --no-recording" in one_line(err)


def test_resuming_a_read_only_campaign_folder_is_refused_before_anything_runs(tmp_path, capsys,
                                                                               monkeypatch):
    folder = tmp_path / "example"
    shutil.copytree(EXAMPLE, folder)
    real = os.access

    def read_only(path: object, mode: int, *args: object, **kwargs: object) -> bool:
        if mode & os.W_OK and str(path).startswith(str(folder)):
            return False  # what a non-root user sees in a folder of someone else's
        return real(path, mode, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "access", read_only)
    code, _, err = run(capsys, "campaign", "--resume", folder, "--no-progress")
    assert code == 2 and f"{folder}: not writable (permission denied): --resume" in one_line(err)


def test_a_file_the_system_refuses_is_one_line_not_a_traceback(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "example"
    shutil.copytree(EXAMPLE, folder)
    journal = folder / "journal.jsonl"
    real_open = open

    def refusing_open(file: object, *args: object, **kwargs: object) -> object:
        if str(file) == str(journal):
            raise PermissionError(13, "Permission denied", str(journal))
        return real_open(file, *args, **kwargs)  # type: ignore[call-overload]

    monkeypatch.setattr("builtins.open", refusing_open)
    code, _, err = run(capsys, "campaign", "--resume", folder, "--no-progress")
    assert code == 2 and one_line(err) == f"ruanvision: error: {journal}: Permission denied"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes to read-only folders anyway")
def test_a_really_read_only_campaign_folder_is_refused(tmp_path, capsys):
    folder = tmp_path / "example"
    shutil.copytree(EXAMPLE, folder)
    for p in (folder / "journal.jsonl", folder):
        p.chmod(0o555)
    try:
        code, _, err = run(capsys, "campaign", "--resume", folder, "--no-progress")
    finally:
        folder.chmod(0o755)
    assert code == 2 and "not writable (permission denied)" in one_line(err)


def test_a_damaged_kept_frame_names_the_step_and_camera(sim_rig):
    from ruanvision.review.reprocess import _decode

    _, buf = cv2.imencode(".jpg", np.zeros((720, 1280, 3), np.uint8))
    damaged = buf.tobytes()[:200] + bytes(len(buf) - 200)
    with pytest.raises(RecordingError, match=r"^x\.rrd: step 3, camera side, frame 1: .*damaged"):
        _decode(damaged, sim_rig, "side", "x.rrd: step 3, camera side, frame 1")
    _, buf = cv2.imencode(".jpg", np.zeros((720, 1281, 3), np.uint8))
    with pytest.raises(RecordingError, match=r"image is 1281x720, expected 1280x720"):
        _decode(buf.tobytes(), sim_rig, "side", "x.rrd: step 3, camera side, frame 1")


# -- defect 8: rig check judges the rig as a whole ------------------------------------------

SHORTENING = "spring_shortening_mm = [[0.47, 5.1, 0.73], [0.0, 10.12, 7.85]]"
SIDE_RVEC = "rvec = [-1.2091996, -1.2091996, -1.2091996]"
FRONT_K = "[[1500.0, 0.0, 640.0]"

ERRORS = [  # (what, old, new, key and start of the message)
    ("black ring", "color_rgb = [220, 40, 35]", "color_rgb = [0, 0, 0]",
     "markers[0].color_rgb: marker seg1: color_rgb [0, 0, 0] is too grey or too dark"),
    ("grey ring", "color_rgb = [220, 40, 35]", "color_rgb = [128, 128, 128]",
     "markers[0].color_rgb: marker seg1: color_rgb [128, 128, 128] is too grey"),
    ("white ring", "color_rgb = [220, 40, 35]", "color_rgb = [255, 255, 255]",
     "markers[0].color_rgb: marker seg1: color_rgb [255, 255, 255] is too grey"),
    ("two near-identical hues", "color_rgb = [30, 80, 225]", "color_rgb = [220, 42, 35]",
     "markers[1].color_rgb: marker 'seg2' [220, 42, 35] and marker 'seg1' [220, 40, 35] are too close"),
    ("[sim] shortening longer than the segment", SHORTENING,
     "spring_shortening_mm = [[100.0, 100.0, 100.0], [0.0, 10.12, 7.85]]",
     "sim.spring_shortening_mm: segment 1: two springs would shorten it by 200 mm"),
    ("both cameras at one pose", SIDE_RVEC, "rvec = [-1.5707963, 0.0, 0.0]",
     "cameras.side.tvec_mm: cameras front and side are at one place"),
    ("a camera that cannot see the robot", "tvec_mm = [0.0, -85.0, 460.0]", "tvec_mm = [0.0, -85.0, -460.0]",
     "cameras.front: camera front does not see the robot at rest"),
    ("a camera aimed beside the robot", "tvec_mm = [0.0, -85.0, 460.0]", "tvec_mm = [400.0, -85.0, 460.0]",
     "cameras.front: camera front does not see the robot at rest"),
    ("cx = -5000", FRONT_K, "[[1500.0, 0.0, -5000.0]",
     "cameras.front.K: principal point (-5000, 360) lies outside the 1280x720 image"),
    ("k1 = 1e6", "dist = [-0.09,", "dist = [1e6,", "cameras.front.dist: k1 = 1e+06 is beyond +-1000"),
    ("a distortion that folds on the robot", "dist = [-0.09,", "dist = [-60.0,",
     "cameras.front.dist: the distortion [-60.0, 0.06, 0.0004, -0.0003, 0.0] folds where"),
    ("200 mm diameter on 80 mm segments", "diameter_mm = 30.0", "diameter_mm = 200.0",
     "robot.diameter_mm: 200 mm is wider than the shortest segment is long (80 mm)"),
    ("spring angles [0, 0, 0]", "spring_angles_deg = [0.0, 120.0, 240.0]",
     "spring_angles_deg = [0.0, 0.0, 0.0]", "robot.spring_angles_deg: springs A and B are 0 degrees apart"),
    ("two markers at one place", 'name = "seg2"\nsegment = 2', 'name = "seg2"\nsegment = 1',
     "markers[1].at_mm: marker 'seg2' (segment 1, at 75 mm, 6 mm wide) overlaps marker 'seg1'"),
    ("skew in K", FRONT_K, "[[1500.0, 2.0, 640.0]",
     "cameras.front.K: K[0][1] (skew) is 2: OpenCV's camera model has no skew term"),
    ("a huge image size", "size_px = [1280, 720]", "size_px = [100000, 100000]",
     "cameras.front.size_px: each side 16 to 16384 pixels"),
    ("an absurd focal length", FRONT_K, "[[1e9, 0.0, 640.0]", "cameras.front.K: focal lengths"),
    ("a camera 1000 km away", "tvec_mm = [0.0, -85.0, 460.0]", "tvec_mm = [0.0, -85.0, 1e9]",
     "cameras.front.tvec_mm: must be at most 10000"),
    ("a trillion repeats", "[driver]", "[campaign]\nrepeats = 1000000000000\n\n[driver]",
     "campaign.repeats: must be at most 1000"),
    ("a heating time of 1e300 s", "[driver]", "[campaign]\nheat_min_s = 1e300\n\n[driver]",
     "campaign.heat_min_s: must be at most 600"),
    ("a billion fit iterations", "[tracker]\n", "[tracker]\nmax_iterations = 1000000000\n",
     "tracker.max_iterations: must be at most 1000"),
    ("a driver timeout of 1e300 s", "baudrate = 115200", "baudrate = 115200\ntimeout_s = 1e300",
     "driver.timeout_s: must be at most 60"),
    ("seven segments (7**7 configurations)", "segment_lengths_mm = [80.0, 80.0]",
     "segment_lengths_mm = [20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0]",
     "robot.segment_lengths_mm: at most 6 segments"),
    ("a newline in the port", 'port = "sim"', 'port = "sim\\n"', "driver.port: must not hold control"),
]


@pytest.mark.parametrize(("old", "new", "message"), [e[1:] for e in ERRORS], ids=[e[0] for e in ERRORS])
def test_rig_check_refuses_a_rig_that_cannot_work(tmp_path, capsys, sim_rig_text, old, new, message):
    rig = write(tmp_path, edit(sim_rig_text, old, new))
    code, out, err = run(capsys, "rig", "check", "--rig", rig)
    assert code == 2
    lines = err.strip().splitlines()
    assert "Traceback" not in err and lines[0].startswith(f"ruanvision: error: {rig}: {message}"), err
    code, out, err = run(capsys, "rig", "check", "--rig", rig, "--json")
    assert code == 2
    if out:  # judged as a whole (the rig loads): the findings are in the JSON too
        summary = json.loads(out)
        assert summary["ok"] is False and message.startswith(summary["errors"][0]["key"])
    # what rig check refuses, track and campaign refuse too
    code, _, err = run(capsys, "campaign", "--rig", rig, "--dry-run")
    assert code == 2 and err.startswith(f"ruanvision: error: {rig}: {message}"), err


WARNINGS = [
    ("a camera that loses the bent robot", "tvec_mm = [0.0, -85.0, 460.0]", "tvec_mm = [150.0, -85.0, 460.0]",
     "cameras.front: camera front loses part of the robot or its rings in 18 of 73 shapes"),
    ("close hues", "color_rgb = [30, 80, 225]", "color_rgb = [220, 70, 35]",
     "markers[1].color_rgb: marker 'seg2' [220, 70, 35] is close in hue to marker 'seg1'"),
    ("views 4 degrees apart", SIDE_RVEC + "\ntvec_mm = [0.0, -85.0, 460.0]",
     "rvec = [-1.5707963, 0.0, 0.0]\ntvec_mm = [-30.0, -85.0, 460.0]",
     "cameras.side.tvec_mm: cameras front and side see the robot's middle only"),
    ("springs on one side", "spring_angles_deg = [0.0, 120.0, 240.0]",
     "spring_angles_deg = [0.0, 40.0, 80.0]",
     "robot.spring_angles_deg: the springs [0.0, 40.0, 80.0] leave a 280 degree side with none"),
    ("a principal point far from the centre", FRONT_K, "[[1500.0, 0.0, 1100.0]",
     "cameras.front.K: principal point (1100, 360) is far from the centre"),
    ("a band across the segment's end", "at_mm = 75.0", "at_mm = 79.0",
     "markers[0].at_mm: band 'seg1' spans 76 to 82 mm of a 80 mm segment"),
    ("a heartbeat the watchdog outlasts", "baudrate = 115200", "baudrate = 115200\nheartbeat_s = 0.8",
     "driver.heartbeat_s: 0.8 s is not below half"),
]


@pytest.mark.parametrize(("old", "new", "message"), [w[1:] for w in WARNINGS], ids=[w[0] for w in WARNINGS])
def test_rig_check_warns_of_a_suspicious_rig_and_strict_refuses_it(tmp_path, capsys, sim_rig_text,
                                                                    old, new, message):
    rig = write(tmp_path, edit(sim_rig_text, old, new))
    code, out, err = run(capsys, "rig", "check", "--rig", rig)
    assert code == 0 and f"{rig}: ok (" in out
    assert f"ruanvision: warning: {rig}: {message}" in err and "error" not in err, err
    assert all(line.startswith("ruanvision: warning: ") for line in err.strip().splitlines())
    code, out, err = run(capsys, "rig", "check", "--rig", rig, "--strict")
    assert code == 2 and "which --strict counts as errors" in out


def test_the_shipped_rigs_and_the_spec_example_have_no_findings(capsys):
    rigs = [calibration_dir() / "ruan-sim.toml", calibration_dir() / "ruan-3seg-sim.toml"]
    if SPEC_EXAMPLE.is_file():
        rigs.append(SPEC_EXAMPLE)
    for rig in rigs:
        code, out, err = run(capsys, "rig", "check", "--rig", rig, "--strict")
        assert code == 0 and err == "" and out.startswith(f"{rig}: ok\n")
