"""Judging a rig as a whole: will it work, and does it make sense?

:func:`ruanvision.rig.load_rig` checks each value on its own (types, shapes,
limits). This module looks at the values together and says, per finding, the
key path and what to do:

- **errors**, where the rig cannot work: marker colours the tracker cannot find
  or tell apart (it is asked, with its own rule), two cameras at one place (no
  baseline to triangulate), a camera that does not see the robot at rest, a lens
  distortion that folds where the robot is seen (pixels there cannot be turned
  back into rays);
- **warnings**, where it is suspicious: a camera that loses part of the reachable
  envelope, marker hues the tracker must narrow, views at a small angle, a
  principal point far from the centre, non-square pixels, a distortion that folds
  elsewhere in the image, springs that leave a side of the segment unreachable, a
  band crossing its segment's end or too small to be found, a stubby segment, a
  heartbeat too slow for the firmware's watchdog.

``ruanvision rig check`` prints them all; ``track`` and ``campaign`` refuse a rig
with errors (:func:`require_workable`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ._types import F64
from .errors import RigFileError, TrackingError
from .geometry.camera import Camera, cameras_from_rig
from .geometry.pcc import PccRobot, arc_local
from .predict import PccModel
from .rig import Rig
from .sim.robot import DEFAULT_SPRING_BEND_DEG
from .tracking.detect import colour_groups
from .tracking.model import marker_models

#: Two camera centres closer than this are one place: no baseline.
MIN_BASELINE_MM = 1.0
#: Views of the robot's middle closer than this angle triangulate depth poorly.
MIN_VIEW_ANGLE_DEG = 10.0
#: A pixel undistorted and distorted again must come back within this.
MAX_DISTORTION_ROUND_TRIP_PX = 0.5
#: Principal point farther from the image centre than this fraction of the size.
MAX_PRINCIPAL_OFFSET = 0.2
#: Bending directions tried per segment for the reachable envelope.
_ENVELOPE_DIRECTIONS = 24


@dataclass(frozen=True)
class Finding:
    """One judgement: ``severity`` "error" or "warning", the rig key path it is about."""

    severity: str
    key: str
    message: str

    def line(self, where: str) -> str:
        return f"{where}: {self.key}: {self.message}"

    def to_dict(self) -> dict[str, str]:
        return {"severity": self.severity, "key": self.key, "message": self.message}


def judge(rig: Rig) -> list[Finding]:
    """Every finding about ``rig``, errors first, each group in rig order."""
    cameras = cameras_from_rig(rig)
    env = envelope(rig)
    found = [*_colours(rig), *_robot(rig), *_driver(rig)]
    for cam in cameras:
        found += _intrinsics(cam) + _distortion(env, cam)
    found += _poses(rig, cameras)
    found += _visibility(rig, cameras, env)
    return sorted(found, key=lambda f: f.severity != "error")


def require_workable(rig: Rig) -> list[Finding]:
    """Raise :class:`RigFileError` with the first error of :func:`judge`; return the warnings."""
    found = judge(rig)
    errors = [f for f in found if f.severity == "error"]
    if errors:
        more = (f" ({len(errors) - 1} more: ruanvision rig check --rig {rig.source} lists them)"
                if len(errors) > 1 else "")
        raise RigFileError(errors[0].line(rig.source) + more)
    return found


# -- marker colours -------------------------------------------------------------

def _colours(rig: Rig) -> list[Finding]:
    models = marker_models(rig)
    settings = rig.tracker
    out: list[Finding] = []
    usable = []
    for i, model in enumerate(models):
        try:
            colour_groups([model], settings)
        except TrackingError as exc:
            out.append(Finding("error", f"markers[{i}].color_rgb",
                               f"{exc}; black, grey and white rings cannot be found: use a saturated "
                               "colour"))
            continue
        usable.append((i, model))
    for (_, a), (j, b) in itertools.combinations(usable, 2):
        if a.color_rgb == b.color_rgb:
            continue  # one colour, told apart by the order along the robot
        try:
            groups = colour_groups([a, b], settings)
        except TrackingError:
            out.append(Finding("error", f"markers[{j}].color_rgb",
                               f"marker {b.name!r} {list(b.color_rgb)!r} and marker {a.name!r} "
                               f"{list(a.color_rgb)!r} are too close in hue for the tracker to tell "
                               "apart: give them hues farther apart (2 x tracker.hue_tolerance_deg = "
                               f"{2 * settings.hue_tolerance_deg:g} degrees keeps each hue its full window)"))
            continue
        widths = [sum(hi - lo + 1 for lo, hi in g.hue_ranges) * 2 for g in groups]
        if min(widths) < 2 * settings.hue_tolerance_deg - 2:
            out.append(Finding("warning", f"markers[{j}].color_rgb",
                               f"marker {b.name!r} {list(b.color_rgb)!r} is close in hue to marker "
                               f"{a.name!r} {list(a.color_rgb)!r}: the tracker narrows their hue "
                               f"windows to about {min(widths):g} degrees (tracker.hue_tolerance_deg "
                               f"is {settings.hue_tolerance_deg:g}), so lighting changes may lose them"))
    return out


# -- the robot and the driver ---------------------------------------------------------

def _robot(rig: Rig) -> list[Finding]:
    robot = rig.robot
    out: list[Finding] = []
    angles = sorted(a % 360.0 for a in robot.spring_angles_deg)
    gaps = [(angles[(k + 1) % 3] - angles[k]) % 360.0 for k in range(3)]
    if max(gaps) > 180.0:
        out.append(Finding("warning", "robot.spring_angles_deg",
                           f"the springs {list(robot.spring_angles_deg)!r} leave a {max(gaps):g} degree "
                           "side with none: the segment cannot bend toward it (usually 0, 120, 240)"))
    shortest = min(robot.segment_lengths_mm)
    if robot.diameter_mm > 0.6 * shortest:
        out.append(Finding("warning", "robot.diameter_mm",
                           f"{robot.diameter_mm:g} mm across on a {shortest:g} mm segment: a stubby "
                           "segment bends little and is far from constant curvature (Ruan: 30 on 80)"))
    for i, m in enumerate(rig.markers):
        length = robot.segment_lengths_mm[m.segment - 1]
        lo, hi = m.at_mm - m.width_mm / 2.0, m.at_mm + m.width_mm / 2.0
        if lo < 0.0 or hi > length:
            out.append(Finding("warning", f"markers[{i}].at_mm",
                               f"band {m.name!r} spans {lo:g} to {hi:g} mm of a {length:g} mm segment: "
                               "it crosses the segment's end, where the joint disc hides it"))
    return out


def _driver(rig: Rig) -> list[Finding]:
    heartbeat = rig.driver.settings.heartbeat_s
    if heartbeat >= 0.5:
        return [Finding("warning", "driver.heartbeat_s",
                        f"{heartbeat:g} s is not below half the shipped firmware's 1 s watchdog: "
                        "the board would switch the springs off between pings")]
    return []


# -- cameras ----------------------------------------------------------------------

def _intrinsics(cam: Camera) -> list[Finding]:
    key = f"cameras.{cam.name}"
    out: list[Finding] = []
    w, h = cam.size_px
    fx, fy = cam.K[0, 0], cam.K[1, 1]
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    if abs(cx - w / 2) > MAX_PRINCIPAL_OFFSET * w or abs(cy - h / 2) > MAX_PRINCIPAL_OFFSET * h:
        out.append(Finding("warning", f"{key}.K",
                           f"principal point ({cx:g}, {cy:g}) is far from the centre of the {w}x{h} "
                           "image: check that K is this camera's, at this resolution"))
    if not 0.9 <= fy / fx <= 1.1:
        out.append(Finding("warning", f"{key}.K",
                           f"fx = {fx:g} and fy = {fy:g} differ by more than 10 %: pixels are rarely "
                           "that far from square; check the calibration"))
    return out


def _distortion(env: Envelope, cam: Camera) -> list[Finding]:
    """Lens distortion that folds: an error where the robot is seen, a warning elsewhere."""
    if not np.any(cam.dist):
        return []
    key = f"cameras.{cam.name}.dist"
    rest = np.vstack([env.rest_backbone, env.rest_markers])
    depth = cam.to_camera(rest)[:, 2]
    px = cam.project(rest)
    seen = cam.in_image(px) & (depth > 0)
    if seen.any():
        ideal = cam.to_camera(rest[seen])[:, :2] / depth[seen, None]
        off = np.linalg.norm(cam.normalize(px[seen]) - ideal, axis=1) * cam.K[0, 0]
        off = np.where(np.isfinite(off), off, np.inf)
        if off.max() > MAX_DISTORTION_ROUND_TRIP_PX:
            k = int(np.argmax(off))
            return [Finding("error", key,
                            f"the distortion {[float(v) for v in cam.dist]!r} folds where camera "
                            f"{cam.name} sees the robot: the body at z = {rest[seen][k, 2]:.0f} mm "
                            f"projects to pixel ({px[seen][k, 0]:.0f}, {px[seen][k, 1]:.0f}), which "
                            f"maps back to another ray ({off[k]:.3g} px off); recalibrate")]
    worst, at = _distortion_round_trip(cam)
    if worst > MAX_DISTORTION_ROUND_TRIP_PX:
        return [Finding("warning", key,
                        f"the distortion {[float(v) for v in cam.dist]!r} folds within the image: "
                        f"pixel ({at[0]:.0f}, {at[1]:.0f}) does not map back to itself ({worst:.3g} px "
                        "off), so nothing seen there can be measured; recalibrate with views that "
                        "cover the corners")]
    return []


def _distortion_round_trip(cam: Camera) -> tuple[float, F64]:
    """Largest pixel error of undistort-then-distort over a grid of the image, and where."""
    w, h = cam.size_px
    gx, gy = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 19))
    px = np.column_stack([gx.ravel(), gy.ravel()])
    normal = cam.normalize(px)
    rays = np.column_stack([normal, np.ones(len(normal))])
    back, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist)
    err = np.linalg.norm(back.reshape(-1, 2) - px, axis=1)
    err = np.where(np.isfinite(err), err, np.inf)
    k = int(np.argmax(err))
    return float(err[k]), px[k]


def _poses(rig: Rig, cameras: Sequence[Camera]) -> list[Finding]:
    out: list[Finding] = []
    middle = np.array([0.0, 0.0, rig.robot.length_mm / 2.0])
    for a, b in itertools.combinations(cameras, 2):
        key = f"cameras.{b.name}.tvec_mm"
        baseline = float(np.linalg.norm(a.center_mm - b.center_mm))
        if baseline < MIN_BASELINE_MM:
            out.append(Finding("error", key,
                               f"cameras {a.name} and {b.name} are at one place ({baseline:.3g} mm apart, "
                               "centre = -R(rvec)^T tvec_mm): two views from one point cannot "
                               "triangulate; check rvec and tvec_mm of each"))
            continue
        ra, rb = middle - a.center_mm, middle - b.center_mm
        lengths = float(np.linalg.norm(ra) * np.linalg.norm(rb))
        if lengths < 1e-9:
            continue  # a camera inside the robot: the visibility check says so
        cos = float(ra @ rb) / lengths
        angle = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
        if angle < MIN_VIEW_ANGLE_DEG:
            out.append(Finding("warning", key,
                               f"cameras {a.name} and {b.name} see the robot's middle only {angle:.1f} "
                               f"degrees apart: depth along their views is poorly measured (the "
                               "stereo-plane set-up has them 90 degrees apart)"))
    return out


# -- what each camera sees ------------------------------------------------------------

def _largest_bends_rad(rig: Rig) -> F64:
    """(n,) a conservative largest bend angle of each segment: the larger of the simulated
    and the nominal model's spring bends, as much again for two springs where their
    directions add up to more than one."""
    n = rig.robot.n_segments
    sim_rows = rig.sim.spring_bend_deg or tuple(
        DEFAULT_SPRING_BEND_DEG[min(k, len(DEFAULT_SPRING_BEND_DEG) - 1)] for k in range(n))
    model = PccModel.from_rig(rig)
    single = np.maximum(np.max(np.asarray(sim_rows, dtype=float), axis=1),
                        np.max(np.asarray(model.bend_deg, dtype=float), axis=1))
    angles = np.radians(rig.robot.spring_angles_deg)
    pair_sum = max(abs(2.0 * math.cos((angles[i] - angles[j]) / 2.0))
                   for i, j in ((0, 1), (1, 2), (0, 2)))
    gain = max(rig.sim.pair_gain, model.pair_gain) * pair_sum
    return np.radians(single * max(1.0, gain))


@dataclass(frozen=True)
class Envelope:
    """The robot at rest and bent to a conservative reachable envelope, world mm.

    Shapes: every segment bent to its largest bend, all toward one of 24 directions,
    and (up to three segments) every mix of rest and the six spring directions per
    segment. Backbones (P, 3) and (S, P, 3); markers (M, 3) and (S, M, 3).
    """

    rest_backbone: F64
    rest_markers: F64
    backbones: F64
    markers: F64


def envelope(rig: Rig) -> Envelope:
    """The rest pose and the reachable envelope of ``rig`` (see :class:`Envelope`)."""
    lengths = np.asarray(rig.robot.segment_lengths_mm, dtype=float)
    n = len(lengths)
    kappa = _largest_bends_rad(rig) / lengths
    phis = 2.0 * np.pi * np.arange(_ENVELOPE_DIRECTIONS) / _ENVELOPE_DIRECTIONS
    shapes = [np.zeros((1, n, 2)),
              np.stack([np.cos(phis), np.sin(phis)], axis=-1)[:, None, :] * kappa[None, :, None]]
    if n <= 3:
        states = []
        for s in range(n):
            base = [math.radians(rig.robot.spring_angle_deg(s + 1, j)) for j in range(3)]
            dirs = base + [math.atan2(math.sin(a) + math.sin(b), math.cos(a) + math.cos(b))
                           for a, b in ((base[0], base[1]), (base[1], base[2]), (base[2], base[0]))]
            states.append([(0.0, 0.0)] + [(kappa[s] * math.cos(d), kappa[s] * math.sin(d)) for d in dirs])
        shapes.append(np.array(list(itertools.product(*states)), dtype=float))
    bend = np.concatenate(shapes)
    backbones = _backbones(bend, lengths)
    markers, _ = PccRobot.from_rig(rig).markers_from_bend(bend, np.broadcast_to(lengths, bend.shape[:2]))
    return Envelope(backbones[0], markers[0], backbones[1:], markers[1:])


def _backbones(bend_xy: F64, lengths_mm: F64, per_segment: int = 16) -> F64:
    """Backbone points of many shapes at once, base to tip, world frame.

    bend_xy (S, n, 2) 1/mm, lengths_mm (n,) -> (S, n * per_segment + 1, 3) mm.
    """
    S, n = bend_xy.shape[:2]
    R = np.broadcast_to(np.eye(3), (S, 3, 3)).copy()
    t = np.zeros((S, 3))
    points = [t[:, None, :]]
    for k in range(n):
        sig = np.linspace(0.0, lengths_mm[k], per_segment + 1)[1:]
        pos, _ = arc_local(np.repeat(bend_xy[:, k, None, :], per_segment, axis=1), sig[None, :])
        points.append(np.einsum("sij,spj->spi", R, pos) + t[:, None, :])
        end_pos, end_rot = arc_local(bend_xy[:, k], np.full(S, lengths_mm[k]))
        t = t + np.einsum("sij,sj->si", R, end_pos)
        R = R @ end_rot
    return np.concatenate(points, axis=1)


def _outside_px(cam: Camera, points_mm: F64, margin_mm: float = 0.0) -> F64:
    """(P,) how far each point's image (with ``margin_mm`` around it) falls outside the
    image, pixels; 0 inside, inf behind the camera."""
    depth = cam.to_camera(points_mm)[:, 2]
    px = cam.project(points_mm)
    w, h = cam.size_px
    with np.errstate(invalid="ignore", divide="ignore"):
        margin = cam.K[0, 0] * margin_mm / depth
        over = np.maximum.reduce([-0.5 - (px[:, 0] - margin), px[:, 0] + margin - (w - 0.5),
                                  -0.5 - (px[:, 1] - margin), px[:, 1] + margin - (h - 0.5),
                                  np.zeros(len(px))])
    return np.where((depth > 1e-6) & np.isfinite(over), over, np.inf)


def _shape_outside_px(cam: Camera, backbones: F64, markers: F64, band_mm: float) -> F64:
    """(S,) the worst of each shape: its backbone, and its bands with ``band_mm`` around them."""
    S = backbones.shape[0]
    body = _outside_px(cam, backbones.reshape(-1, 3)).reshape(S, -1).max(axis=1)
    bands = _outside_px(cam, markers.reshape(-1, 3), band_mm).reshape(S, -1).max(axis=1)
    return np.maximum(body, bands)


def _visibility(rig: Rig, cameras: Sequence[Camera], env: Envelope) -> list[Finding]:
    out: list[Finding] = []
    band = rig.robot.diameter_mm / 2.0 + max(m.width_mm for m in rig.markers) / 2.0
    for cam in cameras:
        key = f"cameras.{cam.name}"
        rest_out = _shape_outside_px(cam, env.rest_backbone[None], env.rest_markers[None], band)[0]
        if rest_out > 0:
            body = _outside_px(cam, env.rest_backbone)
            bad = env.rest_backbone[body > 0] if np.any(body > 0) else env.rest_markers
            where = "behind it" if math.isinf(rest_out) else f"outside its image by {rest_out:.0f} px"
            out.append(Finding("error", key,
                               f"camera {cam.name} does not see the robot at rest: the body or its "
                               f"rings from z = {bad[:, 2].min():.0f} to {bad[:, 2].max():.0f} mm fall "
                               f"{where} ({cam.size_px[0]}x{cam.size_px[1]}); check rvec and tvec_mm "
                               "(world-to-camera, as solvePnP gives them) and K"))
            continue
        worst = _shape_outside_px(cam, env.backbones, env.markers, band)
        lost = [float(v) for v in worst if v > 0]
        if lost:
            far = max(lost)
            how = "behind the camera" if math.isinf(far) else f"by up to {far:.0f} px"
            out.append(Finding("warning", key,
                               f"camera {cam.name} loses part of the robot or its rings in {len(lost)} "
                               f"of {len(worst)} shapes of its reachable envelope (the segments bent to "
                               f"their largest bends), {how}: those configurations may not be "
                               "measured; aim it at the robot's middle, move it back or use a wider lens"))
        for i, m in enumerate(rig.markers):
            depth = float(cam.to_camera(env.rest_markers[i][None, :])[0, 2])
            area = (cam.K[0, 0] / depth) * (cam.K[1, 1] / depth) * m.width_mm * rig.robot.diameter_mm
            if area < rig.tracker.min_area_px:
                out.append(Finding("warning", f"markers[{i}].width_mm",
                                   f"band {m.name!r} covers about {area:.0f} px in camera {cam.name}, "
                                   f"less than tracker.min_area_px ({rig.tracker.min_area_px:g}): it "
                                   "will not be found; widen it or bring the camera closer"))
    return out
