"""Camera sources other than the simulated one: OpenCV capture (fed video files here, as a
capture device would be fed frames) and replay from folders or videos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ruanvision.commands import device_spec, parse_assignments
from ruanvision.errors import CameraError, InputError
from ruanvision.hardware.cameras import FileCameras, OpenCVCameras
from ruanvision.sim.render import SimCameras
from ruanvision.sim.robot import SimRobot


@pytest.fixture(scope="module")
def frames(sim_rig):
    robot = SimRobot(sim_rig)
    cams = SimCameras(sim_rig)
    return [cams.render(robot.settled_shape(c)) for c in ("0/0", "A/0", "0/BC")]


def write_video(path, images):
    h, w = images[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (w, h))
    assert out.isOpened()
    for img in images:
        out.write(img)
    out.release()


def test_opencv_capture_grabs_every_camera_together(tmp_path, sim_rig, frames):
    for name in sim_rig.camera_names:
        write_video(tmp_path / f"{name}.avi", [f[name] for f in frames] * 3)
    cams = OpenCVCameras(sim_rig, {n: str(tmp_path / f"{n}.avi") for n in sim_rig.camera_names},
                         stale_frames=0)
    try:
        got = [cams.grab() for _ in range(3)]
    finally:
        cams.close()
    for k, fr in enumerate(got):
        assert set(fr.images) == set(sim_rig.camera_names)
        for name, img in fr.images.items():
            assert img.shape == frames[k][name].shape
            assert np.abs(img.astype(int) - frames[k][name].astype(int)).mean() < 3.0  # MJPEG
    assert got[1].t_s >= got[0].t_s


def test_opencv_capture_drops_stale_frames(tmp_path, sim_rig, frames):
    for name in sim_rig.camera_names:
        write_video(tmp_path / f"{name}.avi", [f[name] for f in frames])
    cams = OpenCVCameras(sim_rig, {n: str(tmp_path / f"{n}.avi") for n in sim_rig.camera_names},
                         stale_frames=2)
    try:
        fr = cams.grab()  # two buffered frames dropped: the third is the one kept
        with pytest.raises(CameraError, match="no frame"):
            cams.grab()
    finally:
        cams.close()
    assert np.abs(fr.images["front"].astype(int) - frames[2]["front"].astype(int)).mean() < 3.0


def test_capture_errors_name_the_camera(tmp_path, sim_rig):
    with pytest.raises(CameraError, match="no capture device given for camera 'side'"):
        OpenCVCameras(sim_rig, {"front": 0})
    with pytest.raises(CameraError, match=r"camera 'front': cannot open capture device"):
        OpenCVCameras(sim_rig, {"front": str(tmp_path / "none.avi"), "side": str(tmp_path / "x.avi")})


def test_replay_from_folders_and_videos(tmp_path, sim_rig, frames):
    (tmp_path / "front").mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / "front" / f"{k:03d}.png"), f["front"])
    write_video(tmp_path / "side.avi", [f["side"] for f in frames])
    cams = FileCameras(sim_rig, {"front": tmp_path / "front", "side": tmp_path / "side.avi"})
    try:
        got = [cams.grab() for _ in range(3)]
        with pytest.raises(CameraError, match="ran out"):
            cams.grab()
    finally:
        cams.close()
    np.testing.assert_array_equal(got[1].images["front"], frames[1]["front"])


def test_replay_refuses_images_of_the_wrong_size(tmp_path, sim_rig):
    for name in sim_rig.camera_names:
        (tmp_path / name).mkdir()
        cv2.imwrite(str(tmp_path / name / "0.png"), np.zeros((100, 200, 3), np.uint8))
    cams = FileCameras(sim_rig, {n: tmp_path / n for n in sim_rig.camera_names})
    with pytest.raises(CameraError, match=r"gave a 200x100 image; the rig says 1280x720"):
        cams.grab()


def test_assignments():
    assert parse_assignments(["front=0", "side=/dev/video2"], "--camera-device") == {
        "front": "0", "side": "/dev/video2"}
    assert device_spec("0") == 0 and device_spec("/dev/video2") == "/dev/video2"
    with pytest.raises(InputError, match="expected CAMERA=VALUE"):
        parse_assignments(["front"], "--replay")
    with pytest.raises(InputError, match="given twice"):
        parse_assignments(["front=0", "front=1"], "--replay")
    with pytest.raises(InputError, match="no camera named 'top'"):
        parse_assignments(["top=0"], "--replay", names=("front", "side"), rig_name="r")


def test_a_pixel_format_is_asked_for_and_checked_and_journalled(tmp_path, sim_rig, frames):
    """--camera-format: each capture device is asked for its format before its size, and a
    device that gives another is refused with one line; what each delivers is recorded."""
    from ruanvision import devices

    for name in sim_rig.camera_names:
        write_video(tmp_path / f"{name}.avi", [f[name] for f in frames])
    paths = {n: str(tmp_path / f"{n}.avi") for n in sim_rig.camera_names}
    cams = OpenCVCameras(sim_rig, paths, formats={"front": "MJPG"})
    try:
        assert cams.formats == {"front": "MJPG", "side": "MJPG"}  # a video file keeps its codec
        assert set(cams.grab().images) == set(sim_rig.camera_names)
    finally:
        cams.close()
    with pytest.raises(CameraError, match=r"camera 'side': device '.*side\.avi' gives MJPG, not YUYV, at "
                                          r"1280x720 \(`ruanvision cameras list`"):
        OpenCVCameras(sim_rig, paths, formats={"side": "YUYV"})
    hw = devices.open_campaign_hardware(sim_rig, port="sim", capture_devices=paths)
    try:
        assert hw.description["camera_formats"] == {"front": "MJPG", "side": "MJPG"}
        assert hw.description["cameras"] == paths
    finally:
        hw.close()
    sim = devices.open_campaign_hardware(sim_rig, port="sim")
    try:
        assert "camera_formats" not in sim.description  # simulated cameras: no capture device
    finally:
        sim.close()
