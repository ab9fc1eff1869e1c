"""The simulated Ruǎn: spring states in, body shape out.

Physics, kept simple but not pure PCC (so that fitting PCC to it is a real test):

- Each spring's temperature follows a first-order response (``heat_tau_s`` on,
  ``cool_tau_s`` off); its contraction follows the temperature through the SMA's
  own transformation hysteresis (it contracts late when heating, relaxes late
  when cooling).
- A contracted spring bends its segment toward the spring's side and shortens
  it; springs differ in strength and direction, as on the real robot, and two
  together bend by their own gain on the vector sum. The curvature is uniform
  along the segment, or tapered (``bend_taper``: more of the bend near the
  base, as where the body creases).
- Gravity: the weight of the body below each point bends the body back toward
  the vertical, in proportion to its lever arm (so curvature is no longer
  uniform, and the upper segment carries the load of the lower ones).
- A small play (hysteresis) on each segment's bend, and a small seeded
  repeat-to-repeat scatter drawn at every change of the springs.

Times are seconds of simulated time (see :mod:`ruanvision.clock`).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .._types import F64
from ..configs import Configuration, all_configurations, check_mask
from ..geometry.pcc import arc_local, direction_deg, tilt_deg
from ..rig import Rig
from ..settings import SimSettings

#: Built-in spring tables (rows: segments base first; columns: springs A, B, C),
#: tuned (benchmarks/tune_sim.py) so the 49-configuration workspace of the
#: two-segment rig matches the paper's measured one (every figure within 1.5 %).
#: Unequal on purpose: the paper explains its asymmetric workspace by springs of
#: unequal force. The third row (not in the paper's campaign) is a plausible
#: third segment.
DEFAULT_SPRING_BEND_DEG: tuple[tuple[float, float, float], ...] = (
    (14.1, 21.79, 4.51),
    (36.11, 32.28, 33.78),
    (37.0, 41.5, 35.0),
)
DEFAULT_SPRING_SHORTENING_MM: tuple[tuple[float, float, float], ...] = (
    (0.47, 5.1, 0.73),
    (0.0, 10.12, 7.85),
    (8.0, 9.0, 7.5),
)
#: Turn of each spring's bending direction from where [robot] puts it (deg).
DEFAULT_SPRING_DIRECTION_OFFSET_DEG: tuple[tuple[float, float, float], ...] = (
    (-2.38, 6.28, 11.46),
    (-39.65, -14.05, -31.95),
    (0.0, 0.0, 0.0),
)
#: Gain of each pair (AB, BC, CA) of each segment on its springs' vector sum (the tuning
#: needs none: the pairs add as vectors, as the PCC model has them).
DEFAULT_SPRING_PAIR_GAIN: tuple[tuple[float, float, float], ...] = (
    (1.0, 1.0, 1.0),
    (1.0, 1.0, 1.0),
    (1.0, 1.0, 1.0),
)
#: Taper of each segment's spring bend (0: uniform; segment 2 bends mostly near its base).
DEFAULT_BEND_TAPER: tuple[float, ...] = (-0.12, 0.9, 0.0)

ELEMENTS_PER_SEGMENT = 16
# Normalised temperature u (0 ambient, 1 steady on) at which the SMA transforms:
# austenite start/finish on heating, martensite start/finish on cooling.
_AS, _AF = 0.35, 0.80
_MF, _MS = 0.10, 0.55


def _smoothstep(x: F64) -> F64:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _table(rows: tuple[tuple[float, ...], ...] | None,
           default: tuple[tuple[float, float, float], ...], n: int) -> F64:
    if rows is not None:
        return np.asarray(rows, dtype=np.float64)
    return np.asarray([default[min(k, len(default) - 1)] for k in range(n)], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Shape:
    """The body at one instant, as a chain of short constant-curvature elements.

    Material coordinate ``m`` is rest arc length from the base (mm); the body
    compresses uniformly within each segment, so a ring keeps its ``m``.
    """

    elem_pos: F64  # (E, 3) world position of each element's start
    elem_rot: F64  # (E, 3, 3) world rotation at each element's start (col 2 = tangent)
    elem_bend: F64  # (E, 2) bend vector within the element, its own frame, 1/mm
    elem_len: F64  # (E,) actual arc length
    elem_mat: F64  # (E + 1,) material coordinate of element boundaries
    segment_lengths_mm: F64  # (n,) actual lengths
    marker_positions_mm: F64  # (M, 3) truth
    marker_axes: F64  # (M, 3) truth, unit

    def at_material(self, m_mm: object) -> tuple[F64, F64]:
        """Positions (N, 3) and rotations (N, 3, 3) at material coordinates (N,)."""
        m = np.clip(np.asarray(m_mm, dtype=np.float64).reshape(-1), 0.0, self.elem_mat[-1])
        e = np.clip(np.searchsorted(self.elem_mat, m, side="right") - 1, 0, len(self.elem_len) - 1)
        frac = (m - self.elem_mat[e]) / (self.elem_mat[e + 1] - self.elem_mat[e])
        pos, rot = arc_local(self.elem_bend[e], frac * self.elem_len[e])
        R = self.elem_rot[e]
        return (np.einsum("nij,nj->ni", R, pos) + self.elem_pos[e],
                np.einsum("nij,njk->nik", R, rot))

    def base_arcs(self, n_segments: int) -> F64:
        """(n, 3) [kappa 1/mm, phi rad, s mm] of each segment: its elements' mean bend.

        Exactly the segment's PCC arc when gravity is off and the bend is not tapered
        (then every element has the same bend); the mean keeps the total bend.
        """
        per = len(self.elem_len) // n_segments
        b = self.elem_bend[:per * n_segments].reshape(n_segments, per, 2).mean(axis=1)
        return np.column_stack([np.hypot(b[:, 0], b[:, 1]), np.arctan2(b[:, 1], b[:, 0]),
                                self.segment_lengths_mm])

    @property
    def tip_mm(self) -> F64:
        return self.at_material([self.elem_mat[-1]])[0][0]

    def backbone(self, step_mm: float = 2.0) -> F64:
        """(P, 3) points along the backbone, base to tip."""
        n = max(2, math.ceil(self.elem_mat[-1] / step_mm))
        return self.at_material(np.linspace(0.0, self.elem_mat[-1], n + 1))[0]

    def truth(self, marker_names: Iterable[str]) -> dict[str, list[dict[str, object]]]:
        """Ground truth in the form ``ruanvision track --json`` prints per marker:
        ``{"markers": [{"name", "position_mm", "axis", "tilt_deg", "direction_deg"}]}``."""
        out = []
        tilts = tilt_deg(self.marker_axes)
        dirs = direction_deg(self.marker_axes)
        for i, name in enumerate(marker_names):
            out.append({"name": name, "position_mm": [float(v) for v in self.marker_positions_mm[i]],
                        "axis": [float(v) for v in self.marker_axes[i]],
                        "tilt_deg": float(tilts[i]), "direction_deg": float(dirs[i])})
        return {"markers": out}


class SimRobot:
    """The simulated robot of a rig. Thread-safe: the simulated driver switches
    springs from its own thread while cameras ask for shapes."""

    def __init__(self, rig: Rig, settings: SimSettings | None = None, seed: int | None = None):
        self.rig = rig
        self.settings = s = settings if settings is not None else rig.sim
        robot = rig.robot
        n = robot.n_segments
        self.n_segments = n
        self.rest_mm = np.asarray(robot.segment_lengths_mm, dtype=np.float64)
        self.bend_rad = np.radians(_table(s.spring_bend_deg, DEFAULT_SPRING_BEND_DEG, n))
        self.shortening_mm = _table(s.spring_shortening_mm, DEFAULT_SPRING_SHORTENING_MM, n)
        self.pair_gain = s.pair_gain * _table(s.spring_pair_gain, DEFAULT_SPRING_PAIR_GAIN, n)
        offsets = _table(s.spring_direction_offset_deg, DEFAULT_SPRING_DIRECTION_OFFSET_DEG, n)
        angles = np.radians([[robot.spring_angle_deg(k + 1, j) + offsets[k, j] for j in range(3)]
                             for k in range(n)])
        self.spring_dirs = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (n, 3, 2)
        self.taper = np.asarray(s.bend_taper if s.bend_taper is not None else
                                [DEFAULT_BEND_TAPER[min(k, len(DEFAULT_BEND_TAPER) - 1)]
                                 for k in range(n)], dtype=np.float64)
        self._rng = np.random.default_rng(s.seed if seed is None else seed)
        self._lock = threading.Lock()
        # Per spring: normalised temperature u, contraction x, at time self._t.
        self._t = 0.0
        self._u = np.zeros((n, 3))
        self._x = np.zeros((n, 3))
        self._on = np.zeros((n, 3))  # heating target (PWM duty) of each spring
        self._play = np.zeros((n, 2))  # hysteresis state: each segment's bend vector
        self._strength = np.ones((n, 3))
        self._scatter = np.zeros((n, 2))
        self._mask = 0
        m = rig.markers
        self._marker_mat = np.array([robot.segment_base_mm(mk.segment) + mk.at_mm for mk in m])

    # -- springs and heat ---------------------------------------------------
    @property
    def mask(self) -> int:
        return self._mask

    def set_springs(self, mask: int, t_s: float, duty: Iterable[float] | None = None) -> None:
        """Switch the springs at simulated time ``t_s``; ``duty`` (0-1) per spring in bit order."""
        check_mask(mask, self.n_segments)
        with self._lock:
            self._advance(t_s)
            bits = np.array([(mask >> i) & 1 for i in range(3 * self.n_segments)], dtype=float)
            d = np.ones_like(bits) if duty is None else np.clip(np.asarray(list(duty), float), 0, 1)
            if mask != self._mask:
                self._draw_scatter()
            self._on = (bits * d).reshape(self.n_segments, 3)
            self._mask = mask

    def _draw_scatter(self) -> None:
        s = self.settings
        self._strength = 1.0 + s.scatter_strength * self._rng.standard_normal(self._strength.shape)
        sd = math.radians(s.scatter_bend_deg) / self.rest_mm[:, None]
        self._scatter = sd * self._rng.standard_normal(self._scatter.shape)

    def _advance(self, t_s: float) -> None:
        """Advance temperatures and contractions to ``t_s`` (exact: u is monotone in between)."""
        if t_s < self._t - 1e-9:
            raise ValueError(f"simulated time went backwards: {t_s} < {self._t}")
        dt = max(0.0, t_s - self._t)
        if dt == 0.0:
            return
        s = self.settings
        heating = self._on > self._u
        tau = np.where(heating, s.heat_tau_s, s.cool_tau_s)
        u = self._on + (self._u - self._on) * np.exp(-dt / tau)
        x_heat = _smoothstep((u - _AS) / (_AF - _AS))
        x_cool = _smoothstep((u - _MF) / (_MS - _MF))
        self._x = np.where(heating, np.maximum(self._x, x_heat), np.minimum(self._x, x_cool))
        self._u = u
        self._t = t_s

    def contraction(self, t_s: float) -> F64:
        """(n, 3) contraction of every spring (0 relaxed, 1 fully contracted) at ``t_s``."""
        with self._lock:
            self._advance(t_s)
            return self._x.copy()

    def temperature(self, t_s: float) -> F64:
        """(n, 3) normalised temperature (0 ambient, 1 steady on)."""
        with self._lock:
            self._advance(t_s)
            return self._u.copy()

    # -- shape ----------------------------------------------------------------
    def shape(self, t_s: float) -> Shape:
        """The body at simulated time ``t_s`` (non-decreasing between calls)."""
        with self._lock:
            self._advance(t_s)
            return self._shape_from(self._x)

    def settled_shape(self, config: Configuration | str) -> Shape:
        """Fully contracted springs of ``config`` after settling (no timing), as a new repeat."""
        c = config if isinstance(config, Configuration) else Configuration.parse(
            config, self.n_segments)
        with self._lock:
            if c.mask != self._mask:
                self._draw_scatter()
                self._mask = c.mask
            bits = np.array(c.spring_vector(), dtype=float).reshape(self.n_segments, 3)
            self._x = bits.copy()
            self._u = bits.copy()
            self._on = bits.copy()
            return self._shape_from(bits)

    def _segment_bends(self, x: F64) -> tuple[F64, F64]:
        """Commanded bend vector (n, 2) 1/mm and actual lengths (n,) from contractions."""
        s = self.settings
        eff = x * self._strength  # (n, 3)
        bend = np.einsum("kj,kjd->kd", eff * self.bend_rad, self.spring_dirs)
        bend /= self.rest_mm[:, None]
        # Each pair's share is its weaker spring (a segment never has all three on).
        pairs = np.clip(np.minimum(eff, np.roll(eff, -1, axis=1)), 0.0, 1.0)  # (n, 3): AB, BC, CA
        bend *= np.clip(1.0 + ((self.pair_gain - 1.0) * pairs).sum(axis=1), 0.0, None)[:, None]
        bend += self._scatter
        lengths = self.rest_mm - (eff * self.shortening_mm).sum(axis=1)
        # Hysteresis: a vector play operator on each segment's bend.
        h = math.radians(s.hysteresis_bend_deg) / self.rest_mm
        d = bend - self._play
        dn = np.linalg.norm(d, axis=1)
        over = dn > h
        self._play[over] = bend[over] - (h[over] / dn[over])[:, None] * d[over]
        return self._play.copy(), lengths

    def _shape_from(self, x: F64) -> Shape:
        bend, lengths = self._segment_bends(x)
        return solve_shape(bend, lengths, self.rest_mm, self.settings, self._marker_mat,
                           taper=self.taper)

    # -- the workspace ------------------------------------------------------
    def workspace(self, configs: Iterable[Configuration] | None = None,
                  return_to_rest: bool = True) -> list[tuple[Configuration, Shape]]:
        """Settled shape of every configuration (all 7**n by default), as a sweep would see it."""
        out = []
        rest = Configuration.rest(self.n_segments)
        for c in configs if configs is not None else all_configurations(self.n_segments):
            out.append((c, self.settled_shape(c)))
            if return_to_rest:
                self.settled_shape(rest)
        return out


def solve_shape(bend: F64, lengths: F64, rest_mm: F64, settings: SimSettings,
                marker_mat: F64, elements: int = ELEMENTS_PER_SEGMENT,
                iterations: int = 40, taper: F64 | None = None) -> Shape:
    """Statics of the hanging body: spring bend plus gravity, by damped fixed point.

    bend: (n, 2) 1/mm per segment (in its base frame), the mean over the segment;
    lengths: (n,) actual mm; taper: (n,) the spring curvature runs linearly from
    1 + taper times the mean at the segment's base to 1 - taper at its end.
    """
    n = len(lengths)
    E = n * elements
    seg = np.repeat(np.arange(n), elements)
    ds = np.repeat(lengths / elements, elements)
    mat = np.concatenate([[0.0], np.cumsum(np.repeat(rest_mm / elements, elements))])
    # The spring bend is fixed in each segment's (torsion-free) frames; its profile
    # along the segment averages to 1, so the segment's total bend is the same.
    t = (np.tile(np.arange(elements), n) + 0.5) / elements
    profile = 1.0 + (np.zeros(n) if taper is None else np.asarray(taper))[seg] * (1.0 - 2.0 * t)
    spring_w = np.zeros((E, 3))
    spring_w[:, 0] = -bend[seg, 1] * profile
    spring_w[:, 1] = bend[seg, 0] * profile
    w = settings.weight_n_per_mm * ds  # (E,) weight of each element, N
    ei = settings.bending_stiffness_nmm2
    omega = spring_w.copy()
    pos = rot = None
    for _ in range(iterations):
        pos, rot, mid, mid_rot = _chain(omega, ds)
        if settings.weight_n_per_mm == 0 and settings.tip_load_n == 0:
            break
        # Moment of the weight below each element's midpoint about that midpoint.
        tip = pos[-1]
        load = np.concatenate([w, [settings.tip_load_n]])
        where = np.vstack([mid, tip])
        # Sum over everything distal of the midpoint: half of the element itself.
        cum_w = np.cumsum(load[::-1])[::-1]
        cum_x = np.cumsum((load[:, None] * where)[::-1], axis=0)[::-1]
        own = 0.5 * w
        W = cum_w[1:E + 1] + own
        SX = cum_x[1:E + 1] + own[:, None] * mid
        lever = SX / W[:, None] - mid  # (E, 3) centre of the distal weight, relative
        moment = np.stack([lever[:, 1] * W, -lever[:, 0] * W, np.zeros(E)], axis=1)
        local = np.einsum("eji,ej->ei", mid_rot, moment) / ei  # R^T M
        local[:, 2] = 0.0  # no torsion
        new = spring_w + local
        if np.max(np.abs(new - omega)) < 1e-10:
            omega = new
            break
        omega = 0.5 * omega + 0.5 * new
    pos, rot, _, _ = _chain(omega, ds)
    elem_bend = np.column_stack([omega[:, 1], -omega[:, 0]])
    shape = Shape(pos[:-1], rot[:-1], elem_bend, ds, mat, lengths.copy(),
                  np.zeros((len(marker_mat), 3)), np.zeros((len(marker_mat), 3)))
    mp, mr = shape.at_material(marker_mat)
    return Shape(shape.elem_pos, shape.elem_rot, elem_bend, ds, mat, lengths.copy(), mp,
                 mr[:, :, 2] / np.linalg.norm(mr[:, :, 2], axis=1, keepdims=True))


def _chain(omega: F64, ds: F64) -> tuple[F64, F64, F64, F64]:
    """Positions (E+1, 3) and rotations (E+1, 3, 3) at element boundaries; midpoints
    (E, 3) and rotations there (E, 3, 3)."""
    E = len(ds)
    b = np.column_stack([omega[:, 1], -omega[:, 0]])
    p_end, r_end = arc_local(b, ds)
    p_mid, r_mid = arc_local(b, ds / 2)
    pos = np.zeros((E + 1, 3))
    rot = np.zeros((E + 1, 3, 3))
    rot[0] = np.eye(3)
    for e in range(E):
        pos[e + 1] = pos[e] + rot[e] @ p_end[e]
        rot[e + 1] = rot[e] @ r_end[e]
    mid = pos[:-1] + np.einsum("eij,ej->ei", rot[:-1], p_mid)
    mid_rot = rot[:-1] @ r_mid
    return pos, rot, mid, mid_rot
