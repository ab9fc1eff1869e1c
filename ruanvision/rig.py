"""The rig file: load, validate, defaults (``calibration/ruan-sim.toml`` is the reference).

A rig describes the robot, its ring markers, the calibrated cameras and the SMA
driver. Units are millimetres and degrees. World frame: origin at the centre of
the lower face of the base disc, +z down along the rest axis, right-handed.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import RigFileError
from .inputs import MAX_IMAGE_PIXELS, MAX_RIG_BYTES, read_regular_file
from .settings import CampaignSettings, DriverSettings, ModelSettings, SimSettings, TrackerSettings
from .tables import TableReader, load_section, toml_key

DEFAULT_RIG_NAME = "ruan-sim.toml"
_DIST_LENGTHS = (4, 5, 8, 12, 14)

#: Camera and marker names: they become file names (``frames/step-0003/front-0.jpg``),
#: Rerun entity paths and CSV columns, so only letters, digits, ``_`` and ``-``,
#: starting with a letter or a digit, at most 64 characters.
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
NAME_RULE = ("1 to 64 ASCII letters, digits, '_' or '-', starting with a letter or a digit "
             "(names become file names and recording paths)")

#: The simulated webcam's JPEG chroma samplings ([sim.render] jpeg_chroma).
JPEG_CHROMA = ("4:2:0", "4:2:2", "4:4:4")

# Limits on the rig's numbers beyond the contract's types: values past them are
# mistakes (a typo, a unit slip), not rigs, and some would overflow or hang later.
MAX_SEGMENTS = 6  # 7**6 = 117,649 configurations; 7**7 took 86 s and 0.6 GB to plan
MAX_MARKERS = 64
MAX_CAMERAS = 16
SEGMENT_LENGTH_MM = (1.0, 1000.0)
IMAGE_SIDE_PX = (16, 16384)
MAX_TVEC_MM = 10_000.0  # a camera within 10 m of the base
MAX_RVEC_RAD = 2.0 * math.pi  # a rotation vector's length is its angle
BAUDRATE = (50, 4_000_000)  # what pyserial and the OS accept on the boards in use
MIN_SPRING_GAP_DEG = 10.0
#: |coefficient| bounds in OpenCV's order k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tx ty:
#: radial terms up to 1000 (rational models of wide lenses reach tens), tangential
#: and thin-prism terms up to 1, the sensor tilt up to 0.5 rad.
DIST_LIMITS = (1000.0, 1000.0, 1.0, 1.0, 1000.0, 1000.0, 1000.0, 1000.0,
               1.0, 1.0, 1.0, 1.0, 0.5, 0.5)
DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "tx", "ty")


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
    data = read_regular_file(path, what="rig file", max_bytes=MAX_RIG_BYTES, error=RigFileError)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RigFileError(f"{where}: cannot read it as a rig file: not UTF-8 text "
                           f"(byte {exc.start})") from None
    return parse_rig(text, where)


def parse_rig(text: str, where: str = "<rig>") -> Rig:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigFileError(f"{where}: not valid TOML: {exc}") from exc
    except RecursionError:
        raise RigFileError(f"{where}: arrays or tables nested too deeply to read: not a rig "
                           "file") from None
    return rig_from_dict(data, where, text)


def rig_from_dict(data: dict[str, Any], where: str = "<rig>", text: str = "") -> Rig:
    top = TableReader(where, data)
    name = top.string("name")
    if len(name) > 200:
        top.fail("name", f"at most 200 characters, got {len(name)}")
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
    if len(lengths) > MAX_SEGMENTS:
        r.fail("segment_lengths_mm", f"at most {MAX_SEGMENTS} segments, got {len(lengths)}")
    lo, hi = SEGMENT_LENGTH_MM
    for v in lengths:
        if not lo <= v <= hi:
            r.fail("segment_lengths_mm", f"each length must be {lo:g} to {hi:g} mm, got {v:g}")
    diameter = r.number("diameter_mm", positive=True)
    if diameter > min(lengths):
        r.fail("diameter_mm", f"{diameter:g} mm is wider than the shortest segment is long "
                              f"({min(lengths):g} mm): such a segment cannot bend as a continuum "
                              "segment; diameter and lengths are both in mm")
    angles = r.numbers("spring_angles_deg", 3, minimum=-360.0, maximum=360.0)
    for i in range(3):
        for j in range(i + 1, 3):
            gap = abs((angles[i] - angles[j] + 180.0) % 360.0 - 180.0)
            if gap < MIN_SPRING_GAP_DEG:
                r.fail("spring_angles_deg",
                       f"springs {'ABC'[i]} and {'ABC'[j]} are {gap:g} degrees apart "
                       f"({list(angles)!r}): each spring needs its own side of the segment "
                       f"(at least {MIN_SPRING_GAP_DEG:g} degrees apart; usually 0, 120, 240)")
    phase = r.number("segment_phase_deg", minimum=-360.0, maximum=360.0)
    r.finish()
    return RobotSpec(lengths, diameter, (angles[0], angles[1], angles[2]), phase)


def check_name(reader: TableReader, key: str, name: str, what: str) -> None:
    """Camera and marker names: :data:`NAME_PATTERN`, or a RigFileError at ``key``."""
    if NAME_PATTERN.fullmatch(name) is None:
        reader.fail(key, f"{what} name {name!r} is not allowed: use {NAME_RULE}")


def _markers(top: TableReader, robot: RobotSpec) -> tuple[MarkerSpec, ...]:
    raw = top.raw("markers")
    if not isinstance(raw, list) or not raw:
        top.fail("markers", "expected one or more [[markers]] tables")
    if len(raw) > MAX_MARKERS:
        top.fail("markers", f"at most {MAX_MARKERS} markers, got {len(raw)}")
    out: list[MarkerSpec] = []
    for i, table in enumerate(raw):
        m = TableReader(top.where, table, f"markers[{i}]")
        name = m.raw("name")
        if not isinstance(name, str):
            m.fail("name", f"expected a string, got {name!r}")
        check_name(m, "name", name, "marker")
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
        if any(o.name.lower() == name.lower() for o in out):
            m.fail("name", f"marker name {name!r} is used twice (names must differ other than by case)")
        centre = robot.segment_base_mm(segment) + at
        for k, o in enumerate(out):
            other = robot.segment_base_mm(o.segment) + o.at_mm
            if abs(centre - other) < (width + o.width_mm) / 2.0:
                m.fail("at_mm", f"marker {name!r} (segment {segment}, at {at:g} mm, {width:g} mm wide) "
                                f"overlaps marker {o.name!r} (markers[{k}]: segment {o.segment}, at "
                                f"{o.at_mm:g} mm, {o.width_mm:g} mm wide): two bands cannot share a place")
        out.append(MarkerSpec(name, segment, at, width, (int(color[0]), int(color[1]), int(color[2]))))
    return tuple(out)


def _cameras(top: TableReader) -> tuple[CameraSpec, ...]:
    cams_reader = top.sub("cameras")
    assert cams_reader is not None
    names = list(cams_reader.table)
    if not 2 <= len(names) <= MAX_CAMERAS:
        cams_reader.fail("", f"expected two or more cameras (at most {MAX_CAMERAS}), got {len(names)}")
    out = []
    seen: dict[str, str] = {}
    for name in names:
        check_name(cams_reader, toml_key(name), name, "camera")
        if name.lower() in seen:
            cams_reader.fail(toml_key(name), f"camera name {name!r} differs from {seen[name.lower()]!r} only "
                                   "by case: their frame files would collide on some file systems")
        seen[name.lower()] = name
        c = cams_reader.sub(name)
        assert c is not None
        size = c.numbers("size_px", 2, positive=True)
        if not all(float(v).is_integer() for v in size):
            c.fail("size_px", f"expected [width, height] in whole pixels, got {list(size)!r}")
        lo, hi = IMAGE_SIDE_PX
        if not all(lo <= v <= hi for v in size) or size[0] * size[1] > MAX_IMAGE_PIXELS:
            c.fail("size_px", f"each side {lo} to {hi} pixels and at most {MAX_IMAGE_PIXELS / 1e6:g} "
                              f"megapixels in all, got {[int(v) for v in size]!r}")
        w, h = size
        K = c.matrix("K", 3, 3)
        if K[1][0] != 0 or K[2][0] != 0 or K[2][1] != 0 or K[2][2] != 1:
            c.fail("K", "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        fx, fy = K[0][0], K[1][1]
        f_lo, f_hi = 0.05 * max(w, h), 100.0 * max(w, h)
        if not (f_lo <= fx <= f_hi and f_lo <= fy <= f_hi):
            c.fail("K", f"focal lengths K[0][0] = {fx:g} and K[1][1] = {fy:g} pixels must be "
                        f"{f_lo:g} to {f_hi:g} (0.05 to 100 times the image's larger side)")
        if abs(K[0][1]) > 1e-6 * fx:
            c.fail("K", f"K[0][1] (skew) is {K[0][1]:g}: OpenCV's camera model has no skew term, so "
                        "it would be silently ignored; set it to 0 (and recalibrate if it is real)")
        cx, cy = K[0][2], K[1][2]
        if not (0.0 <= cx <= w and 0.0 <= cy <= h):
            c.fail("K", f"principal point ({cx:g}, {cy:g}) lies outside the {w:g}x{h:g} image: "
                        "K[0][2] and K[1][2] are pixels (usually near the image centre)")
        dist = c.numbers("dist", lengths=_DIST_LENGTHS)
        for k, v in enumerate(dist):
            if abs(v) > DIST_LIMITS[k]:
                c.fail("dist", f"{DIST_NAMES[k]} = {v:g} is beyond +-{DIST_LIMITS[k]:g}: not a lens "
                               "OpenCV's model can describe (coefficients in OpenCV's order: "
                               f"{' '.join(DIST_NAMES)})")
        rvec = c.numbers("rvec", 3)
        angle = math.sqrt(math.fsum(v * v for v in rvec)) if all(abs(v) < 1e6 for v in rvec) else math.inf
        if angle > MAX_RVEC_RAD + 1e-9:
            c.fail("rvec", f"a rotation vector's length is its angle in radians, at most 2 pi: got "
                           f"{list(rvec)!r}")
        tvec = c.numbers("tvec_mm", 3, minimum=-MAX_TVEC_MM, maximum=MAX_TVEC_MM)
        c.finish()
        out.append(CameraSpec(
            name=name, size_px=(int(size[0]), int(size[1])), K=K, dist=dist,
            rvec=(rvec[0], rvec[1], rvec[2]), tvec_mm=(tvec[0], tvec[1], tvec[2])))
    cams_reader.finish()
    return tuple(out)


def _driver(d: TableReader) -> DriverSpec:
    port = d.string("port")
    baud = d.raw("baudrate")
    if isinstance(baud, int) and not isinstance(baud, bool) and not BAUDRATE[0] <= baud <= BAUDRATE[1]:
        d.fail("baudrate", f"{baud!r} baud is outside {BAUDRATE[0]} to {BAUDRATE[1]}, what serial "
                           "ports accept (the shipped firmware speaks 115200)")
    baud = d.integer("baudrate")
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
    for k, row in enumerate(sim.spring_shortening_mm or ()):
        # Two springs at once shorten a segment most; silicone does not lose half its length.
        worst, rest = sum(sorted(row)[-2:]), robot.segment_lengths_mm[k]
        if worst > 0.5 * rest:
            top.fail("sim.spring_shortening_mm",
                     f"segment {k + 1}: two springs would shorten it by {worst:g} mm, more than half "
                     f"its length ({rest:g} mm); the values are millimetres")
    if math.fsum(v * v for v in sim.render.light_dir) < 1e-12:
        top.fail("sim.render.light_dir", "must not be the zero vector")
    if sim.render.jpeg_chroma not in JPEG_CHROMA:
        top.fail("sim.render.jpeg_chroma", f"expected one of {', '.join(repr(c) for c in JPEG_CHROMA)}, "
                                           f"got {sim.render.jpeg_chroma!r}")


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
