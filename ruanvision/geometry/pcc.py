"""Piecewise-constant-curvature kinematics (Webster & Jones 2010) and its inverse.

Each segment is a circular arc with curvature ``kappa`` (1/mm), bending plane
``phi`` (rad, about the segment base's z from its x toward its y) and arc
length ``s`` (mm). A segment's base frame is the previous segment's tip frame;
the transform ``Rz(phi) Ry(kappa s) Rz(-phi)`` has no torsion, so at rest every
frame is parallel to the world frame (+z down the robot's rest axis).

Internally the bend is written as the vector ``b = kappa (cos phi, sin phi)``,
which is smooth through ``kappa = 0`` where ``phi`` is undefined; every formula
here uses it so that straight segments need no special case.

A marker band centred ``at_mm`` from its segment's base (rest arc length) sits
at arc length ``at_mm * s / L``: a segment shortened by its springs is taken to
compress uniformly along its length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .._types import F64, Mask

#: Below this bend angle (kappa * s) a segment's bending plane is reported undefined.
DEFAULT_MIN_BEND_DEG = 1.0


def _skew(w: F64) -> F64:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(w.shape[:-1])
    return np.stack([
        np.stack([z, -w[..., 2], w[..., 1]], axis=-1),
        np.stack([w[..., 2], z, -w[..., 0]], axis=-1),
        np.stack([-w[..., 1], w[..., 0], z], axis=-1),
    ], axis=-2)


def arc_local(bend_xy: F64, sigma: F64) -> tuple[F64, F64]:
    """Pose at arc length ``sigma`` along an arc of bend vector ``bend_xy`` = kappa(cos, sin phi).

    bend_xy: (..., 2) 1/mm; sigma: (...) mm, broadcast together.
    Returns positions (..., 3) mm and rotations (..., 3, 3) in the arc's base frame.
    """
    b = np.asarray(bend_xy, dtype=np.float64)
    sg = np.asarray(sigma, dtype=np.float64)
    b, sg = np.broadcast_arrays(b, sg[..., None])
    sg = sg[..., 0]
    theta = np.hypot(b[..., 0], b[..., 1]) * sg
    sinc = np.sinc(theta / np.pi)  # sin(t)/t
    half = 0.5 * np.sinc(theta / (2 * np.pi)) ** 2  # (1 - cos t)/t^2
    pos = np.stack([b[..., 0] * sg**2 * half, b[..., 1] * sg**2 * half, sg * sinc], axis=-1)
    w = np.stack([-b[..., 1] * sg, b[..., 0] * sg, np.zeros_like(sg)], axis=-1)
    W = _skew(w)
    rot = np.eye(3) + sinc[..., None, None] * W + half[..., None, None] * (W @ W)
    return pos, rot


def arcs_to_bend(arcs: object) -> tuple[F64, F64]:
    """(n, 3) [kappa 1/mm, phi rad, s mm] -> bend vectors (n, 2) and lengths (n,)."""
    a = np.asarray(arcs, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"arcs: expected shape (n, 3) [kappa, phi, s], got {a.shape}")
    if np.any(a[:, 2] <= 0) or not np.isfinite(a).all():
        raise ValueError("arcs: arc lengths must be positive and every value finite")
    bend = a[:, :1] * np.column_stack([np.cos(a[:, 1]), np.sin(a[:, 1])])
    return bend, a[:, 2].copy()


def segment_frames(bend_xy: object, lengths_mm: object) -> F64:
    """Base frame of every segment and the tip frame: (n + 1, 4, 4), world frame."""
    b = np.asarray(bend_xy, dtype=np.float64).reshape(-1, 2)
    s = np.asarray(lengths_mm, dtype=np.float64).reshape(-1)
    pos, rot = arc_local(b, s)
    frames = np.tile(np.eye(4), (len(s) + 1, 1, 1))
    for k in range(len(s)):
        T = np.eye(4)
        T[:3, :3] = rot[k]
        T[:3, 3] = pos[k]
        frames[k + 1] = frames[k] @ T
    return frames


@dataclass(frozen=True)
class PccRobot:
    """The kinematic skeleton PCC needs: rest segment lengths and where the markers sit."""

    segment_lengths_mm: tuple[float, ...]
    marker_segments: tuple[int, ...]  # 1-based segment of each marker
    marker_at_mm: tuple[float, ...]  # rest arc length from the segment's base

    @classmethod
    def from_rig(cls, rig: object) -> PccRobot:
        return cls(tuple(rig.robot.segment_lengths_mm),  # type: ignore[attr-defined]
                   tuple(m.segment for m in rig.markers),  # type: ignore[attr-defined]
                   tuple(m.at_mm for m in rig.markers))  # type: ignore[attr-defined]

    @property
    def n_segments(self) -> int:
        return len(self.segment_lengths_mm)

    def markers_from_bend(self, bend_xy: object, lengths_mm: object) -> tuple[F64, F64]:
        """Marker positions and unit axes, world frame, of any number of robot shapes at once.

        bend_xy: (..., n, 2) 1/mm, lengths_mm: (..., n) mm -> positions (..., M, 3) mm and
        axes (..., M, 3); one shape is ``(n, 2), (n,) -> (M, 3), (M, 3)``. Vectorised over the
        leading dimensions because a fit evaluates a whole workspace hundreds of times.
        """
        b = np.asarray(bend_xy, dtype=np.float64)
        s = np.asarray(lengths_mm, dtype=np.float64)
        lead, n = s.shape[:-1], s.shape[-1]
        b, s = b.reshape(-1, n, 2), s.reshape(-1, n)
        C = len(s)
        p_end, r_end = arc_local(b, s)  # (C, n, 3), (C, n, 3, 3): each segment in its base frame
        R = np.broadcast_to(np.eye(3), (C, 3, 3)).copy()
        t = np.zeros((C, 3))
        base_R, base_t = [], []
        for k in range(n):
            base_R.append(R)
            base_t.append(t)
            t = t + np.einsum("cij,cj->ci", R, p_end[:, k])
            R = R @ r_end[:, k]
        BR, Bt = np.stack(base_R, axis=1), np.stack(base_t, axis=1)  # (C, n, 3, 3), (C, n, 3)
        seg = np.asarray(self.marker_segments) - 1
        rest = np.asarray(self.segment_lengths_mm)
        sigma = np.asarray(self.marker_at_mm) * s[:, seg] / rest[seg]
        p, r = arc_local(b[:, seg], sigma)
        pos = np.einsum("cmij,cmj->cmi", BR[:, seg], p) + Bt[:, seg]
        axis = np.einsum("cmij,cmj->cmi", BR[:, seg], r[..., :, 2])
        M = len(seg)
        return pos.reshape(*lead, M, 3), axis.reshape(*lead, M, 3)

    def markers(self, arcs: object) -> tuple[F64, F64]:
        """(n, 3) arcs [kappa, phi rad, s] -> marker positions and axes (M, 3), world."""
        bend, s = arcs_to_bend(arcs)
        return self.markers_from_bend(bend, s)


def backbone(arcs: object, step_mm: float = 2.0) -> tuple[F64, F64]:
    """Points along the backbone, base to tip: (P, 3) mm, and each point's 0-based segment."""
    bend, s = arcs_to_bend(arcs)
    frames = segment_frames(bend, s)
    pts, segs = [np.zeros((1, 3))], [np.zeros(1, dtype=np.int64)]
    for k in range(len(s)):
        n = max(2, math.ceil(s[k] / step_mm))
        sig = np.linspace(0.0, s[k], n + 1)[1:]
        p, _ = arc_local(np.repeat(bend[k : k + 1], n, axis=0), sig)
        pts.append(p @ frames[k, :3, :3].T + frames[k, :3, 3])
        segs.append(np.full(n, k, dtype=np.int64))
    return np.vstack(pts), np.concatenate(segs)


def _axes(axes: object) -> F64:
    a = np.asarray(axes, dtype=np.float64)
    if a.shape[-1:] != (3,):
        raise ValueError(f"axes: expected shape (..., 3), got {a.shape}")
    return a.reshape(1, 3) if a.ndim == 1 else a


def tilt_deg(axes: object) -> F64:
    """Angle (deg) between axes and the world +z (the rest direction): (..., 3) -> (...);
    one axis (3,) gives (1,). NaN where the axis is unknown.

    atan2 of the horizontal and vertical parts, never arccos of the vertical one: a
    cosine near 1 (a small tilt) loses its digits in arccos, by about 0.06 deg near
    rest for axes read back from a table with six significant digits.
    """
    a = _axes(axes)
    return np.degrees(np.arctan2(np.hypot(a[..., 0], a[..., 1]), a[..., 2]))


def direction_deg(axes: object) -> F64:
    """Bending direction atan2(uy, ux) in degrees: (..., 3) -> (...); one axis (3,) gives (1,)."""
    a = _axes(axes)
    return np.degrees(np.arctan2(a[..., 1], a[..., 0]))


# -- the inverse: arcParameters ---------------------------------------------

@dataclass(frozen=True)
class SegmentArc:
    """One segment's fitted arc. ``phi_deg`` is NaN when the plane is undefined."""

    segment: int
    kappa_per_mm: float
    phi_deg: float
    s_mm: float
    bend_deg: float  # kappa * s, the angle the segment turns through
    phi_defined: bool
    residual_mm: float  # RMS position misfit of this segment's markers
    note: str = ""

    @classmethod
    def from_bend(cls, segment: int, bend_xy: object, length_mm: float, *, residual_mm: float = math.nan,
                  min_bend_deg: float = DEFAULT_MIN_BEND_DEG) -> SegmentArc:
        """Segment ``segment`` (1-based) of bend vector ``bend_xy`` (2,) 1/mm and arc length
        ``length_mm``; its plane is undefined below ``min_bend_deg`` of bend, unknown (NaN)
        when the bend or the length is."""
        b = np.asarray(bend_xy, dtype=np.float64)
        if not (np.isfinite(b).all() and math.isfinite(length_mm)):
            return cls.unknown(segment)
        kappa = float(np.hypot(b[0], b[1]))
        bend_deg = math.degrees(kappa * length_mm)
        defined = bend_deg >= min_bend_deg
        phi = math.degrees(math.atan2(b[1], b[0])) if defined else math.nan
        note = "" if defined else (
            f"bend {bend_deg:.2f} deg is below {min_bend_deg:g} deg: bending plane undefined")
        return cls(segment, kappa, phi, float(length_mm), bend_deg, defined, residual_mm, note)

    @classmethod
    def unknown(cls, segment: int, note: str = "") -> SegmentArc:
        """A segment whose arc is not known: every number NaN, ``note`` says why."""
        return cls(segment, math.nan, math.nan, math.nan, math.nan, False, math.nan, note)

    @property
    def arc(self) -> tuple[float, float, float]:
        """(kappa, phi rad, s) with phi 0 where undefined: for forward kinematics only."""
        phi = 0.0 if not self.phi_defined else math.radians(self.phi_deg)
        return (self.kappa_per_mm, phi, self.s_mm)

    def to_dict(self) -> dict[str, object]:
        return {"segment": self.segment, "kappa_per_mm": self.kappa_per_mm,
                "phi_deg": self.phi_deg, "s_mm": self.s_mm, "bend_deg": self.bend_deg,
                "phi_defined": self.phi_defined, "residual_mm": self.residual_mm,
                "note": self.note}


@dataclass(frozen=True)
class ArcFit:
    segments: tuple[SegmentArc, ...]
    bend_xy: F64  # (n, 2) fitted bend vectors, 1/mm (NaN for unfitted segments)
    lengths_mm: F64  # (n,)
    residual_mm: float  # overall RMS position misfit
    axis_residual_deg: float  # overall RMS axis misfit

    @property
    def arcs(self) -> F64:
        """(n, 3) [kappa, phi rad (0 where undefined), s]."""
        return np.array([s.arc for s in self.segments])


def _closed_form(p_local: F64, u_local: F64 | None, at_ratio: float) -> tuple[F64, float]:
    """Bend vector and length of an arc from one marker seen in the segment's base frame."""
    chord = float(np.linalg.norm(p_local))
    if chord < 1e-9:  # a marker on its segment's base (a bad measurement): no arc to read
        return np.zeros(2), 0.0
    if u_local is not None and np.isfinite(u_local).all():
        u = u_local / np.linalg.norm(u_local)
        theta = math.acos(max(-1.0, min(1.0, u[2])))
        horiz = u[:2]
    else:
        # The chord of a circular arc makes half the bend angle with the base tangent.
        theta = 2.0 * math.acos(max(-1.0, min(1.0, p_local[2] / chord)))
        horiz = p_local[:2]
    hn = float(np.linalg.norm(horiz))
    direction = horiz / hn if hn > 1e-12 else np.array([1.0, 0.0])
    kappa = 2.0 * math.sin(theta / 2.0) / chord
    sigma = chord if theta < 1e-9 else theta / kappa
    return kappa * direction, sigma / at_ratio


def fit_arcs(robot: PccRobot, positions_mm: object, axes: object | None = None, *,
             axis_weight_mm: float = 50.0,
             min_bend_deg: float = DEFAULT_MIN_BEND_DEG) -> ArcFit:
    """Fit every segment's (kappa, phi, s) to measured markers (the paper's ``arcParameters``).

    positions_mm: (M, 3) world mm, axes: (M, 3) unit or None; NaN rows = not measured,
    in the order of ``robot``'s markers. Exact on PCC data. The axis residual is
    weighted so that 1 rad counts as ``axis_weight_mm`` millimetres. A segment
    with no measured marker (or whose base is unknown) is NaN with a note;
    ``phi_deg`` is NaN (``phi_defined`` False) when the bend is below ``min_bend_deg``.
    """
    P = np.asarray(positions_mm, dtype=np.float64).reshape(-1, 3)
    M = len(robot.marker_segments)
    if P.shape[0] != M:
        raise ValueError(f"positions_mm: expected ({M}, 3), got {P.shape}")
    U = (np.full_like(P, np.nan) if axes is None
         else np.asarray(axes, dtype=np.float64).reshape(-1, 3))
    if U.shape != P.shape:
        raise ValueError(f"axes: expected ({M}, 3), got {U.shape}")
    n = robot.n_segments
    seg = np.asarray(robot.marker_segments) - 1
    rest = np.asarray(robot.segment_lengths_mm, dtype=np.float64)
    have_pos: Mask = np.asarray(np.isfinite(P).all(axis=1))
    have_axis: Mask = np.isfinite(U).all(axis=1) & have_pos
    # The fit can only reach segments whose every predecessor has a marker.
    fitted: Mask = np.zeros(n, dtype=bool)
    for k in range(n):
        if not have_pos[seg == k].any() or (k > 0 and not fitted[k - 1]):
            break
        fitted[k] = True
    m_used: Mask = have_pos & fitted[seg]
    nf = int(fitted.sum())

    # Initial guess, segment by segment, from the most distal marker of each.
    bend0 = np.zeros((n, 2))
    len0 = rest.copy()
    for k in range(nf):
        frames = segment_frames(bend0[:k], len0[:k]) if k else np.eye(4)[None]
        T = frames[-1]
        idx = np.flatnonzero((seg == k) & have_pos)
        i = idx[np.argmax(np.asarray(robot.marker_at_mm)[idx])]
        p_l = T[:3, :3].T @ (P[i] - T[:3, 3])
        u_l = T[:3, :3].T @ U[i] if have_axis[i] else None
        bend0[k], len0[k] = _closed_form(p_l, u_l, robot.marker_at_mm[i] / rest[k])

    w_axis = axis_weight_mm

    def residuals(x: F64) -> F64:
        b = bend0.copy()
        s = len0.copy()
        b[:nf] = x[: 2 * nf].reshape(nf, 2)
        s[:nf] = x[2 * nf :]
        pos, ax = robot.markers_from_bend(b, s)
        r_pos = (pos - P)[m_used]
        r_ax = (ax - np.where(np.isfinite(U), U, 0.0))[have_axis & m_used] * w_axis
        return np.concatenate([r_pos.ravel(), r_ax.ravel()])

    bend, lengths = bend0.copy(), len0.copy()
    if nf:
        x0 = np.concatenate([bend0[:nf].ravel(), len0[:nf]])
        scale = np.concatenate([np.full(2 * nf, 1e-3), rest[:nf]])
        lower = np.concatenate([np.full(2 * nf, -np.inf), 0.05 * rest[:nf]])
        # The closed form is only a start: a marker at or beyond its segment's base
        # (a bad measurement) puts its length under the bound.
        x0 = np.maximum(x0, lower)
        sol = least_squares(residuals, x0, x_scale=scale, method="trf",
                            bounds=(lower, np.full(3 * nf, np.inf)),
                            xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=200)
        bend[:nf] = sol.x[: 2 * nf].reshape(nf, 2)
        lengths[:nf] = sol.x[2 * nf :]
    bend[nf:] = np.nan
    lengths[nf:] = np.nan

    pos_fit, ax_fit = (robot.markers_from_bend(np.nan_to_num(bend), np.where(
        np.isfinite(lengths), lengths, rest)))
    pos_err = np.linalg.norm(pos_fit - P, axis=1)
    ax_err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ax_fit, np.nan_to_num(U)),
                                          -1.0, 1.0)))
    segments = []
    for k in range(n):
        mine = m_used & (seg == k)
        if not fitted[k]:
            reason = (f"no measured marker on segment {k + 1}" if not have_pos[seg == k].any()
                      else f"segment {k}'s base is not known (no marker on a segment before it)")
            segments.append(SegmentArc.unknown(k + 1, reason))
            continue
        segments.append(SegmentArc.from_bend(k + 1, bend[k], lengths[k], min_bend_deg=min_bend_deg,
                                             residual_mm=float(np.sqrt(np.mean(pos_err[mine] ** 2)))))
    used_ax = have_axis & m_used
    return ArcFit(
        segments=tuple(segments), bend_xy=bend, lengths_mm=lengths,
        residual_mm=float(np.sqrt(np.mean(pos_err[m_used] ** 2))) if m_used.any() else math.nan,
        axis_residual_deg=float(np.sqrt(np.mean(ax_err[used_ax] ** 2))) if used_ax.any()
        else math.nan)
