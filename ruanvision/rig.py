"""The rig file: load, validate, defaults (``calibration/ruan-sim.toml`` is the reference).

A rig describes the robot, its ring markers, the calibrated cameras and the SMA
driver. Units are millimetres and degrees. World frame: origin at the centre of
the lower face of the base disc, +z down along the rest axis, right-handed.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import RigFileError
from .settings import CampaignSettings, DriverSettings, ModelSettings, SimSettings, TrackerSettings
from .tables import TableReader, load_section

DEFAULT_RIG_NAME = "ruan-sim.toml"
_DIST_LENGTHS = (4, 5, 8, 12, 14)


@dataclass(frozen=True)
class RobotSpec:
    """``[robot]``: segment lengths base to tip, body diameter, spring layout."""

    segment_lengths_mm: tuple[float, ...]
    diameter_mm: float
    spring_angles_deg: tuple[float, float, float]
    segment_phase_deg: float

    @property
    def n_segments(self) -> int:
        return len(self.segment_lengths_mm)

    @property
    def length_mm(self) -> float:
        return float(sum(self.segment_lengths_mm))

    def spring_angle_deg(self, segment: int, index: int) -> float:
        """Angle about +z (from +x toward +y) of spring ``index`` of 1-based ``segment``."""
        return self.spring_angles_deg[index] + (segment - 1) * self.segment_phase_deg

    def segment_base_mm(self, segment: int) -> float:
        """Rest arc length from the base of the robot to the base of ``segment``."""
        return float(sum(self.segment_lengths_mm[: segment - 1]))


@dataclass(frozen=True)
class MarkerSpec:
    """``[[markers]]``: a coloured ring centred ``at_mm`` from its segment's base."""

    name: str
    segment: int
    at_mm: float
    width_mm: float
    color_rgb: tuple[int, int, int]


@dataclass(frozen=True)
class CameraSpec:
    """``[cameras.NAME]``: OpenCV pinhole model; X_cam = R(rvec) X_world + tvec_mm."""

    name: str
    size_px: tuple[int, int]  # (width, height)
    K: tuple[tuple[float, ...], ...]  # 3x3
    dist: tuple[float, ...]
    rvec: tuple[float, float, float]
    tvec_mm: tuple[float, float, float]


@dataclass(frozen=True)
class DriverSpec:
    """``[driver]``: ``port`` is "sim", a device path or a pyserial URL; the
    optional keys (timeouts, heartbeat, duty...) are :class:`DriverSettings`."""

    port: str
    baudrate: int = 115200
    settings: DriverSettings = field(default_factory=DriverSettings)

    @property
    def simulated(self) -> bool:
        return self.port == "sim"


@dataclass(frozen=True)
class Rig:
    name: str
    robot: RobotSpec
    markers: tuple[MarkerSpec, ...]
    cameras: tuple[CameraSpec, ...]
    driver: DriverSpec
    sim: SimSettings = field(default_factory=SimSettings)
    campaign: CampaignSettings = field(default_factory=CampaignSettings)
    model: ModelSettings = field(default_factory=ModelSettings)
    tracker: TrackerSettings = field(default_factory=TrackerSettings)
    source: str = "<memory>"  # the file it was read from, for messages
    text: str = ""  # the file's text, copied into campaign journals

    def camera(self, name: str) -> CameraSpec:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise RigFileError(
            f"{self.source}: no camera named {name!r} (cameras: {', '.join(self.camera_names)})")

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def marker(self, name: str) -> MarkerSpec:
        for m in self.markers:
            if m.name == name:
                return m
        raise RigFileError(f"{self.source}: no marker named {name!r}")

    @property
    def marker_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.markers)

    @property
    def end_effector(self) -> str:
        """The marker taken as the end effector: the most distal one (segment, then at_mm)."""
        return max(self.markers, key=lambda m: (m.segment, m.at_mm)).name


# -- loading ---------------------------------------------------------------

def load_rig(path: str | Path) -> Rig:
    """Read and validate a rig file; any violation raises :class:`RigFileError`."""
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RigFileError(f"{where}: no such rig file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RigFileError(f"{where}: cannot read rig file: {exc}") from exc
    return parse_rig(text, where)


def parse_rig(text: str, where: str = "<rig>") -> Rig:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigFileError(f"{where}: not valid TOML: {exc}") from exc
    return rig_from_dict(data, where, text)


def rig_from_dict(data: dict[str, Any], where: str = "<rig>", text: str = "") -> Rig:
    top = TableReader(where, data)
    name = top.string("name")
    robot = _robot(top.sub("robot"))  # type: ignore[arg-type]
    markers = _markers(top, robot)
    cameras = _cameras(top)
    driver = _driver(top.sub("driver"))  # type: ignore[arg-type]
    sim = load_section(SimSettings, top.sub("sim", required=False))
    _check_sim(top, sim, robot)
    campaign = load_section(CampaignSettings, top.sub("campaign", required=False))
    if campaign.order not in ("listed", "shuffled"):
        top.fail("campaign.order", f"expected 'listed' or 'shuffled', got {campaign.order!r}")
    model = load_section(ModelSettings, top.sub("model", required=False))
    _check_model(top, model, robot)
    tracker = load_section(TrackerSettings, top.sub("tracker", required=False))
    top.finish()
    return Rig(name=name, robot=robot, markers=markers, cameras=cameras, driver=driver,
               sim=sim, campaign=campaign, model=model, tracker=tracker, source=where,
               text=text)


def _robot(r: TableReader) -> RobotSpec:
    lengths = r.numbers("segment_lengths_mm", positive=True)
    diameter = r.number("diameter_mm", positive=True)
    angles = r.numbers("spring_angles_deg", 3)
    phase = r.number("segment_phase_deg")
    r.finish()
    return RobotSpec(lengths, diameter, (angles[0], angles[1], angles[2]), phase)


def _markers(top: TableReader, robot: RobotSpec) -> tuple[MarkerSpec, ...]:
    raw = top.raw("markers")
    if not isinstance(raw, list) or not raw:
        top.fail("markers", "expected one or more [[markers]] tables")
    out: list[MarkerSpec] = []
    for i, table in enumerate(raw):
        m = TableReader(top.where, table, f"markers[{i}]")
        name = m.string("name")
        segment = m.integer("segment", minimum=1)
        if segment > robot.n_segments:
            m.fail("segment", f"the robot has {robot.n_segments} segment(s), got {segment!r}")
        length = robot.segment_lengths_mm[segment - 1]
        at = m.number("at_mm", minimum=0.0, maximum=length)
        width = m.number("width_mm", positive=True, maximum=length)
        color = m.numbers("color_rgb", 3, minimum=0, maximum=255)
        if not all(float(c).is_integer() for c in color):
            m.fail("color_rgb", f"expected three integers 0-255, got {list(color)!r}")
        m.finish()
        if any(o.name == name for o in out):
            m.fail("name", f"marker name {name!r} is used twice")
        out.append(MarkerSpec(name, segment, at, width, (int(color[0]), int(color[1]), int(color[2]))))
    return tuple(out)


def _cameras(top: TableReader) -> tuple[CameraSpec, ...]:
    cams_reader = top.sub("cameras")
    assert cams_reader is not None
    names = list(cams_reader.table)
    if len(names) < 2:
        cams_reader.fail("", f"expected two or more cameras, got {len(names)}")
    out = []
    for name in names:
        c = cams_reader.sub(name)
        assert c is not None
        size = c.numbers("size_px", 2, positive=True)
        if not all(float(v).is_integer() for v in size):
            c.fail("size_px", f"expected [width, height] in whole pixels, got {list(size)!r}")
        K = c.matrix("K", 3, 3)
        if K[0][0] <= 0 or K[1][1] <= 0:
            c.fail("K", "focal lengths K[0][0] and K[1][1] must be positive")
        if K[1][0] != 0 or K[2][0] != 0 or K[2][1] != 0 or K[2][2] != 1:
            c.fail("K", "expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        dist = c.numbers("dist", lengths=_DIST_LENGTHS)
        rvec = c.numbers("rvec", 3)
        tvec = c.numbers("tvec_mm", 3)
        c.finish()
        out.append(CameraSpec(
            name=name, size_px=(int(size[0]), int(size[1])), K=K, dist=dist,
            rvec=(rvec[0], rvec[1], rvec[2]), tvec_mm=(tvec[0], tvec[1], tvec[2])))
    cams_reader.finish()
    return tuple(out)


def _driver(d: TableReader) -> DriverSpec:
    port = d.string("port")
    baud = d.integer("baudrate", positive=True)
    settings = load_section(DriverSettings, d)  # the optional keys; finishes the table
    if settings.duty is not None and not 1 <= len(settings.duty) <= 12:
        d.fail("duty", f"expected one duty (0-1) per spring, got {len(settings.duty)}")
    return DriverSpec(port, baud, settings)


def _check_spring_rows(top: TableReader, table: str, section: object, keys: tuple[str, ...],
                       robot: RobotSpec) -> None:
    for key in keys:
        rows = getattr(section, key)
        if rows is None:
            continue
        if len(rows) != robot.n_segments or any(len(r) != 3 for r in rows):
            top.fail(f"{table}.{key}",
                     f"expected {robot.n_segments} rows (one per segment) of 3 numbers")


def _check_sim(top: TableReader, sim: SimSettings, robot: RobotSpec) -> None:
    _check_spring_rows(top, "sim", sim, ("spring_bend_deg", "spring_shortening_mm",
                                         "spring_direction_offset_deg", "spring_pair_gain"), robot)
    if sim.bend_taper is not None and len(sim.bend_taper) != robot.n_segments:
        top.fail("sim.bend_taper", f"expected {robot.n_segments} numbers (one per segment)")
    if math.fsum(v * v for v in sim.render.light_dir) < 1e-12:
        top.fail("sim.render.light_dir", "must not be the zero vector")


def _check_model(top: TableReader, model: ModelSettings, robot: RobotSpec) -> None:
    _check_spring_rows(top, "model", model, ("spring_bend_deg", "spring_shortening_mm",
                                             "spring_direction_offset_deg"), robot)
    if model.spring_shortening_mm is None:
        return
    for k, (row, rest) in enumerate(zip(model.spring_shortening_mm, robot.segment_lengths_mm,
                                        strict=True)):
        # Two springs at once is the most a segment shortens: it must keep a positive length.
        worst = sum(sorted(row)[-2:])
        if worst >= rest:
            top.fail("model.spring_shortening_mm",
                     f"segment {k + 1}: two springs would shorten it by {worst:g} mm, "
                     f"its whole length ({rest:g} mm)")


# -- where rigs live -------------------------------------------------------

def calibration_dir() -> Path:
    """The folder of shipped rig files: inside the installed package, else the source tree."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "calibration", here.parent / "calibration"):
        if (candidate / DEFAULT_RIG_NAME).is_file():
            return candidate
    raise RigFileError(f"the shipped rig files ({DEFAULT_RIG_NAME}) are not installed")


def default_rig_path() -> Path:
    return calibration_dir() / DEFAULT_RIG_NAME


def resolve_rig_path(arg: str | Path | None) -> Path:
    """``None`` -> the simulated default; a bare shipped name (``ruan-3seg-sim``) -> that file."""
    if arg is None:
        return default_rig_path()
    path = Path(arg)
    if path.exists() or path.parent != Path("."):
        return path
    for candidate in (path, path.with_suffix(".toml")):
        shipped = calibration_dir() / candidate.name
        if shipped.is_file():
            return shipped
    return path


def resolve_rig(arg: str | Path | None) -> Rig:
    return load_rig(resolve_rig_path(arg))
