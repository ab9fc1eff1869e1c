"""The one exception tree of ruanvision.

Every error a user can cause is a :class:`RuanvisionError`; the CLI prints its
message as one line and exits with status 2. Library errors are wrapped with
``raise ... from exc`` so that the cause stays in the traceback for developers::

    RuanvisionError
    ├── RigFileError            a rig file is missing, unreadable or invalid
    ├── ConfigurationError      a configuration code or spring name is malformed
    │   └── UnsafeConfigurationError   all three springs of one segment
    ├── InputError              a user-supplied file or value is unusable
    ├── CameraError             a camera source failed to deliver a frame
    │   └── CameraStopped          a camera's stream ended (a replay ran out, a device unplugged)
    ├── TrackingError           the tracker could not run on its input
    ├── CalibrationError        a calibration cannot be computed from its views
    ├── DriverError             the SMA driver link
    │   ├── DriverTimeout          no answer within the timeout
    │   ├── DriverProtocolError    a malformed or unexpected reply
    │   ├── DriverRefused          the driver refused a command (device reply or host check)
    │   │   └── SpringCoolingDown     a spring is still in its cool-down
    │   └── DriverDisconnected     the port went away
    ├── CampaignError           a campaign cannot start or resume
    │   └── CampaignExists         the folder holds a campaign already
    ├── DatasetError            a dataset, matrix or prediction is unusable
    ├── RecordingError          a recording is missing, unreadable or lacks what is asked of it
    └── ViewerError             the Rerun viewer could not be started or driven
"""

from __future__ import annotations


class RuanvisionError(Exception):
    """Base of every error a user of ruanvision can cause or meet."""


class RigFileError(RuanvisionError):
    """A rig file is missing, unreadable or violates the rig-file contract."""


class ConfigurationError(RuanvisionError, ValueError):
    """A configuration code (``A/BC``), state or spring name is malformed."""


class UnsafeConfigurationError(ConfigurationError):
    """A configuration would heat all three springs of one segment."""


class InputError(RuanvisionError):
    """A user-supplied file or value cannot be used (missing image, bad size...)."""


class CameraError(RuanvisionError):
    """A camera source could not open or deliver a frame."""


class CameraStopped(CameraError):
    """A camera's stream ended: ``camera`` names it; ``finished`` when it ended by itself
    (a replay ran out), not by failing (a device unplugged)."""

    def __init__(self, message: str, camera: str, *, finished: bool = False) -> None:
        super().__init__(message)
        self.camera = camera
        self.finished = finished


class TrackingError(RuanvisionError):
    """The tracker could not run on its input (not: a ring was not found)."""


class CalibrationError(RuanvisionError):
    """A calibration cannot be computed from its input: no board found, too few
    views, views that leave most of the image uncovered, mismatched image sizes."""


class DriverError(RuanvisionError):
    """Any failure of the link to the SMA driver."""


class DriverTimeout(DriverError):
    """The driver did not answer within the timeout."""


class DriverProtocolError(DriverError):
    """The driver sent a malformed, corrupted or unexpected line."""


class DriverRefused(DriverError):
    """The driver refused a command: the device's error reply (``code`` is its
    error code, ``fields`` its KEY=VALUE details), or the host's own check of
    the same safety rule before sending (``code`` then says which rule)."""

    def __init__(self, message: str, code: str = "", fields: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.fields = dict(fields or {})


class SpringCoolingDown(DriverRefused):
    """A spring switched off less than the cool-down ago may not heat yet.

    ``springs`` names them (``('1A',)``); ``remaining_s`` is the longest wait,
    seconds of robot time (the clock the driver's spring timers run on).
    """

    def __init__(self, message: str, springs: tuple[str, ...], remaining_s: float,
                 fields: dict[str, str] | None = None) -> None:
        super().__init__(message, "COOLING", fields)
        self.springs = springs
        self.remaining_s = remaining_s


class DriverDisconnected(DriverError):
    """The serial port disappeared (cable pulled, device reset)."""


class CampaignError(RuanvisionError):
    """A campaign cannot start, continue or resume."""


class CampaignExists(CampaignError):
    """A new campaign (or a re-processed one) was to go into a folder that holds one."""

    def __init__(self, message: str, folder: object) -> None:
        super().__init__(message)
        self.folder = folder


class DatasetError(RuanvisionError):
    """A dataset, matrix or prediction file is missing or malformed."""


class RecordingError(RuanvisionError):
    """A ``.rrd`` recording is missing, not a recording, beyond repair, or lacks what is needed."""


class ViewerError(RuanvisionError):
    """The Rerun viewer (native, web or headless) could not start, bind its port, or answer."""
