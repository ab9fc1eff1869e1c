"""`ruanvision cameras list` and `cameras preview`: the devices of a machine, the rig's cameras
live (simulated, replayed; to a file, to the web viewer), what the preview logs (read back from
the .rrd), and how it stops (Ctrl-C, a camera that runs out, a camera that stalls)."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from ruanvision.cli import main
from ruanvision.errors import CameraError, CameraStopped, RecordingError
from ruanvision.hardware import video_devices
from ruanvision.hardware.streams import Stream, StreamSet
from ruanvision.review.rrd import has_footer, iter_rows
from ruanvision.sim.render import SimCameras
from ruanvision.sim.robot import SimRobot

ENV = {**os.environ, "CI": "1"}


def write_video(path, images):
    h, w = images[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10, (w, h))
    assert out.isOpened()
    for img in images:
        out.write(img)
    out.release()


@pytest.fixture(scope="module")
def renders(sim_rig):
    """Frames of the simulated robot: at rest, and bent in A/0 (its truth too)."""
    robot = SimRobot(sim_rig)
    cams = SimCameras(sim_rig)
    out = {}
    for code in ("0/0", "A/0"):
        shape = robot.settled_shape(code)
        out[code] = (cams.render(shape), shape.truth(sim_rig.marker_names))
    return out


def rows(path, entity, *, footer=True):
    """The rows of ``entity``; ``footer=False`` for a file still being written (no footer yet)."""
    import warnings

    with warnings.catch_warnings():
        if not footer:
            warnings.filterwarnings("ignore", "RRD file has no footer")
        return [row for _, row in iter_rows(Path(path), entity)]


# -- cameras list ------------------------------------------------------------------

def test_list_says_when_there_is_no_camera(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(video_devices, "SYSFS", tmp_path / "video4linux")
    monkeypatch.setattr(sys, "platform", "linux")
    assert main(["cameras", "list"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("no capture devices: ") and "video4linux does not exist" in out
    assert main(["cameras", "list", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["devices"] == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="V4L2's sysfs is Linux's")
def test_list_reads_v4l2_names_and_what_opencv_gets(tmp_path, renders, monkeypatch, capsys):
    """A fake /sys/class/video4linux and /dev: video0 is a capture node (fed a video, as a
    device feeds frames), video1 the same camera's metadata node, video2 has no node."""
    sysfs, dev = tmp_path / "sys", tmp_path / "dev"
    for k, name in enumerate(("Lab Cam", "Lab Cam", "Gone Cam")):
        (sysfs / f"video{k}").mkdir(parents=True)
        (sysfs / f"video{k}" / "name").write_text(name + "\n")
        (sysfs / f"video{k}" / "index").write_text(f"{k % 2}\n")
    (sysfs / "v4l-subdev0").mkdir()  # not a camera
    dev.mkdir()
    frames = [renders["0/0"][0]["front"]] * 2
    write_video(tmp_path / "feed.avi", frames)
    (dev / "video0").symlink_to(tmp_path / "feed.avi")
    (dev / "video1").write_bytes(b"not a video")
    found, _ = video_devices.list_devices(sysfs=sysfs, dev=dev)
    assert [d.device for d in found] == [str(dev / f"video{k}") for k in range(3)]
    cam, meta, gone = found
    assert cam.opened and cam.name == "Lab Cam" and cam.size_px == (1280, 720) and cam.fourcc == "MJPG"
    assert (1280, 720) in cam.sizes_px and "MJPG" in cam.formats and cam.backend
    assert not meta.opened and "metadata" in meta.note
    assert not gone.opened and "does not exist" in gone.note
    monkeypatch.setattr(video_devices, "SYSFS", sysfs)
    monkeypatch.setattr(video_devices, "DEV", dev)
    assert main(["cameras", "list"]) == 0
    out = capsys.readouterr().out
    assert f'{dev / "video0"} "Lab Cam"' in out and "as opened: 1280x720 MJPG" in out
    assert f"--camera-device NAME={dev / 'video0'}" in out and "metadata" in out


def test_fourcc_text():
    assert video_devices.fourcc_text(cv2.VideoWriter.fourcc(*"YUYV")) == "YUYV"
    assert video_devices.fourcc_text(0.0) == ""


# -- streams ---------------------------------------------------------------------------

def _counting(name, n, *, live=False, fail=False, block=None):
    state = {"k": 0, "closed": False}

    def read():
        if block is not None and state["k"] == block[0]:
            block[1].wait()
        if live:
            time.sleep(0.01)  # a camera's frame rate
        if state["k"] >= n:
            if fail:
                raise CameraError(f"camera {name!r}: unplugged")
            return None
        state["k"] += 1
        return {name: np.full((2, 2, 3), state["k"], np.uint8)}

    def close():
        state["closed"] = True

    return Stream((name,), read, live=live, close=close, ended=lambda: f"{name} ran out after {n}"), state


def test_every_frame_of_a_replay_arrives_then_its_end_is_named():
    a, _ = _counting("front", 5)
    b, _ = _counting("side", 3)
    with StreamSet([a, b]) as cams:
        got = [cams.next() for _ in range(3)]
        with pytest.raises(CameraStopped, match="side ran out after 3") as stop:
            cams.next()
    assert [int(f.images["front"][0, 0, 0]) for f in got] == [1, 2, 3]
    assert [int(f.images["side"][0, 0, 0]) for f in got] == [1, 2, 3]
    assert stop.value.camera == "side" and stop.value.finished


def test_a_failing_camera_stops_the_set_named_and_not_finished():
    a, _ = _counting("front", 10**5, live=True)
    b, _ = _counting("side", 1, fail=True)
    with StreamSet([a, b]) as cams:
        cams.next()
        with pytest.raises(CameraStopped, match="'side': unplugged") as stop:
            cams.next()
    assert not stop.value.finished and stop.value.camera == "side"


def test_a_stalled_camera_is_named_once_then_its_return_too():
    go = threading.Event()
    a, _ = _counting("front", 10**5, live=True)
    b, b_state = _counting("side", 100, block=(1, go))
    said = []
    cams = StreamSet([a, b], stall_s=0.3, on_stall=lambda names, s: said.append(("stall", names, s)),
                     on_resume=lambda names: said.append(("back", names)))
    with cams:
        cams.next()  # both delivered once; side now hangs
        threading.Timer(1.0, go.set).start()
        t0 = time.monotonic()
        frames = cams.next()  # returns once side delivers again
        waited = time.monotonic() - t0
    assert 0.9 < waited < 5.0 and set(frames.images) == {"front", "side"}
    assert [s[:2] for s in said] == [("stall", ("side",)), ("back", ("side",))]
    assert 0.3 <= said[0][2] < 1.0  # the seconds it had been silent when named
    assert b_state["closed"]


def test_closing_leaves_a_read_stuck_in_its_driver_and_returns(monkeypatch):
    from ruanvision.hardware import streams

    monkeypatch.setattr(streams, "JOIN_TIMEOUT_S", 0.3)
    never = threading.Event()
    a, a_state = _counting("front", 10**5, live=True)
    b, b_state = _counting("side", 100, block=(0, never))
    cams = StreamSet([a, b], stall_s=60)
    cams.start()
    time.sleep(0.2)
    t0 = time.monotonic()
    cams.close()
    assert time.monotonic() - t0 < 2.0
    assert a_state["closed"] and not b_state["closed"]  # not released under its own reader
    never.set()


# -- preview: simulated, replayed ----------------------------------------------------

def test_preview_of_the_simulated_rig_logs_rings_positions_and_the_rest_check(tmp_path, capsys, sim_rig):
    out = tmp_path / "p.rrd"
    assert main(["cameras", "preview", "--frames", "3", "--fps", "0", "--save", str(out)]) == 0
    captured = capsys.readouterr()
    assert "the simulated robot at rest" in captured.out and f"wrote {out}" in captured.out
    assert "frame 1: rest pose ok" in captured.out and "preview stopped (after 3" in captured.err
    assert has_footer(out)
    for cam in sim_rig.camera_names:
        images = [r for r in rows(out, f"/world/cameras/{cam}/image") if "EncodedImage:blob" in r]
        assert [r["frame"] for r in images] == [0, 1, 2]
        rings = rows(out, f"/world/cameras/{cam}/image/rings")
        assert len(rings) == 3 and all(sorted(r["LineStrips2D:labels"]) == ["seg1", "seg2"] for r in rings)
        strip = np.asarray(rings[0]["LineStrips2D:strips"][0])
        assert strip.shape == (5, 2) and np.allclose(strip[0], strip[-1])  # a closed rectangle
        outlines = rows(out, f"/world/cameras/{cam}/image/outlines")
        assert len(outlines) == 3 and len(outlines[0]["LineStrips2D:strips"]) == 2
    markers = rows(out, "/world/markers")
    assert len(markers) == 3
    for r in markers:
        pos = dict(zip(r["Points3D:labels"], np.asarray(r["Points3D:positions"]), strict=True))
        assert np.linalg.norm(pos["seg1"] - [0, 0, 75]) < 0.3
        assert np.linalg.norm(pos["seg2"] - [0, 0, 155]) < 0.3
    errors = [r["Scalars:scalars"][0] for r in rows(out, "/plots/rest_error_mm/seg2") if "frame" in r]
    assert len(errors) == 3 and max(errors) < 0.3
    text = rows(out, "/rest_check")[-1]["TextDocument:text"][0]
    assert text.startswith("**ok** (tolerance 2 mm, 2 deg)") and "| seg2 | 0.0, 0.0, 155.0 | " in text
    assert rows(out, "/advice")[-1]["TextDocument:text"][0] == "every marker found"


def test_preview_of_a_replay_that_runs_out_checks_the_rest_pose(tmp_path, capsys, renders, sim_rig):
    """A bent robot replayed (front: three images, side: a video of two frames): the rest check
    says drift, and the preview stops cleanly when side runs out, naming it."""
    images, truth = renders["A/0"]
    (tmp_path / "front").mkdir()
    for k in range(3):
        cv2.imwrite(str(tmp_path / "front" / f"{k}.png"), images["front"])
    write_video(tmp_path / "side.avi", [images["side"]] * 2)
    out = tmp_path / "p.rrd"
    assert main(["cameras", "preview", "--replay", f"front={tmp_path / 'front'}", "--replay",
                 f"side={tmp_path / 'side.avi'}", "--fps", "0", "--save", str(out)]) == 0
    captured = capsys.readouterr()
    assert "replay of front=" in captured.out and "calibration drift? at rest" in captured.out
    assert "preview stopped (replay of camera 'side' ran out of video frames after 2)" in captured.err
    assert has_footer(out)
    assert [r["frame"] for r in rows(out, "/world/markers")] == [0, 1]
    tip = next(m for m in truth["markers"] if m["name"] == "seg2")["position_mm"]
    pos = dict(zip(rows(out, "/world/markers")[0]["Points3D:labels"],
                   np.asarray(rows(out, "/world/markers")[0]["Points3D:positions"]), strict=True))
    assert np.linalg.norm(pos["seg2"] - tip) < 1.0  # MJPEG frames for one camera
    assert rows(out, "/rest_check")[-1]["TextDocument:text"][0].startswith("**drifted**")
    errors = [r["Scalars:scalars"][0] for r in rows(out, "/plots/rest_error_mm/seg2") if "frame" in r]
    assert min(errors) > 20.0  # A/0 swings the tip tens of mm from rest
    logged = [r["TextLog:text"][0] for r in rows(out, "/log")]
    assert any("ran out" in t for t in logged)


def test_preview_gives_the_detectors_exposure_advice(tmp_path, capsys, renders):
    images, _ = renders["0/0"]
    for cam, img in images.items():
        (tmp_path / cam).mkdir()
        dark = (img.astype(np.float32) * (0.06 if cam == "side" else 1.0)).astype(np.uint8)
        cv2.imwrite(str(tmp_path / cam / "0.png"), dark)
    out = tmp_path / "p.rrd"
    assert main(["cameras", "preview", "--replay", f"front={tmp_path / 'front'}", "--replay",
                 f"side={tmp_path / 'side'}", "--loop", "--frames", "2", "--fps", "0",
                 "--save", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "frame 1: seg1 not found: not seen by camera side (" in printed and "nearly black" in printed
    assert "rest-pose check incomplete" in printed
    advice = rows(out, "/advice")
    assert len(advice) == 2  # --loop replayed the single images
    assert "**seg2**: not seen by camera side" in advice[-1]["TextDocument:text"][0]
    assert "the image is nearly black" in advice[-1]["TextDocument:text"][0]
    markers = rows(out, "/world/markers")
    assert all("Points3D:positions" not in r for r in markers)  # cleared: nothing found in 3-D


def test_preview_names_a_camera_that_stalls(tmp_path, capsys, monkeypatch, renders):
    """Side hangs after its first frame and comes back 1.5 s later: one warning naming it after
    --timeout, a line when it delivers again, both in the recording's log too."""
    from ruanvision import devices

    images, _ = renders["0/0"]
    go = threading.Event()
    k = {"side": 0}

    def side():
        k["side"] += 1
        if k["side"] == 2:
            threading.Timer(1.5, go.set).start()
            go.wait()
        return {"side": images["side"]}

    def front():
        time.sleep(0.02)
        return {"front": images["front"]}

    streams = [Stream(("front",), front, live=True, what="/dev/video0"),
               Stream(("side",), side, live=True, what="/dev/video2")]
    monkeypatch.setattr(devices, "open_preview_streams", lambda *a, **k: (streams, "two fakes"))
    out = tmp_path / "p.rrd"
    assert main(["cameras", "preview", "--timeout", "0.5", "--frames", "3", "--fps", "0",
                 "--save", str(out)]) == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if "warning" in line]
    assert len(warnings) == 1
    assert warnings[0].startswith("ruanvision: warning: camera 'side' has delivered no frame for 0.")
    assert "camera 'side' delivers frames again" in captured.out
    logged = {(r["TextLog:level"][0], r["TextLog:text"][0].split(" has ")[0]) for r in rows(out, "/log")}
    assert ("WARN", "camera 'side'") in logged


def test_a_capture_device_that_stops_ends_the_preview_with_status_1(tmp_path, capsys, renders):
    """Capture devices fed short videos (as a device is fed frames): when one stops delivering,
    the preview stops, names it, and exits 1 with the recording closed."""
    images, _ = renders["0/0"]
    for cam in images:
        write_video(tmp_path / f"{cam}.avi", [images[cam]] * 3)
    out = tmp_path / "p.rrd"
    code = main(["cameras", "preview", "--camera-device", f"front={tmp_path / 'front.avi'}",
                 "--camera-device", f"side={tmp_path / 'side.avi'}", "--fps", "0", "--save", str(out)])
    err = capsys.readouterr().err
    assert code == 1, err
    assert re.search(r"preview stopped \(camera '(front|side)' \(\S+\.avi\) stopped delivering frames", err)
    assert has_footer(out)


def test_a_pixel_format_the_device_does_not_give_is_refused_in_one_line(tmp_path, capsys, renders):
    """--camera-format, as a campaign's: the device is asked for it, and one that gives
    another (a video file gives its codec, MJPG) is refused, named, before anything streams."""
    images, _ = renders["0/0"]
    for cam in images:
        write_video(tmp_path / f"{cam}.avi", [images[cam]] * 3)
    out = tmp_path / "p.rrd"
    devices_argv = ["--camera-device", f"front={tmp_path / 'front.avi'}",
                    "--camera-device", f"side={tmp_path / 'side.avi'}"]
    code = main(["cameras", "preview", *devices_argv, "--camera-format", "side=YUYV", "--save", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert re.search(r"camera 'side': device '\S+side\.avi' gives MJPG, not YUYV, at 1280x720", err)
    assert not out.exists()
    # Asked for what it gives, it streams.
    code = main(["cameras", "preview", *devices_argv, "--camera-format", "side=MJPG", "--camera-format",
                 "front=MJPG", "--fps", "0", "--frames", "1", "--save", str(out)])
    assert code == 0, capsys.readouterr().err
    assert has_footer(out)


def test_preview_stops_cleanly_on_ctrl_c(tmp_path):
    out = tmp_path / "p.rrd"
    with subprocess.Popen([sys.executable, "-m", "ruanvision", "cameras", "preview", "--save", str(out)],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV) as proc:
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            try:
                if lines.get(timeout=1).startswith("frame 1:"):
                    break
            except queue.Empty:
                continue
        proc.send_signal(signal.SIGINT)
        err = proc.stderr.read()
        proc.wait(timeout=60)
    assert proc.returncode == 0, err
    assert "preview stopped (Ctrl-C)" in err and "Traceback" not in err
    assert has_footer(out) and len(rows(out, "/world/markers")) >= 1


def test_preview_in_the_web_viewer_streams_to_it(tmp_path):
    """--web serves the live stream on 127.0.0.1: a second rerun connected to it (as the browser's
    viewer connects) receives the frames; Ctrl-C stops the server."""
    from ruanvision.review.rerun_tool import RerunProcess, free_port, port_open

    with subprocess.Popen([sys.executable, "-m", "ruanvision", "cameras", "preview", "--web", "--frames", "2",
                           "--fps", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          env=ENV) as proc:
        url = proc.stdout.readline().strip()
        assert url.startswith("web viewer: open http://127.0.0.1:"), url
        page = url.split("open ", 1)[1]
        grpc = urllib.parse.unquote(page.split("url=", 1)[1])
        grpc_port = int(grpc.rsplit(":", 1)[1].split("/")[0])
        with urllib.request.urlopen(page, timeout=30) as resp:
            assert "connect-src 'self' http://127.0.0.1:" in resp.headers["Content-Security-Policy"]
        err_lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [err_lines.put(line) for line in proc.stderr], daemon=True).start()
        while "the viewer keeps the last frames" not in err_lines.get(timeout=90):
            pass  # --frames has ended the stream, not the server
        saved = tmp_path / "client.rrd"
        with RerunProcess(["--bind", "127.0.0.1", "--port", free_port(), "--save", saved, grpc],
                          what="a second viewer"):
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                with contextlib.suppress(RecordingError):  # read while it is written
                    if saved.exists() and len(rows(saved, "/world/markers", footer=False)) >= 2:
                        break
                time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    assert proc.returncode == 0
    assert len(rows(saved, "/world/markers", footer=False)) == 2  # the server kept the stream
    assert len(rows(saved, "/rest_check", footer=False)) == 2
    assert not port_open(grpc_port)


@pytest.mark.parametrize(("argv", "fragment"), [
    (["--loop"], "--loop goes with --replay"),
    (["--camera-device", "front=0", "--replay", "side=x"], "give one of them"),
    (["--frames", "0", "--save", "x.rrd"], "--frames must be at least 1"),
    (["--timeout", "0"], "--timeout must be positive"),
    (["--viewer-port", "9000", "--save", "x.rrd"], "--viewer-port goes with the viewer"),
    (["--web", "--save", "x.rrd"], "not allowed with argument"),
    (["--camera-format", "front=YUYV"], "--camera-format is asked of capture devices"),
])
def test_flag_mistakes(argv, fragment, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["cameras", "preview", *argv])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and fragment in err and err.count("\n") == 1


@pytest.mark.parametrize(("argv", "fragment"), [
    (["--replay", "top=x"], "no camera named 'top'"),
    (["--replay", "front={tmp}/nope", "--replay", "side={tmp}"], "no such file or folder (camera 'front')"),
    (["--replay", "front={tmp}"], "no --replay for camera 'side'"),
    (["--port", "/dev/ttyACM0", "--save", "{tmp}/p.rrd"], "give --camera-device NAME=DEV"),
    (["--camera-device", "front=/dev/nope", "--camera-device", "side=/dev/nope2"],
     "camera 'front': cannot open capture device '/dev/nope'"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, fragment):
    code = main(["cameras", "preview", *[a.replace("{tmp}", str(tmp_path)) for a in argv]])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and err.count("\n") == 1, err


def test_with_rerun_switched_off_the_preview_refuses(monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("RERUN", "off")
    assert main(["cameras", "preview", "--frames", "1", "--save", str(tmp_path / "p.rrd")]) == 2
    assert "RERUN=off is set in the environment" in capsys.readouterr().err
    assert not (tmp_path / "p.rrd").exists()


def test_without_a_display_the_window_says_what_to_do(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert main(["cameras", "preview", "--frames", "1"]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "use --web" in err and "--save FILE.rrd" in err
