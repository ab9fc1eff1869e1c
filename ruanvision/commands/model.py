"""``ruanvision model``: fit, show and ask the learned model of the robot (duties <-> poses)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..errors import DatasetError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "model", help="learn the robot from campaigns: duties -> poses and back",
        description="A learned model of the robot (ruanvision.model): per spring an activation "
                    "curve of its duty, the PCC model fitted to the points at full power, and a "
                    "Gaussian process for what PCC misses. `fit` learns it from campaign folders "
                    "(a duty sweep's, or the 49 configurations), cross-validates it by holding out "
                    "measured points, against the fitted PCC model and the nearest measured point, "
                    "and writes MODEL.json with MODEL.cv.csv (the held-out errors) and "
                    "MODEL.data.csv (the points it was fitted on) beside it.")
    cmds = p.add_subparsers(title="model commands", metavar="WHAT", required=True)

    f = cmds.add_parser("fit", help="learn the model from campaign folders",
                        description="Learn the model from the datasets of one or more campaign "
                                    "folders (built from their journals), cross-validate it and "
                                    "write it.")
    f.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="campaign folder")
    f.add_argument("--out", type=Path, default=Path("model.json"), metavar="JSON",
                   help="the model file (JSON: what rebuilds the predictor exactly)")
    f.add_argument("--folds", type=int, default=10,
                   help="cross-validation folds over the measured points (0: no cross-validation)")
    f.add_argument("--json", action="store_true", help="print the summary as JSON")
    f.set_defaults(func=run_fit, parser=f)

    s = cmds.add_parser("show", help="what a model was fitted on, and its held-out errors",
                        description="Print a model's training data, activation curves, PCC "
                                    "parameters, Gaussian process and cross-validated errors.")
    s.add_argument("model", type=Path, metavar="MODEL", help="model.json")
    s.add_argument("--json", action="store_true", help="print it as JSON (without the training data)")
    s.set_defaults(func=run_show, parser=s)

    q = cmds.add_parser("predict", help="the pose at some duties, or the duties for a pose",
                        description="With --point: the predicted end effector (and every marker) "
                                    "at a configuration and its duties. With --target: the "
                                    "configuration and duties the model says reach it.")
    q.add_argument("model", type=Path, metavar="MODEL", help="model.json")
    g = q.add_mutually_exclusive_group(required=True)
    g.add_argument("--point", metavar="CODE",
                   help="a configuration and its duties, e.g. 0/AB@2A=50+2B=75 (springs not listed "
                        "at full power)")
    g.add_argument("--target", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="a target position of the end effector (mm, rig world frame)")
    q.add_argument("--tilt", type=float, metavar="DEG", help="with --target: the wanted tilt")
    q.add_argument("--direction", type=float, metavar="DEG",
                   help="with --target: the wanted bending direction (needs --tilt)")
    q.add_argument("--mm-per-deg", type=float, default=1.0,
                   help="weight of orientation: degrees of error that cost as much as 1 mm")
    q.add_argument("--json", action="store_true", help="print the answer as JSON")
    q.set_defaults(func=run_predict, parser=q)


def side_path(model_path: Path, suffix: str) -> Path:
    """``model.json`` -> ``model.cv.csv`` (``suffix`` = ``.cv.csv``)."""
    return model_path.with_name(model_path.stem + suffix)


def load_runs(runs: list[Path]) -> Any:
    """The training data of campaign folders (one rig for all)."""
    from .. import dataset
    from ..model import training_data

    tables = []
    rig = None
    for run in runs:
        data = dataset.build_from_folder(run)
        if rig is None:
            rig = data.rig
        elif data.rig.marker_names != rig.marker_names or data.rig.robot.n_segments != rig.robot.n_segments:
            raise DatasetError(f"{run}: its rig {data.rig.name!r} has other markers or segments than "
                               f"{runs[0]}'s {rig.name!r}: one model is for one robot")
        tables.append((str(run), data.table))
    assert rig is not None
    return training_data(rig, tables)


def run_fit(args: argparse.Namespace) -> int:
    from .. import model as learned

    if args.folds < 0 or args.folds == 1:
        args.parser.error(f"--folds must be 0 (none) or at least 2, got {args.folds}")
    data = load_runs(args.runs)
    cv = learned.cross_validate(data, folds=args.folds) if args.folds else None
    fitted = learned.fit(data)
    info = learned.provenance([str(r) for r in args.runs], data, cv, args.folds)
    fitted = learned.LearnedModel(fitted.rig, fitted.pcc, fitted.curves, fitted.gp, fitted.pwm, info)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"{args.out.parent}: cannot create folder: {exc.strerror}") from exc
    fitted.save(args.out)
    files = [args.out]
    data_path = side_path(args.out, learned.DATA_SUFFIX)
    data.table.to_csv(data_path, index=False, float_format="%.9g")
    files.append(data_path)
    if cv is not None:
        cv_path = side_path(args.out, learned.CV_SUFFIX)
        cv.to_csv(cv_path, index=False, float_format="%.6g")
        files.append(cv_path)
    summary = {"model": str(args.out), "files": [str(f) for f in files], **info}
    if args.json:
        print(json.dumps(summary))
        return 0
    t = info["training"]
    print(f"model {args.out}: {t['distinct_points']} point(s) ({t['full_power_points']} at full power) "
          f"from {len(args.runs)} run(s); PWM springs: {' '.join(fitted.pwm) or 'none'}")
    if cv is not None:
        _print_cv(info["cross_validation"])
    for f in files:
        print(f"  wrote {f}")
    return 0


def _print_cv(cv: dict[str, Any]) -> None:
    e = cv["end_effector_error"]
    print(f"  end effector, held out ({cv['folds']} folds over {e['points']} points):")
    for name, label in (("learned", "learned model"), ("pcc", "fitted PCC"), ("nearest", "nearest point")):
        r = e[name]
        print(f"    {label:14s} RMS {r['rms_mm']:6.2f} mm  median {r['median_mm']:6.2f}  "
              f"max {r['max_mm']:6.2f}")


def run_show(args: argparse.Namespace) -> int:
    from ..model import LearnedModel

    m = LearnedModel.load(args.model)
    if args.json:
        d = m.to_dict()
        if d.get("gp"):
            d["gp"] = {k: v for k, v in d["gp"].items() if k not in ("X", "Y")}
        d.pop("rig_text", None)
        print(json.dumps(d))
        return 0
    print(f"model {args.model}: rig {m.rig.name!r}, end effector {m.rig.end_effector}")
    t = m.info.get("training", {})
    if t:
        print(f"  fitted on {t.get('distinct_points')} point(s) from {', '.join(t.get('runs', []))}")
    print("  activation against duty (0 off, 1 as at full power):")
    for sp, c in m.curves.items():
        knots = ", ".join(f"{100 * d:g}%:{a:.2f}" for d, a in zip(c.duty, c.activation, strict=True))
        print(f"    {sp}: {knots}" + ("" if sp in m.pwm else "  (never below full power: linear)"))
    print("  fitted PCC layer:")
    for line in m.pcc.to_toml().splitlines()[1:]:
        print(f"    {line}")
    if m.gp is not None:
        print(f"  GP residual: constant {m.gp.constant:.3g}, noise {m.gp.noise:.3g}, length scales "
              + " ".join(f"{v:.3g}" for v in m.gp.length_scale) + f" ({len(m.gp.X)} points)")
    if "cross_validation" in m.info:
        _print_cv(m.info["cross_validation"])
    return 0


def run_predict(args: argparse.Namespace) -> int:
    import numpy as np

    from ..campaign.plan import parse_point
    from ..model import LearnedModel, direction_deg_of, inverse, tilt_deg_of

    if args.point is not None and (args.tilt is not None or args.direction is not None):
        args.parser.error("--tilt and --direction go with --target")
    if args.direction is not None and args.tilt is None:
        args.parser.error("--direction needs --tilt")
    m = LearnedModel.load(args.model)
    n = m.rig.robot.n_segments
    if args.point is not None:
        try:
            _, duty = parse_point(args.point, n)
        except Exception as exc:  # ConfigurationError, CampaignError: a user mistake
            raise DatasetError(f"--point: {exc}") from None
        d = np.asarray([duty.get(sp, 0.0) for sp in m.springs])
        f = m.forward(d[None])
        markers = [{"name": name, "position_mm": f.positions_mm[0, i].tolist(),
                    "axis": f.axes[0, i].tolist(), "tilt_deg": float(tilt_deg_of(f.axes[0, i][None])[0]),
                    "direction_deg": float(direction_deg_of(f.axes[0, i][None])[0])}
                   for i, name in enumerate(m.rig.marker_names)]
        if args.json:
            print(json.dumps({"point": args.point, "markers": markers}))
            return 0
        for mk in markers:
            x, y, z = mk["position_mm"]
            print(f"{mk['name']:8s} ({x:7.2f}, {y:7.2f}, {z:7.2f}) mm  tilt {mk['tilt_deg']:5.1f} deg  "
                  f"direction {mk['direction_deg']:6.1f} deg")
        return 0
    ans = inverse(m, args.target, tilt_deg=args.tilt, direction_deg=args.direction,
                  mm_per_deg=args.mm_per_deg)
    if args.json:
        print(json.dumps(ans.to_dict()))
        return 0
    x, y, z = ans.position_mm
    print(f"target ({args.target[0]:g}, {args.target[1]:g}, {args.target[2]:g}) mm: {ans.point} "
          f"predicted at ({x:.1f}, {y:.1f}, {z:.1f}) mm, {ans.distance_mm:.2f} mm away"
          + (f", {ans.angle_deg:.1f} deg off" if ans.angle_deg is not None else ""))
    return 0
