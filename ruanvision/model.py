"""A learned model of the robot: spring duties -> marker poses and arcs, and back.

The forward map is three layers, each learned from the measured points of one or
more campaigns (a duty sweep's, or the 49 configurations at full power):

1. per spring, an *activation* (0 off, 1 as at full power) as a monotone function
   of its duty: the alloy's response to heating power is anything but linear (it
   hardly moves below a third of full power and is nearly done at three
   quarters). Each measured point's activations are the ones that best explain
   its markers under the PCC model of layer 2; an isotonic regression
   (scikit-learn) of them against the duty gives the curve;
2. the PCC model (:mod:`ruanvision.predict`) fitted to the points at full power,
   driven by the activations: it composes the segments as kinematics does, so it
   carries over to combinations of springs never measured together;
3. a Gaussian process (scikit-learn) on the activations for what PCC misses
   (gravity, the pairs' folding): the residual of every output.

Why a Gaussian process rather than the paper's MLP: a campaign gives tens to a
few hundred points, where a GP is the better regressor (smooth, few
hyperparameters fitted by marginal likelihood, a calibrated uncertainty, no
training schedule to tune, and exact to rebuild from its hyperparameters and
training data), which is what the model file stores: JSON, never a pickle.

Outputs per point: every marker's position (mm) and unit axis, and per segment
the PCC arc as bend vector ``kx, ky`` (kappa cos phi, kappa sin phi, 1/mm; phi
is undefined at rest, the vector is not) and arc length ``s_mm``.

The inverse: a target position (and optionally a tilt and bending direction)
-> a configuration and its duties, by searching every safe configuration's
duties on the forward model.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from ._types import F64
from .campaign.plan import point_code
from .configs import Configuration, all_configurations, spring_names
from .dataset import axis_columns, duty_columns, position_columns
from .errors import DatasetError
from .geometry.pcc import PccRobot, direction_deg, tilt_deg
from .predict import PccModel, fit_model
from .rig import Rig, parse_rig
from .workspaces import Poses, json_safe

FORMAT = "ruanvision-model/1"
CV_SUFFIX = ".cv.csv"
DATA_SUFFIX = ".data.csv"
_MAX_ACTIVATION = 1.5


# -- the training data ----------------------------------------------------------
@dataclass(frozen=True)
class TrainingData:
    """Measured points: duties (P, S) 0-1, marker positions and axes (P, M, 3), arcs (P, n, 3)
    as [kx, ky 1/mm, s mm]; ``runs`` names where each point was measured."""

    rig: Rig
    points: tuple[str, ...]
    runs: tuple[str, ...]
    duty: F64
    positions_mm: F64
    axes: F64
    arcs: F64
    table: pd.DataFrame  # the dataset rows, as fitted on

    @property
    def springs(self) -> tuple[str, ...]:
        return spring_names(self.rig.robot.n_segments)

    def subset(self, rows: Sequence[int] | F64) -> TrainingData:
        r = np.asarray(rows, dtype=int)
        return TrainingData(self.rig, tuple(self.points[i] for i in r), tuple(self.runs[i] for i in r),
                            self.duty[r], self.positions_mm[r], self.axes[r], self.arcs[r],
                            self.table.iloc[r].reset_index(drop=True))

    @property
    def full_power(self) -> np.ndarray:
        """(P,) bool: every spring of the point at full power (or off)."""
        return np.asarray(np.all((self.duty == 0) | (self.duty >= 1.0), axis=1), dtype=bool)


def training_data(rig: Rig, tables: Sequence[tuple[str, pd.DataFrame]]) -> TrainingData:
    """The good points of dataset tables (``dataset.csv`` layout), each named by its run."""
    n = rig.robot.n_segments
    springs = spring_names(n)
    names = rig.marker_names
    frames = []
    for run, t in tables:
        t = t.copy()
        if "point" not in t.columns:
            t["point"] = t["config"]
        for sp, col in zip(springs, duty_columns(springs), strict=True):
            if col not in t.columns:  # a dataset from before duty sweeps: on/off only
                t[col] = t[sp].astype(float) if sp in t.columns else 0.0
        pos_cols = [c for m in names for c in position_columns(m)]
        missing = [c for c in pos_cols if c not in t.columns]
        if missing:
            raise DatasetError(f"{run}: column {missing[0]!r} is missing (not a dataset of this rig?)")
        ok = np.isfinite(t[pos_cols].to_numpy(float)).all(axis=1)
        t = t[ok]
        t.insert(0, "run", run)
        frames.append(t)
    table = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if len(table) < 3:
        raise DatasetError("the model needs at least 3 measured points with every marker found, "
                           f"the data has {len(table)}")
    P = np.stack([table[position_columns(m)].to_numpy(float) for m in names], axis=1)
    A = np.stack([table[axis_columns(m)].to_numpy(float) for m in names], axis=1)
    A = np.where(np.isfinite(A), A, 0.0)
    arcs = np.zeros((len(table), n, 3))
    for k in range(1, n + 1):
        kappa = table.get(f"s{k}_kappa_per_mm", pd.Series(np.zeros(len(table)))).to_numpy(float)
        phi = np.radians(table.get(f"s{k}_phi_deg", pd.Series(np.zeros(len(table)))).to_numpy(float))
        s = table.get(f"s{k}_s_mm", pd.Series(np.full(len(table), rig.robot.segment_lengths_mm[k - 1])))
        defined = np.isfinite(phi) & np.isfinite(kappa)
        arcs[:, k - 1, 0] = np.where(defined, kappa * np.cos(np.where(defined, phi, 0.0)), 0.0)
        arcs[:, k - 1, 1] = np.where(defined, kappa * np.sin(np.where(defined, phi, 0.0)), 0.0)
        arcs[:, k - 1, 2] = np.nan_to_num(s.to_numpy(float), nan=rig.robot.segment_lengths_mm[k - 1])
    duty = table[duty_columns(springs)].to_numpy(float)
    return TrainingData(rig, tuple(table["point"].astype(str)), tuple(table["run"].astype(str)), duty,
                        P, A, arcs, table)


# -- layer 2: PCC in activations ---------------------------------------------------
def pcc_outputs(pcc: PccModel, robot: PccRobot, activation: F64) -> tuple[F64, F64, F64]:
    """(N, S) activations -> positions (N, M, 3), axes (N, M, 3), arcs (N, n, 3) [kx, ky, s].

    As :meth:`PccModel.bends_and_lengths` for 0/1 springs; in between, the pair gain
    grows with the weaker spring of the pair (as the simulated robot's does)."""
    a = np.asarray(activation, dtype=np.float64).reshape(len(activation), pcc.n_segments, 3)
    rest = np.asarray(pcc.rest_lengths_mm)
    direction = np.radians(np.asarray(pcc.spring_angles_deg) + np.asarray(pcc.direction_offset_deg))
    per_spring = (np.radians(np.asarray(pcc.bend_deg)) / rest[:, None])[..., None] * np.stack(
        [np.cos(direction), np.sin(direction)], axis=-1)
    bend = np.einsum("ckj,kjd->ckd", a, per_spring)
    overlap = np.clip(a.sum(axis=2) - a.max(axis=2), 0.0, 1.0)
    bend = bend * (1.0 + (pcc.pair_gain - 1.0) * overlap)[..., None]
    lengths = rest - np.einsum("ckj,kj->ck", a, np.asarray(pcc.shortening_mm))
    pos, axis = robot.markers_from_bend(bend, lengths)
    return pos, axis, np.concatenate([bend, lengths[..., None]], axis=-1)


def _flatten(pos: F64, axis: F64, arcs: F64) -> F64:
    n = len(pos)
    return np.concatenate([pos.reshape(n, -1), axis.reshape(n, -1), arcs.reshape(n, -1)], axis=1)


def output_names(rig: Rig) -> list[str]:
    names = [c for m in rig.marker_names for c in position_columns(m)]
    names += [c for m in rig.marker_names for c in axis_columns(m)]
    names += [f"s{k}_{q}" for k in range(1, rig.robot.n_segments + 1) for q in ("kx_per_mm", "ky_per_mm",
                                                                                  "s_mm")]
    return names


# -- layer 1: activations ----------------------------------------------------------
def point_activations(pcc: PccModel, robot: PccRobot, duty: F64, positions_mm: F64) -> F64:
    """(P, S) activations that best explain each point's marker positions under ``pcc``
    (0 for springs off; least squares over the springs on)."""
    out = np.zeros_like(duty, dtype=float)
    for i in range(len(duty)):
        on = np.flatnonzero(duty[i] > 0)
        if not len(on):
            continue
        target = positions_mm[i]

        def residual(x: F64, on: np.ndarray = on, target: F64 = target) -> F64:
            a = np.zeros((1, duty.shape[1]))
            a[0, on] = x
            return (pcc_outputs(pcc, robot, a)[0][0] - target).ravel()

        x0 = np.clip(duty[i, on], 0.05, 1.0)
        sol = least_squares(residual, x0, bounds=(0.0, _MAX_ACTIVATION), xtol=1e-10, ftol=1e-10)
        out[i, on] = sol.x
    return out


@dataclass(frozen=True)
class ActivationCurve:
    """A spring's activation against its duty: piecewise linear through monotone knots."""

    duty: tuple[float, ...]
    activation: tuple[float, ...]

    def __call__(self, d: F64) -> F64:
        return np.interp(np.asarray(d, dtype=float), self.duty, self.activation)

    def to_dict(self) -> dict[str, list[float]]:
        return {"duty": list(self.duty), "activation": list(self.activation)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ActivationCurve:
        return cls(tuple(float(v) for v in d["duty"]), tuple(float(v) for v in d["activation"]))


def fit_activation(duty: F64, activation: F64) -> ActivationCurve:
    """Isotonic (non-decreasing) activation against duty, through (0, 0) and (1, 1): a duty below
    full power is measured against the full-power points the PCC layer was fitted to."""
    from sklearn.isotonic import IsotonicRegression

    d = np.asarray(duty, dtype=float)
    keep = (d > 0) & (d < 1)
    if not keep.any():
        return ActivationCurve((0.0, 1.0), (0.0, 1.0))  # never measured in between: linear
    x = np.concatenate([[0.0], d[keep], [1.0]])
    y = np.concatenate([[0.0], np.clip(activation[keep], 0.0, _MAX_ACTIVATION), [1.0]])
    w = np.concatenate([[1e3], np.ones(int(keep.sum())), [1e3]])
    iso = IsotonicRegression(y_min=0.0, increasing=True, out_of_bounds="clip").fit(x, y, sample_weight=w)
    levels = np.unique(x)
    return ActivationCurve(tuple(float(v) for v in levels),
                           tuple(float(v) for v in iso.predict(levels)))


# -- layer 3: the residual GP ---------------------------------------------------------
@dataclass(frozen=True)
class GpResidual:
    """A scikit-learn GP with its kernel fixed: rebuilt exactly from what the JSON keeps."""

    constant: float
    length_scale: tuple[float, ...]
    noise: float
    X: F64
    Y: F64
    _gp: Any = field(default=None, compare=False, repr=False)

    @classmethod
    def fit(cls, X: F64, Y: F64, *, restarts: int = 2, seed: int = 0) -> GpResidual:
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        S = X.shape[1]
        kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.full(S, 0.5), (0.03, 30.0))
                  + WhiteKernel(1e-3, (1e-8, 1.0)))
        from sklearn.exceptions import ConvergenceWarning

        gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=restarts,
                                      random_state=seed)
        with warnings.catch_warnings():
            # A length scale at its bound (a spring the residual hardly depends on) is an
            # answer, not a failure: the marginal likelihood is flat beyond it.
            warnings.simplefilter("ignore", ConvergenceWarning)
            gp.fit(X, Y)
        k = gp.kernel_
        scales = tuple(float(v) for v in np.atleast_1d(k.k1.k2.length_scale))
        return cls(float(k.k1.k1.constant_value), scales, float(k.k2.noise_level), np.asarray(X, float),
                   np.asarray(Y, float), gp)

    def _model(self) -> Any:
        if self._gp is None:
            from sklearn.gaussian_process import GaussianProcessRegressor
            from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

            kernel = (ConstantKernel(self.constant, "fixed") * RBF(np.asarray(self.length_scale), "fixed")
                      + WhiteKernel(self.noise, "fixed"))
            gp = GaussianProcessRegressor(kernel, normalize_y=True, optimizer=None).fit(self.X, self.Y)
            object.__setattr__(self, "_gp", gp)
        return self._gp

    def predict(self, X: F64) -> F64:
        return np.asarray(self._model().predict(np.asarray(X, float))).reshape(len(X), -1)

    def to_dict(self) -> dict[str, Any]:
        return {"kernel": "constant * RBF(length_scale per spring) + white noise, on normalised outputs",
                "constant": self.constant, "length_scale": list(self.length_scale), "noise": self.noise,
                "X": self.X.tolist(), "Y": self.Y.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GpResidual:
        return cls(float(d["constant"]), tuple(float(v) for v in d["length_scale"]), float(d["noise"]),
                   np.asarray(d["X"], float), np.asarray(d["Y"], float))


# -- the model ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Forward:
    """Predicted poses of N points: positions and axes (N, M, 3), arcs (N, n, 3) [kx, ky, s]."""

    positions_mm: F64
    axes: F64
    arcs: F64


@dataclass(frozen=True)
class LearnedModel:
    rig: Rig
    pcc: PccModel
    curves: Mapping[str, ActivationCurve]
    gp: GpResidual | None
    pwm: tuple[str, ...]  # springs measured below full power: the inverse may choose their duty
    info: Mapping[str, Any] = field(default_factory=dict)  # provenance, cross-validation

    @property
    def springs(self) -> tuple[str, ...]:
        return spring_names(self.rig.robot.n_segments)

    @property
    def robot(self) -> PccRobot:
        return PccRobot.from_rig(self.rig)

    def lowest_duty(self, spring: str) -> float:
        """The lowest duty above 0 the model measured ``spring`` at (1 when only at full power):
        below it, down to 0, the activation curve is a guess (the alloy's dead zone)."""
        knots = self.curves[spring].duty
        return float(knots[1]) if len(knots) > 2 else 1.0

    def activations(self, duty: F64) -> F64:
        d = np.atleast_2d(np.asarray(duty, dtype=float))
        return np.column_stack([self.curves[sp](d[:, j]) for j, sp in enumerate(self.springs)])

    def forward(self, duty: F64) -> Forward:
        """(N, S) duties 0-1 in spring order (0: off) -> the predicted poses."""
        a = self.activations(duty)
        pos, axis, arcs = pcc_outputs(self.pcc, self.robot, a)
        if self.gp is not None:
            r = self.gp.predict(a)
            n, M = len(a), len(self.rig.markers)
            pos = pos + r[:, : 3 * M].reshape(n, M, 3)
            axis = axis + r[:, 3 * M: 6 * M].reshape(n, M, 3)
            arcs = arcs + r[:, 6 * M:].reshape(n, -1, 3)
        axis = axis / np.linalg.norm(axis, axis=2, keepdims=True)
        return Forward(pos, axis, arcs)

    def end_effector_mm(self, duty: F64) -> F64:
        i = self.rig.marker_names.index(self.rig.end_effector)
        return self.forward(duty).positions_mm[:, i]

    # -- the JSON file ----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "format": FORMAT, "rig_name": self.rig.name, "rig_file": self.rig.source,
            "rig_text": self.rig.text, "end_effector": self.rig.end_effector,
            "springs": list(self.springs), "pwm_springs": list(self.pwm),
            "outputs": output_names(self.rig), "pcc": self.pcc.to_table(),
            "activation": {sp: c.to_dict() for sp, c in self.curves.items()},
            "gp": self.gp.to_dict() if self.gp is not None else None, **self.info})

    def save(self, path: Path) -> None:
        try:
            path.write_text(json.dumps(self.to_dict(), indent=1) + "\n", encoding="utf-8")
        except OSError as exc:
            raise DatasetError(f"{path}: cannot write the model: {exc.strerror}") from exc

    @classmethod
    def load(cls, path: Path) -> LearnedModel:
        try:
            d = json.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise DatasetError(f"{path}: no such model file") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{path}: not a model file ({exc})") from exc
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise DatasetError(f"{path}: not a {FORMAT} file (made by ruanvision model fit)")
        try:
            rig = parse_rig(d["rig_text"], f"{path} (its copy of {d['rig_file']})")
            p = d["pcc"]
            base = PccModel.from_rig(rig)
            pcc = PccModel(base.rest_lengths_mm, base.spring_angles_deg,
                           tuple(tuple(r) for r in p["spring_bend_deg"]),
                           tuple(tuple(r) for r in p["spring_shortening_mm"]),
                           tuple(tuple(r) for r in p["spring_direction_offset_deg"]), float(p["pair_gain"]))
            curves = {sp: ActivationCurve.from_dict(c) for sp, c in d["activation"].items()}
            gp = GpResidual.from_dict(d["gp"]) if d.get("gp") else None
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{path}: the model lacks or garbles {exc}") from None
        info = {k: v for k, v in d.items()
                if k in ("training", "cross_validation", "created", "end_effector_mm")}
        return cls(rig, pcc, curves, gp, tuple(d.get("pwm_springs", [])), info)


def fit(data: TrainingData, *, gp: bool = True, restarts: int = 2) -> LearnedModel:
    """Fit the three layers to ``data`` (see the module doc)."""
    rig = data.rig
    full = data.full_power
    if not full[data.duty.sum(axis=1) > 0].any():
        raise DatasetError("the model needs points at full power (the PCC layer is fitted to them); "
                           "the data has none")
    rows = np.flatnonzero(full)
    codes = tuple(data.table["config"].iloc[rows].astype(str))
    if len(set(codes)) != len(codes):  # the same configuration from several runs: one row each
        keep = [rows[codes.index(c)] for c in dict.fromkeys(codes)]
        rows, codes = np.asarray(keep), tuple(dict.fromkeys(codes))
    poses = Poses("training data", "measured", codes, tuple(rig.marker_names), data.positions_mm[rows],
                  data.axes[rows], ("ok",) * len(rows))
    pcc = fit_model(rig, poses).model
    robot = PccRobot.from_rig(rig)
    act = point_activations(pcc, robot, data.duty, data.positions_mm)
    springs = data.springs
    curves = {sp: fit_activation(data.duty[:, j], act[:, j]) for j, sp in enumerate(springs)}
    pwm = tuple(sp for j, sp in enumerate(springs) if ((data.duty[:, j] > 0) & (data.duty[:, j] < 1)).any())
    model = LearnedModel(rig, pcc, curves, None, pwm)
    if gp:
        a = model.activations(data.duty)
        Y = _flatten(data.positions_mm, data.axes, data.arcs)
        Y0 = _flatten(*pcc_outputs(pcc, robot, a))
        model = LearnedModel(rig, pcc, curves, GpResidual.fit(a, Y - Y0, restarts=restarts), pwm)
    return model


# -- cross-validation ------------------------------------------------------------------
def cross_validate(data: TrainingData, *, folds: int = 10, seed: int = 0, restarts: int = 1) -> pd.DataFrame:
    """Every point predicted by models fitted without it (``folds`` groups of points, never a
    point's repeats split): the learned model, the fitted PCC (activation = duty) and the
    nearest measured point in duty space. One row per held-out point; errors in mm."""
    groups = list(dict.fromkeys(data.points))
    folds = max(2, min(folds, len(groups)))
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(groups))
    fold_of = {groups[g]: k % folds for k, g in enumerate(order)}
    ee = data.rig.marker_names.index(data.rig.end_effector)
    robot = PccRobot.from_rig(data.rig)
    rows = []
    for k in range(folds):
        test = np.asarray([i for i, p in enumerate(data.points) if fold_of[p] == k])
        train = np.asarray([i for i, p in enumerate(data.points) if fold_of[p] != k])
        if not len(test):
            continue
        tr = data.subset(train)
        try:
            model = fit(tr, restarts=restarts)
        except DatasetError:
            continue  # this fold left no full-power point to fit PCC to
        learned = model.forward(data.duty[test]).positions_mm[:, ee]
        pcc_pos = pcc_outputs(model.pcc, robot, data.duty[test])[0][:, ee]
        dist = np.linalg.norm(data.duty[test][:, None, :] - tr.duty[None, :, :], axis=2)
        nearest = tr.positions_mm[np.argmin(dist, axis=1), ee]
        truth = data.positions_mm[test, ee]
        for j, i in enumerate(test):
            rows.append({"point": data.points[i], "run": data.runs[i], "fold": k,
                         "x_mm": truth[j, 0], "y_mm": truth[j, 1], "z_mm": truth[j, 2],
                         "learned_error_mm": float(np.linalg.norm(learned[j] - truth[j])),
                         "pcc_error_mm": float(np.linalg.norm(pcc_pos[j] - truth[j])),
                         "nearest_error_mm": float(np.linalg.norm(nearest[j] - truth[j]))})
    return pd.DataFrame(rows)


def cv_summary(cv: pd.DataFrame) -> dict[str, Any]:
    """RMS, median and largest held-out error of each model."""
    out: dict[str, Any] = {"points": len(cv)}
    for name in ("learned", "pcc", "nearest"):
        e = cv[f"{name}_error_mm"].to_numpy(float) if len(cv) else np.zeros(0)
        out[name] = {"rms_mm": float(np.sqrt(np.mean(e**2))) if len(e) else math.nan,
                     "median_mm": float(np.median(e)) if len(e) else math.nan,
                     "max_mm": float(np.max(e)) if len(e) else math.nan}
    return out


# -- the inverse -------------------------------------------------------------------------
@dataclass(frozen=True)
class Inverse:
    """Duties that the model says bring the end effector to the target."""

    config: Configuration
    duty: Mapping[str, float]  # every spring the configuration heats, 0-1
    position_mm: tuple[float, float, float]  # predicted
    tilt_deg: float
    direction_deg: float
    distance_mm: float  # predicted distance to the target
    angle_deg: float | None  # predicted orientation error, when asked for

    @property
    def point(self) -> str:
        return point_code(self.config, self.duty)

    def duty_vector(self, springs: Sequence[str]) -> F64:
        return np.asarray([self.duty.get(sp, 0.0) for sp in springs], dtype=float)

    def to_dict(self) -> dict[str, Any]:
        return json_safe({"point": self.point, "config": self.config.code, "duty": dict(self.duty),
                          "position_mm": list(self.position_mm), "tilt_deg": self.tilt_deg,
                          "direction_deg": self.direction_deg, "distance_mm": self.distance_mm,
                          "angle_deg": self.angle_deg})


def _axis(tilt: float, direction: float) -> F64:
    t, d = math.radians(tilt), math.radians(direction)
    return np.array([math.sin(t) * math.cos(d), math.sin(t) * math.sin(d), math.cos(t)])


def inverse(model: LearnedModel, target_mm: Sequence[float] | F64, *, tilt_deg: float | None = None,
            direction_deg: float | None = None, mm_per_deg: float = 1.0, samples: int = 48,
            refine: int = 12, seed: int = 0, start: Inverse | None = None) -> Inverse:
    """The configuration and duties whose predicted end effector is nearest ``target_mm`` (and
    its orientation, weighted ``mm_per_deg`` mm per degree, when a tilt is given).

    Every safe configuration is sampled at random duties (PWM springs, between the lowest
    duty each was measured at and full power; the others at full power), and the best
    sample of each of the ``refine`` best configurations refined by bounded least squares
    within the same bounds (the nearest samples are often all one configuration's, while
    another's, sampled a little farther, refines onto the target). With ``start`` (the answer for a
    nearby target), its configuration is refined from its duties first, and kept unless the
    search finds a prediction nearer by more than a millimetre: a closed loop then moves
    the duties smoothly instead of jumping between configurations.
    """
    target = np.asarray(target_mm, dtype=float)
    springs = model.springs
    n = model.rig.robot.n_segments
    ee = model.rig.marker_names.index(model.rig.end_effector)
    want = _axis(tilt_deg, direction_deg or 0.0) if tilt_deg is not None else None
    rng = np.random.default_rng(seed)
    candidates: list[tuple[Configuration, F64]] = []
    for config in all_configurations(n):
        if config.is_rest:
            continue
        on = [springs.index(sp) for sp in config.springs]
        free = [j for j in on if springs[j] in model.pwm]
        k = max(1, samples if free else 1)
        D = np.zeros((k, len(springs)))
        D[:, on] = 1.0
        if free:
            lows = np.array([model.lowest_duty(springs[j]) for j in free])
            D[:, free] = rng.uniform(lows, 1.0, size=(k, len(free)))
            D[0, free] = 1.0
        candidates += [(config, d) for d in D]
    candidates.append((Configuration.rest(n), np.zeros(len(springs))))
    D = np.stack([d for _, d in candidates])

    def costs(D: F64) -> tuple[F64, F64]:
        f = model.forward(D)
        pos, ax = f.positions_mm[:, ee], f.axes[:, ee]
        dist = np.linalg.norm(pos - target, axis=1)
        if want is None:
            return dist, np.full(len(D), np.nan)
        if direction_deg is None:
            angle = np.abs(tilt_deg_of(ax) - float(tilt_deg))  # type: ignore[arg-type]
        else:
            angle = np.degrees(np.arccos(np.clip(ax @ want, -1.0, 1.0)))
        return np.hypot(dist, mm_per_deg * angle), angle

    cost, _ = costs(D)
    best_i = []
    chosen: set[int] = set()
    for i in np.argsort(cost):
        mask = candidates[int(i)][0].mask
        if mask not in chosen:
            chosen.add(mask)
            best_i.append(int(i))
            if len(best_i) == max(1, refine):
                break
    if start is not None:
        candidates.append((start.config, start.duty_vector(springs)))
        best_i.insert(0, len(candidates) - 1)
    best: tuple[float, Configuration, F64] | None = None
    for i in best_i:
        config, d0 = candidates[i]
        free = [springs.index(sp) for sp in config.springs if sp in model.pwm]
        d = d0.copy()
        if free:
            def residual(x: F64, free: list[int] = free, d0: F64 = d0) -> F64:
                d = d0.copy()
                d[free] = x
                f = model.forward(d[None])
                r = [f.positions_mm[0, ee] - target]
                if want is not None:
                    ax = f.axes[0, ee]
                    if direction_deg is None:
                        r.append(np.atleast_1d(mm_per_deg * (tilt_deg_of(ax[None])[0] - float(tilt_deg))))  # type: ignore[arg-type]
                    else:
                        r.append(mm_per_deg * np.degrees(ax - want))
                return np.concatenate(r)

            # Duties only where the model measured the spring: below its lowest level the alloy
            # barely moves and the model cannot tell how little (a spring there is as good as off).
            lows = np.array([model.lowest_duty(springs[j]) for j in free])
            sol = least_squares(residual, np.clip(d0[free], lows, 1.0), bounds=(lows, 1.0 + 1e-12),
                                diff_step=1e-3, xtol=1e-8)
            d[free] = sol.x
        c = float(costs(d[None])[0][0]) + (1.0 if start is not None and i != best_i[0] else 0.0)
        if best is None or c < best[0]:
            best = (c, config, d)
    assert best is not None
    _, config, d = best
    # A spring the search turned (nearly) off is off: the configuration says what heats.
    kept = [sp for sp in config.springs if d[springs.index(sp)] >= 0.02]
    config = Configuration.from_springs(kept, n)
    d = np.asarray([d[j] if sp in kept else 0.0 for j, sp in enumerate(springs)])
    f = model.forward(d[None])
    pos, ax = f.positions_mm[0, ee], f.axes[0, ee]
    _, angle = costs(d[None])
    return Inverse(config, {sp: float(round(d[springs.index(sp)], 4)) for sp in config.springs},
                   (float(pos[0]), float(pos[1]), float(pos[2])), float(tilt_deg_of(ax[None])[0]),
                   float(direction_deg_of(ax[None])[0]), float(np.linalg.norm(pos - target)),
                   None if want is None else float(angle[0]))


def tilt_deg_of(axes: F64) -> F64:
    return np.asarray(tilt_deg(axes), dtype=float)


def direction_deg_of(axes: F64) -> F64:
    return np.asarray(direction_deg(axes), dtype=float)


def provenance(runs: Sequence[str], data: TrainingData, cv: pd.DataFrame | None,
               folds: int) -> dict[str, Any]:
    info: dict[str, Any] = {"created": datetime.now(UTC).isoformat(timespec="seconds"),
                            "training": {"runs": list(runs), "points": len(data.points),
                                         "distinct_points": len(set(data.points)),
                                         "full_power_points": int(data.full_power.sum())}}
    ee = data.rig.marker_names.index(data.rig.end_effector)
    # The measured workspace: reach --go tells a target outside its hull from one inside.
    info["end_effector_mm"] = np.round(data.positions_mm[:, ee], 4).tolist()
    if cv is not None:
        info["cross_validation"] = {"folds": folds, "groups": "measured points (a configuration at "
                                    "its duties): all of a point's frames and repeats held out together",
                                    "end_effector_error": cv_summary(cv)}
    return info
