"""Which band in which view is which marker: consistency across views.

A blob of a ring's colour is a ring only if the views agree on it. A lab's
backdrop has tape rolls, cables and labels in the rings' colours; a view on
its own cannot tell them from a ring, the views together can:

- **epipolar**: the candidates' centres in the chosen views triangulate to a
  point that projects back onto each of them (within a few pixels: the
  rectangle's centre is not exactly the image of the band's centre at a tilt);
- **size at depth**: each candidate's length along the band (its rectangle's,
  or its blob's where that is nearer) is the body's apparent diameter at the
  triangulated depth;
- **reach**: the point is where that marker can be, from the rig's geometry:
  no farther from the base than its arc length along the robot, not above
  the base;
- **order along the robot**: markers are no farther apart than the arc
  length between them (a chord is never longer than its arc).

Every combination of one candidate per view (two views at least) is a
*hypothesis* for a marker; those that pass the gates are ranked by how well
they pass, and one hypothesis per marker is chosen jointly for all markers
(a candidate serves one marker only; the order constraints hold between
them), finding as many markers, in as many views, as possible. A marker for
which another, distinct hypothesis would do as well is reported with its
alternatives, for the band fit to arbitrate (:class:`~ruanvision.tracking.Tracker`).

Positions in mm (world frame), images in distorted pixels.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._types import F64
from ..geometry.camera import Camera, triangulate
from .detect import BandDetection
from .model import MarkerModel

# Gates (see the module's docstring).
_EPIPOLAR_PX = 3.0  # plus _EPIPOLAR_FRACTION of the band's length in that view
_EPIPOLAR_FRACTION = 0.08
_SIZE_RATIO = 1.3  # the band's length over the body's apparent diameter, either way
_REACH_MM = 8.0  # slack on the reach and order constraints (shortening, calibration)
_KEEP = 6  # hypotheses kept per marker for the joint choice
_DISTINCT_MM = 2.0  # hypotheses placing a marker farther apart than this are alternatives


@dataclass(frozen=True, eq=False)
class Hypothesis:
    """One candidate band per camera (None where unused) for one marker."""

    picks: tuple[int | None, ...]  # per camera: index into that camera's candidates of the colour
    position_mm: F64  # (3,) the triangulated centres
    score: float  # sum of squared gate ratios: 0 is perfect, each gate passes below 1

    @property
    def n_views(self) -> int:
        return sum(p is not None for p in self.picks)


@dataclass(frozen=True)
class Association:
    """Per marker (rig order): the chosen hypothesis or None, the alternatives
    that would serve as well, and why a marker has none."""

    chosen: tuple[Hypothesis | None, ...]
    alternatives: tuple[tuple[Hypothesis, ...], ...]
    reasons: tuple[str, ...]  # "" where chosen


def _size_ratio(length_px: F64, expected_px: F64) -> F64:
    """log(length / expected) in units of log(_SIZE_RATIO): within +-1 passes (NaN
    where the length is unknown)."""
    with np.errstate(invalid="ignore"):
        return np.log(np.maximum(length_px, 1e-6) / np.maximum(expected_px, 1e-6)) / math.log(_SIZE_RATIO)


def hypotheses(cameras: Sequence[Camera], model: MarkerModel,
               candidates: Sequence[Sequence[BandDetection]]) -> tuple[list[Hypothesis], str]:
    """Every gated hypothesis for one marker, best first, and (when there is
    none) why: candidates per camera (of the marker's colour) -> hypotheses."""
    C = len(cameras)
    options: list[list[int | None]] = [[*range(len(c)), None] for c in candidates]
    combos = [p for p in itertools.product(*options) if sum(q is not None for q in p) >= 2]
    if not combos:
        return [], ""
    H = len(combos)
    centres = np.full((C, H, 2), np.nan)
    lengths = np.full((C, H), np.nan)
    blob_lengths = np.full((C, H), np.nan)
    cut = np.zeros((C, H), dtype=bool)
    for h, picks in enumerate(combos):
        for c, p in enumerate(picks):
            if p is not None:
                d = candidates[c][p]
                centres[c, h] = d.centre_px
                lengths[c, h] = d.length_px
                blob_lengths[c, h] = d.blob_length_px
                cut[c, h] = d.cut_out
    pos, _ = triangulate(cameras, centres)
    score = np.zeros(H)
    epi_ok = np.ones(H, dtype=bool)
    size_ok = np.ones(H, dtype=bool)
    for c, cam in enumerate(cameras):
        seen = np.isfinite(centres[c]).all(axis=1)
        if not seen.any():
            continue
        proj = cam.project(pos[seen])
        err = np.linalg.norm(proj - centres[c, seen], axis=1)
        # A band cut out of a blob it made with clutter may have lost an end:
        # its centre may be off by a quarter of its length, and it may look shorter.
        frac = np.where(cut[c, seen], _EPIPOLAR_FRACTION + 0.25, _EPIPOLAR_FRACTION)
        tol = _EPIPOLAR_PX + frac * lengths[c, seen]
        depth = cam.to_camera(pos[seen])[:, 2]
        expected = 2.0 * model.radius_mm * float(cam.K[0, 0]) / np.maximum(depth, 1e-6)
        ratio = _size_ratio(lengths[c, seen], expected)
        # A tilted band's rectangle is an ellipse fitted to the short arc it shows,
        # its length 0.8-1.3 times the blob's (1.31 times the body's size at that
        # depth on a Mitsuba scene, its blob 1.04): the nearer of the two counts.
        by_blob = _size_ratio(blob_lengths[c, seen], expected)
        ratio = np.where(np.abs(by_blob) < np.abs(ratio), by_blob, ratio)
        # (shorter by up to half for a cut-out band: ratio's log scale stretched below 1)
        ratio = np.where(cut[c, seen] & (ratio < 0), ratio * math.log(_SIZE_RATIO) / math.log(2.0), ratio)
        e_ok = np.isfinite(err) & (err <= tol) & (depth > 0)
        s_ok = np.isfinite(ratio) & (np.abs(ratio) <= 1.0)
        epi_ok[seen] &= e_ok
        size_ok[seen] &= s_ok
        score[seen] += np.where(e_ok, (err / tol) ** 2, np.inf) + np.where(s_ok, ratio**2, np.inf)
    finite = np.asarray(np.isfinite(pos).all(axis=1), dtype=bool)
    reach_ok = finite & (np.linalg.norm(np.where(finite[:, None], pos, 0.0), axis=1)
                         <= model.material_mm + _REACH_MM) & (np.nan_to_num(pos[:, 2], nan=-1e9)
                                                              >= -_REACH_MM)
    ok = finite & epi_ok & size_ok & reach_ok
    out = [Hypothesis(combos[h], pos[h].copy(), float(score[h])) for h in np.flatnonzero(ok)]
    # More views first, then the better score.
    out.sort(key=lambda hy: (-hy.n_views, hy.score))
    if out:
        return out, ""
    if not (finite & epi_ok).any():
        why = "the views' bands of its colour do not meet in space (no pair is on each other's " \
              "epipolar lines)"
    elif not (finite & epi_ok & size_ok).any():
        why = "the views' bands of its colour that meet in space are not the body's size at that depth"
    else:
        why = "the views' bands of its colour meet only where this marker cannot be (beyond its " \
              "reach from the base)"
    return [], why


def _within_picks(a: Hypothesis, h: Hypothesis) -> bool:
    """Whether every band ``a`` takes is the one ``h`` takes in that view."""
    return all(p is None or p == q for p, q in zip(a.picks, h.picks, strict=True))


def associate(cameras: Sequence[Camera], models: Sequence[MarkerModel],
              candidates: Sequence[Sequence[Sequence[BandDetection]]],
              colour_of: Sequence[int]) -> Association:
    """Choose one hypothesis per marker, jointly.

    candidates[c][g]: camera c's candidate bands of colour group g;
    colour_of[m]: marker m's group. The choice finds as many markers as
    possible, then uses as many views as possible, then has the least total
    score; a candidate serves one marker, and chosen markers keep the order
    constraints (chord no longer than arc, plus slack).
    """
    M = len(models)
    per: list[list[Hypothesis]] = []
    reasons: list[str] = []
    for m, model in enumerate(models):
        cands = [candidates[c][colour_of[m]] for c in range(len(cameras))]
        hyps, why = hypotheses(cameras, model, cands)
        per.append(hyps[:_KEEP])
        reasons.append(why)
    mats = np.array([m.material_mm for m in models])

    def compatible(m: int, h: Hypothesis, chosen: list[Hypothesis | None]) -> bool:
        for k, o in enumerate(chosen):
            if o is None:
                continue
            if colour_of[k] == colour_of[m] and any(
                    a is not None and a == b for a, b in zip(h.picks, o.picks, strict=True)):
                return False
            if np.linalg.norm(h.position_mm - o.position_mm) > abs(mats[m] - mats[k]) + _REACH_MM:
                return False
        return True

    best: list[Hypothesis | None] = [None] * M
    best_key = (-1, -1, -math.inf)
    current: list[Hypothesis | None] = [None] * M

    def key(sel: list[Hypothesis | None]) -> tuple[int, int, float]:
        found = [h for h in sel if h is not None]
        return (len(found), sum(h.n_views for h in found), -sum(h.score for h in found))

    def search(m: int) -> None:
        nonlocal best, best_key
        if m == M:
            k = key(current)
            if k > best_key:
                best_key, best = k, list(current)
            return
        # Bound: even finding every remaining marker cannot beat the best count.
        if sum(h is not None for h in current[:m]) + (M - m) < best_key[0]:
            return
        for h in per[m]:
            if compatible(m, h, current[:m]):
                current[m] = h
                search(m + 1)
                current[m] = None
        search(m + 1)

    search(0)
    alternatives: list[tuple[Hypothesis, ...]] = []
    for m in range(M):
        h = best[m]
        if h is None:
            alternatives.append(())
            if not reasons[m]:
                reasons[m] = ("its colour's bands that agree across the views all belong to other "
                              "markers" if per[m] else "")
            continue
        others = [*best[:m], None, *best[m + 1:]]
        # The chosen bands seen by fewer of the views are not another reading of
        # the marker (a view that spoils the fit is dropped there, Tracker._fit):
        # triangulated from two of three views, one Mitsuba band lay 3-5 mm from
        # where all three put it, and the marker was reported ambiguous.
        alts = tuple(a for a in per[m] if a is not h and a.n_views >= 2
                     and not _within_picks(a, h)
                     and np.linalg.norm(a.position_mm - h.position_mm) > _DISTINCT_MM
                     and compatible(m, a, others))
        alternatives.append(alts)
        reasons[m] = ""
    return Association(tuple(best), tuple(alternatives), tuple(reasons))
