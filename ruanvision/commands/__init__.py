"""The subcommands of ``ruanvision``; each module exposes ``register(subparsers)``."""

from __future__ import annotations

import argparse
import contextlib
import difflib
import os
import signal
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import FrameType

from ..errors import InputError, RecordingError, RigFileError
from ..rig import calibration_dir, resolve_rig_path


def shipped_rig_names() -> list[str]:
    """The rig files shipped with ruanvision, by the names ``--rig`` takes (``ruan-sim``)."""
    try:
        folder = calibration_dir()
    except RigFileError:
        return []
    # The calibration folder also holds examples of other files (board poses).
    return sorted(p.stem for p in folder.glob("*.toml") if ".example" not in p.name)


def rig_argument(value: str) -> str:
    """``--rig``'s check: a bare name that is neither a file here nor a shipped rig is a usage
    mistake that lists the shipped rigs. Paths are checked when loaded (naming the file)."""
    path = Path(value)
    if path.parent != Path(".") or resolve_rig_path(value).is_file():
        return value
    names = shipped_rig_names()
    close = difflib.get_close_matches(path.stem, names, n=1)
    raise argparse.ArgumentTypeError(
        f"{value!r} is neither a rig file here nor a shipped rig"
        + (f"; did you mean {close[0]!r}?" if close else "")
        + (f" (shipped: {', '.join(names)})" if names else ""))


def add_rig_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--rig`` option every command that needs a rig shares."""
    parser.add_argument(
        "--rig", metavar="RIG", default=None, type=rig_argument,
        help="rig file (TOML), or the name of a shipped one such as ruan-3seg-sim "
             "(default: the simulated two-segment rig, calibration/ruan-sim.toml)")


def parse_assignments(items: Sequence[str], flag: str, *, key: str = "CAMERA", value: str = "VALUE",
                      example: str = "", names: Sequence[str] | None = None, rig_name: str = "",
                      strip: bool = False) -> dict[str, str]:
    """``NAME=VALUE`` flags (``["front=0", "side=/dev/video2"]``) -> ``{"front": "0", ...}``.

    One-line errors that name ``flag``: ``key=value`` is the expected form in
    messages (``example`` adds an instance), a name given twice is refused, and
    so (with ``names``) is a camera the rig does not have. ``strip`` trims
    spaces around the name and the value.
    """
    out: dict[str, str] = {}
    for item in items:
        name, sep, val = item.partition("=")
        if strip:
            name, val = name.strip(), val.strip()
        if not sep or not name or not val:
            hint = f", e.g. {flag} {example}" if example else ""
            raise InputError(f"{flag} {item!r}: expected {key}={value}{hint}")
        if name in out:
            raise InputError(f"{flag}: camera {name!r} is given twice")
        if names is not None and name not in names:
            raise InputError(f"{flag} {item!r}: no camera named {name!r} in rig {rig_name} "
                             f"(cameras: {', '.join(names)})")
        out[name] = val
    return out


FOURCC_HINT = ("expected a pixel format of four characters, e.g. YUYV or MJPG "
               "(`ruanvision cameras list` shows what a device accepts)")


def bad_fourcc(code: str) -> bool:
    """Whether a pixel format (``--camera-format NAME=FOURCC``'s) is not four printable ASCII characters."""
    return len(code) != 4 or not code.isascii() or not code.isprintable()


def camera_formats(items: Sequence[str], capture: Mapping[str, object], names: Sequence[str],
                   rig_name: str) -> dict[str, str]:
    """``--camera-format NAME=FOURCC`` flags -> ``{"front": "YUYV"}``: cameras of the rig, each
    with a ``--camera-device`` (``capture``); one-line errors that name the flag."""
    formats = parse_assignments(items, "--camera-format", value="FOURCC", example="front=YUYV",
                                names=names, rig_name=rig_name)
    for name, code in formats.items():
        if bad_fourcc(code):
            raise InputError(f"--camera-format {name}={code}: {FOURCC_HINT}")
        if name not in capture:
            raise InputError(f"--camera-format {name}={code}: camera {name!r} has no --camera-device")
    return formats


def device_spec(value: str) -> int | str:
    """A capture device as given on the command line: an integer index, or a path / URL."""
    return int(value) if value.isdigit() else value
class Stopped(Exception):
    """SIGTERM while a command serves until stopped: stop as Ctrl-C would."""


@contextlib.contextmanager
def stop_on_sigterm(raising: type[BaseException] = Stopped) -> Iterator[None]:
    """Within the block, SIGTERM raises ``raising`` (:class:`Stopped`, or a campaign's
    :class:`~ruanvision.campaign.runner.Terminated`): a clean stop, as after Ctrl-C."""
    def on_term(signum: int, frame: FrameType | None) -> None:
        raise raising()

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


#: System refusals a user can fix by naming another file or folder (exit 2); others
#: (a full disk, an I/O error) exit 1.
USER_OS_ERRORS = (PermissionError, FileNotFoundError, FileExistsError, NotADirectoryError,
                  IsADirectoryError)


def rerun_switched_off() -> bool:
    """Whether the ``RERUN`` environment variable turns the Rerun SDK off: then every
    recording stream silently writes nothing. The values are the SDK's own (checked on
    0.41: "0", "false", "off", any case)."""
    return os.environ.get("RERUN", "").lower() in ("0", "false", "off")


def require_recording(what: str, fix: str = "") -> None:
    """Raise :class:`RecordingError` when ``RERUN`` switches recordings off; ``what`` is the
    file that would be missing and why it matters, ``fix`` an alternative to offer."""
    if rerun_switched_off():
        value = os.environ.get("RERUN", "")
        raise RecordingError(f"RERUN={value} is set in the environment, which switches the Rerun SDK "
                             f"off: {what} would not be written; unset RERUN (or set RERUN=on)"
                             f"{fix} and run again")
