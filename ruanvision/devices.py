"""Opening a rig's devices: its spring driver and cameras, real or simulated, on one clock.

The rig file's ``[driver]`` port says which driver: ``"sim"`` is the simulated
board on a pty (:mod:`ruanvision.sim.device`), anything else a serial device or
a pyserial URL (:mod:`ruanvision.hardware.driver`); the same serial client talks
to both. The simulated cameras show the simulated robot, so they need the
simulated driver; only that pair runs faster than real time.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from .campaign.session import Hardware
from .clock import Clock, SimClock, WallClock
from .errors import CampaignError
from .hardware import driver as serial_driver
from .hardware.cameras import CameraSource, FileCameras, OpenCVCameras
from .hardware.client import SerialDriver
from .hardware.streams import Stream, device_stream, file_stream, source_stream
from .rig import DriverSpec, Rig
from .sim.device import open_sim_driver
from .sim.firmware import DeviceLimits
from .sim.robot import SimRobot

SIM_PORT = "sim"


def open_driver(spec: DriverSpec, n_segments: int, *, robot: SimRobot | None = None,
                clock: Clock | None = None, device_limits: DeviceLimits | None = None) -> SerialDriver:
    """The driver at ``spec.port``: the simulated board (driving ``robot``'s springs, if
    given, with ``device_limits`` instead of the firmware's defaults) or the real one."""
    if spec.simulated:
        return open_sim_driver(spec, n_segments, robot=robot, clock=clock, limits=device_limits)
    return serial_driver.open_driver(spec, n_segments, clock=clock)


def expected_limits(port: str) -> tuple[float, float] | None:
    """(on-time limit s, cool-down s) a driver at ``port`` will report, where known before
    opening it: the simulated board holds the shipped firmware's defaults; a real board
    tells its own in the handshake (None here)."""
    if port != SIM_PORT:
        return None
    lim = DeviceLimits()
    return lim.max_on_ms / 1000.0, lim.cool_ms / 1000.0


def expected_pwm_and_on_time(port: str) -> tuple[int, float]:
    """(PWM-capable springs as a bitmask, on-time limit s) to plan a duty sweep with before
    the board's handshake: the simulated board's, or the shipped firmware's pin table and
    limit for a real port (the run checks the plan again against what the board reports)."""
    lim = DeviceLimits()
    return lim.pwm_mask, lim.max_on_ms / 1000.0


def open_campaign_hardware(rig: Rig, *, port: str, capture_devices: Mapping[str, int | str] | None = None,
                           replays: Mapping[str, str | Path] | None = None,
                           speed: float | None = None,
                           capture_formats: Mapping[str, str] | None = None) -> Hardware:
    """Driver, cameras, tracker and clock for a campaign on ``rig``.

    Cameras: ``capture_devices`` (camera name -> OpenCV index or path; the
    pixel formats of ``capture_formats`` asked of them, and refused unless
    given: the description journals what each delivers), else
    ``replays`` (camera name -> video or image folder), else the simulated
    cameras, which need ``port`` ``"sim"``. ``speed`` (robot seconds per wall
    second, default the rig's ``[campaign] sim_speed``) applies to the simulated
    rig only; everything else runs on the wall clock.
    """
    from .tracking import Tracker

    sim_driver = port == SIM_PORT
    sim_cameras = not capture_devices and not replays
    if sim_cameras and not sim_driver:
        raise CampaignError(f"the simulated cameras show the simulated robot, not the one on {port!r}")
    simulated = sim_driver and sim_cameras
    if speed is not None and speed != 1 and not simulated:
        raise CampaignError(f"speed {speed:g}: only the simulated rig (port 'sim', simulated cameras) "
                            "runs faster than real time")
    speed = (speed or rig.campaign.sim_speed) if simulated else 1.0
    clock: Clock = SimClock(speed) if simulated else WallClock()
    closers: list[Callable[[], None]] = []
    robot = SimRobot(rig) if sim_driver else None
    cam_desc: Any
    try:
        driver = open_driver(dataclasses.replace(rig.driver, port=port), rig.robot.n_segments,
                             robot=robot, clock=clock)
        closers.append(driver.close)
        cameras: CameraSource
        if robot is not None and sim_cameras:
            from .sim.cameras import SimCameraSource

            cameras = SimCameraSource(rig, robot, clock)
            cam_desc = "sim"
        elif capture_devices:
            live = OpenCVCameras(rig, capture_devices, clock=clock, formats=capture_formats)
            cameras = live
            cam_desc = {k: str(v) for k, v in capture_devices.items()}
        else:
            assert replays
            cameras = FileCameras(rig, replays, clock=clock)
            cam_desc = {"replay": [f"{k}={v}" for k, v in replays.items()]}
        closers.append(cameras.close)
        tracker = Tracker(rig)
    except BaseException:
        for fn in reversed(closers):
            fn()
        raise

    def close_all() -> None:
        for fn in reversed(closers):
            fn()

    description: dict[str, Any] = {"driver": port, "cameras": cam_desc, "speed": speed}
    if capture_devices:
        description["camera_formats"] = dict(live.formats)
    return Hardware(driver=driver, cameras=cameras, tracker=tracker, clock=clock,
                    description=description, close=close_all)


def open_preview_streams(rig: Rig, *, port: str, capture_devices: Mapping[str, int | str] | None = None,
                         replays: Mapping[str, str | Path] | None = None,
                         loop: bool = False,
                         capture_formats: Mapping[str, str] | None = None) -> tuple[list[Stream], str]:
    """Every camera of ``rig`` as a live stream (:mod:`ruanvision.hardware.streams`), and what
    they are, in words: ``capture_devices`` (camera -> index or path), else ``replays`` (camera
    -> video or image folder; ``loop`` starts them over), else the simulated cameras on the
    simulated robot at rest (``port`` must be ``"sim"``). Opens no driver: a preview only watches.
    """
    if not capture_devices and not replays:
        if port != SIM_PORT:
            raise CampaignError(f"the simulated cameras show the simulated robot, not the one on {port!r}: "
                                "give --camera-device NAME=DEV (or --replay NAME=PATH) for each camera, "
                                "or --port sim")
        from .sim.cameras import SimCameraSource

        source = SimCameraSource(rig, SimRobot(rig), WallClock())
        return [source_stream(source, "the simulated cameras")], "the simulated robot at rest"
    given = capture_devices or replays or {}
    missing = [n for n in rig.camera_names if n not in given]
    flag = "--camera-device" if capture_devices else "--replay"
    if missing:
        raise CampaignError(f"no {flag} for camera {missing[0]!r}: give one for each of "
                            f"{', '.join(rig.camera_names)}")
    streams: list[Stream] = []
    try:
        for cam in rig.cameras:
            if capture_devices:
                streams.append(device_stream(cam.name, capture_devices[cam.name], cam.size_px,
                                             (capture_formats or {}).get(cam.name, "")))
            else:
                assert replays
                streams.append(file_stream(cam.name, replays[cam.name], loop=loop))
    except BaseException:
        for s in streams:
            s.close()
        raise
    what = ", ".join(f"{s.names[0]}={s.what}" for s in streams)
    return streams, ("capture devices " if capture_devices else "replay of ") + what
