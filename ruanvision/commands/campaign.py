"""``ruanvision campaign``: the sweep of spring configurations, measured and recorded."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from .. import devices
from ..campaign import folder as campaign_folder
from ..campaign import repair, session
from ..campaign.documents import Document, Event, Stage, StepEnded, StepStarted, Subscriber
from ..campaign.journal import JOURNAL_NAME, JournalContents, read_journal
from ..campaign.outputs import MEASUREMENTS_NAME
from ..campaign.plan import (
    DEFAULT_DUTY_LEVELS_PCT,
    PLAN_KINDS,
    Plan,
    build_duty_plan,
    build_hysteresis_plan,
    build_plan,
    format_duration,
)
from ..campaign.recording import RECORDING_NAME
from ..campaign.records import StepRecord
from ..campaign.runner import RunResult, Terminated
from ..errors import CameraError, CampaignError, CampaignExists, DriverError
from ..rig import Rig, resolve_rig
from . import (
    FOURCC_HINT,
    USER_OS_ERRORS,
    add_rig_argument,
    bad_fourcc,
    camera_formats,
    device_spec,
    parse_assignments,
    require_recording,
    stop_on_sigterm,
)

EXIT_TERMINATED = 143


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "campaign", help="run the sweep of spring configurations (the main job)",
        description="Measure every spring configuration (all 7**n by default: 49 for two "
                    "segments): switch the springs, wait for the body to settle, capture and "
                    "track both cameras, release and cool. Everything is written as it goes to "
                    "the campaign folder: journal.jsonl, frames/, campaign.rrd, measurements.csv. "
                    "With no arguments it runs the 49 configurations on the simulated rig. A rig "
                    "with errors in `ruanvision rig check` is refused, its warnings printed. With "
                    "RERUN=off (0, false) in the environment, which stops the Rerun SDK from "
                    "writing, it refuses to run: the recording is part of the campaign's record. "
                    "One run writes to a campaign folder at a time (a lock in the folder; a second "
                    "one is told the first one's PID), derived files are swapped in only once whole, "
                    "and every stop is journalled with the proof that the springs are off (the "
                    "board's STATUS after OFF, or its watchdog's time where the link is gone).")
    add_rig_argument(p)
    g = p.add_argument_group("what to measure")
    g.add_argument("--plan", choices=PLAN_KINDS, default="standard",
                   help="standard: every configuration at full power; duty: each spring alone and "
                        "the pairs a segment allows (or --configs) at every combination of the duty "
                        "levels, each from rest; hysteresis: each level from rest and coming down "
                        "from full power, and X -> XY -> Y / Y -> XY -> X with the springs held, so "
                        "the same point is measured from both sides")
    g.add_argument("--duty-levels", metavar="LIST",
                   help="duty levels in percent for --plan duty and hysteresis (default: "
                        f"{','.join(f'{v:g}' for v in DEFAULT_DUTY_LEVELS_PCT)}); springs "
                        "without a PWM pin are swept on/off only")
    g.add_argument("--configs", metavar="LIST", help="comma-separated configurations, e.g. A/0,AB/C "
                   "(default: all of them)")
    g.add_argument("--max-configs", type=int, metavar="N",
                   help="measure only the first N steps of the plan (smoke runs)")
    g.add_argument("--repeats", type=int, help="times the list is measured (default: the rig's "
                   "[campaign] repeats, 1)")
    g.add_argument("--order", choices=("listed", "shuffled"),
                   help="as listed, or shuffled with --seed to expose drift (default: the rig's)")
    g.add_argument("--seed", type=int, help="seed of the shuffled order")
    g.add_argument("--no-return-to-rest", action="store_true",
                   help="go straight on to the next configuration instead of cooling to rest")
    g.add_argument("--frames", type=int, help="frames captured per step (default: the rig's, 3)")
    o = p.add_argument_group("where it goes")
    o.add_argument("--out", type=Path, metavar="DIR",
                   help="campaign folder (default: recordings/<rig name>-<date>-<time>)")
    o.add_argument("--resume", type=Path, metavar="DIR",
                   help="continue the campaign in DIR after its last complete step; every "
                        "committed frame is first checked against the size and SHA-256 the "
                        "journal keeps, and campaign.rrd and measurements.csv are rebuilt beside "
                        "the old ones and swapped in only once whole")
    fix = p.add_argument_group(
        "repairing a campaign folder (with --resume; nothing is deleted: what is replaced goes to "
        "DIR/kept/)")
    fix.add_argument("--remeasure-steps", type=step_list, metavar="LIST", default=[],
                     help="measure these steps again (e.g. 3,5-7): their records stay in the "
                          "journal, set aside, their frames move to DIR/kept/; for steps whose "
                          "frames are missing or corrupt, or whose journal line is damaged")
    fix.add_argument("--recover-frames", action="store_true",
                     help="write missing or corrupt frames back from the copy the recording "
                          "(campaign.rrd, or one in DIR/kept/) holds, when that copy's SHA-256 is "
                          "the one the journal recorded")
    fix.add_argument("--set-aside-lines", type=step_list, metavar="LIST", default=[],
                     help="set aside damaged journal lines whose step cannot be read (they stay in "
                          "the file; a step they held is measured again)")
    h = p.add_argument_group("hardware (default: the rig's [driver] port; the simulated cameras "
                             "when the port is 'sim')")
    h.add_argument("--port", help="SMA driver: 'sim', a serial device or a pyserial URL "
                   "(default: the rig's [driver] port)")
    h.add_argument("--camera-device", action="append", default=[], metavar="NAME=DEV",
                   help="use a capture device (index or path) for camera NAME; give one per camera")
    h.add_argument("--camera-format", action="append", default=[], metavar="NAME=FOURCC",
                   help="ask camera NAME's capture device for this pixel format (YUYV: uncompressed, "
                        "which the tracker measures better than MJPG's JPEG frames) and refuse to run "
                        "if it gives another; the journal records each camera's format either way")
    h.add_argument("--replay", action="append", default=[], metavar="NAME=PATH",
                   help="replay a video or image folder as camera NAME; give one per camera")
    h.add_argument("--speed", type=float,
                   help="simulated rig only: how much faster than real time it runs "
                        "(default: the rig's [campaign] sim_speed, 100)")
    r = p.add_argument_group("running")
    r.add_argument("--dry-run", action="store_true",
                   help="print the plan and how long the run will take (its waiting, plus rendering, "
                        "tracking and encoding frames, timed on this machine now); run nothing")
    r.add_argument("--no-progress", action="store_true",
                   help="no progress bar: a line per step instead, as when stderr is not a terminal "
                        "(nohup, a pipe, CI)")
    r.add_argument("--no-rest-check", action="store_true",
                   help="skip the check of the rest pose against the rig's geometry at the start (the "
                        "ring radii an earlier run's check measured are still held; a first run fits "
                        "them in every frame, and a re-processing of it can only tell each camera's "
                        "JPEG frames from lossless ones by the kept frames)")
    r.add_argument("--json", action="store_true",
                   help="print the final summary (or the dry run) as JSON; the lines per step go to stderr")
    p.set_defaults(func=run_campaign, parser=p)


def _plan_from_args(rig: Rig, args: argparse.Namespace) -> Plan:
    for flag, value in (("--repeats", args.repeats), ("--frames", args.frames)):
        if value is not None and value < 1:
            raise CampaignError(f"{flag} must be at least 1, got {value}")
    settings = session.replace_settings(rig.campaign, frames=args.frames)
    n = rig.robot.n_segments
    configs = session.parse_configs(args.configs, n)
    if args.plan == "standard":
        plan = build_plan(n, settings, configs, repeats=args.repeats,
                          order=args.order, seed=args.seed,
                          return_to_rest=False if args.no_return_to_rest else None)
    else:
        levels = _duty_levels(args.duty_levels)
        # The board says which pins have PWM and its on-time limit in its handshake; before
        # it (a dry run on a real port) the shipped firmware's pin table and limits stand in.
        pwm_mask, max_on_s = devices.expected_pwm_and_on_time(args.port or rig.driver.port)
        if args.plan == "duty":
            plan = build_duty_plan(n, settings, configs, levels_pct=levels, pwm_mask=pwm_mask,
                                   repeats=args.repeats, order=args.order, seed=args.seed)
        else:
            plan = build_hysteresis_plan(n, settings, levels_pct=levels, pwm_mask=pwm_mask,
                                         max_on_s=max_on_s, repeats=args.repeats)
    if args.max_configs is not None:
        if args.max_configs < 1:
            raise CampaignError(f"--max-configs must be at least 1, got {args.max_configs}")
        plan = Plan(plan.steps[: args.max_configs], plan.settings, plan.notes)
    return plan


def _duty_levels(text: str | None) -> tuple[float, ...]:
    if text is None:
        return DEFAULT_DUTY_LEVELS_PCT
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise CampaignError(f"--duty-levels: {text!r} is not a comma-separated list of "
                            "percentages") from None


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.resume is not None:
        clash = [flag for flag, value in (
            ("--out", args.out), ("--rig", args.rig), ("--configs", args.configs),
            ("--repeats", args.repeats), ("--order", args.order), ("--seed", args.seed),
            ("--frames", args.frames), ("--max-configs", args.max_configs),
            ("--no-return-to-rest", args.no_return_to_rest or None),
            ("--plan", None if args.plan == "standard" else args.plan),
            ("--duty-levels", args.duty_levels)) if value is not None]
        if clash:
            parser.error(f"--resume continues the recorded plan; {clash[0]} cannot change it")
    if args.resume is None:
        for flag, value in (("--remeasure-steps", args.remeasure_steps),
                            ("--recover-frames", args.recover_frames),
                            ("--set-aside-lines", args.set_aside_lines)):
            if value:
                parser.error(f"{flag} repairs a campaign folder: it goes with --resume DIR")
    elif args.dry_run and (args.remeasure_steps or args.recover_frames or args.set_aside_lines):
        parser.error("--dry-run changes nothing: it does not go with the repairs")
    if args.camera_device and args.replay:
        parser.error("--camera-device and --replay both choose the cameras: give one of them")
    if args.camera_format and not args.camera_device:
        parser.error("--camera-format is asked of capture devices: it goes with --camera-device")
    for item in args.camera_format:
        code = item.partition("=")[2]
        if code and bad_fourcc(code):  # (an item without one is parse_assignments's to refuse)
            parser.error(f"--camera-format {item}: {FOURCC_HINT}")
    if args.plan == "standard" and args.duty_levels is not None:
        parser.error("--duty-levels needs --plan duty or --plan hysteresis")
    if args.plan == "hysteresis" and (args.configs or args.order or args.no_return_to_rest):
        parser.error("--plan hysteresis makes its own sequences: --configs, --order and "
                     "--no-return-to-rest do not apply")
    if args.plan == "duty" and args.no_return_to_rest:
        parser.error("--plan duty measures every point from rest: --no-return-to-rest does not apply")
    if args.speed is not None and not args.speed > 0:
        parser.error(f"--speed must be positive, got {args.speed!r}")


def step_list(text: str) -> list[int]:
    """``3,5-7`` -> ``[3, 5, 6, 7]``: step indices or journal lines."""
    out: list[int] = []
    for part in text.split(","):
        a, sep, b = part.strip().partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected numbers and ranges such as 3,5-7, got "
                                             f"{text!r}") from None
        if lo < 0 or hi < lo or hi - lo > 100_000:
            raise argparse.ArgumentTypeError(f"{part.strip()!r} is not a range of numbers from 0 up")
        out += range(lo, hi + 1)
    return sorted(set(out))


def _check_writable(folder: Path) -> None:
    """A campaign folder that resuming can add to: itself and its journal writable.

    Checked before anything runs, so that a read-only copy (a colleague's, an archive)
    gets one line instead of failing on its first write.
    """
    journal = folder / "journal.jsonl"
    for path in (folder, journal):
        if path.exists() and not os.access(path, os.W_OK):
            raise CampaignError(f"{path}: not writable (permission denied): --resume adds to the "
                                "journal and rebuilds campaign.rrd and measurements.csv in the "
                                "folder; check its permissions (ls -l), or copy the folder where "
                                "you may write and resume the copy")


def open_hardware(rig: Rig, args: argparse.Namespace) -> session.Hardware:
    """Driver, cameras, tracker and clock, as the rig and the flags say."""
    port = args.port or rig.driver.port
    sim_cameras = not args.camera_device and not args.replay
    if sim_cameras and port != devices.SIM_PORT:
        raise CampaignError(f"the simulated cameras show the simulated robot, not the one on {port!r}: "
                            "give --camera-device NAME=DEV for each camera, or --port sim")
    if args.speed is not None and args.speed != 1 and not (port == devices.SIM_PORT and sim_cameras):
        raise CampaignError("--speed only applies to the simulated rig (port 'sim', simulated cameras)")
    capture = {k: device_spec(v) for k, v in
               parse_assignments(args.camera_device, "--camera-device").items()}
    replays = parse_assignments(args.replay, "--replay")
    formats = camera_formats(args.camera_format, capture, rig.camera_names, rig.name)
    return devices.open_campaign_hardware(rig, port=port, capture_devices=capture, replays=replays,
                                          speed=args.speed, capture_formats=formats)


class ProgressBar:
    """The progress display on a terminal, a subscriber of the campaign's documents: a tqdm
    bar with the configuration, the step's stage and the time left."""

    def __init__(self, plan: Plan, done: int, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=len(plan), initial=done, unit="step", disable=not enabled,
                        file=sys.stderr, dynamic_ncols=True,
                        bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]")

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, StepStarted):
            self.bar.set_description_str(f"{doc.step.config.code:>7s}", refresh=False)
        elif isinstance(doc, Stage):
            self.bar.set_postfix_str(f"{doc.name}, ETA {format_duration(doc.eta_s)}")
        elif isinstance(doc, StepEnded):
            # The stage shown was the step's last (cool): replace it, or a full bar reads
            # "cool, ETA 0m01s".
            left = self.bar.total - self.bar.n - 1
            self.bar.set_postfix_str(f"ETA {format_duration(doc.eta_s)}" if left > 0 else "done",
                                     refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


class StepLog:
    """The progress display without a terminal (nohup, a pipe, CI), a subscriber of the
    campaign's documents: one line per step (clock time, step, configuration, result, time
    left) and per event, flushed at once so that a log file follows the run."""

    def __init__(self, rig: Rig, plan: Plan, file: TextIO) -> None:
        self.rig = rig
        self.total = len(plan)
        self.file = file

    def _say(self, text: str) -> None:
        print(f"{time.strftime('%H:%M:%S')}  {text}", file=self.file, flush=True)

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, StepEnded):
            rec = doc.record
            tries = len(rec.attempts)
            head = (f"step {rec.index + 1:>{len(str(self.total))}d}/{self.total}  {rec.config:7s} "
                    f"{rec.status}" + (f" (attempt {tries})" if tries > 1 else ""))
            self._say(f"{head}: {self._result(rec)}; ETA {format_duration(doc.eta_s)}")
        elif isinstance(doc, Event) and doc.kind in ("start", "resume", "end", "interrupted"):
            self._say(f"{doc.kind}: {doc.detail}")
        elif isinstance(doc, Event) and doc.kind == "rest_check":
            self._say(f"rest check: {doc.fields.get('check', {}).get('status', doc.detail)}")

    def _result(self, rec: StepRecord) -> str:
        if not rec.ok:
            return rec.reason
        ee = self.rig.end_effector
        s = rec.summary.get(ee)
        if s is None or s.position_mm is None:
            return f"{ee} not measured"
        x, y, z = s.position_mm
        return f"{ee} at ({x:.1f}, {y:.1f}, {z:.1f}) mm, tilt {s.tilt_deg:.1f} deg"

    def close(self) -> None:
        pass


def run_campaign(args: argparse.Namespace) -> int:
    _check_args(args.parser, args)
    if args.dry_run:
        if args.resume is not None:
            camp, resumed = session.load(args.resume)
            _dry_run(args, camp.rig, camp.plan, start=len(resumed.done))
        else:
            rig = _workable_rig(args)
            _dry_run(args, rig, _plan_from_args(rig, args), start=0)
        return 0
    if args.resume is not None:
        folder = args.resume
        if not folder.is_dir():
            raise CampaignError(f"{folder}: no such campaign folder" if not folder.exists()
                                else f"{folder}: not a folder (give the campaign folder, which "
                                     "holds journal.jsonl)")
        _check_writable(folder)
        # A campaign's recording is part of its record (frames, layout, what review and
        # reprocess read): a resume would rebuild it empty.
        require_recording(f"{folder / RECORDING_NAME}, part of the campaign's record,")
        with campaign_folder.lock(folder, "campaign --resume"):
            campaign_folder.remove_stale_staging(folder)
            checked = repair.check_resume(folder, remeasure=args.remeasure_steps,
                                          set_aside_lines=args.set_aside_lines,
                                          recover=args.recover_frames)
            for note in checked.notes:
                print(f"ruanvision: note: {note}", file=sys.stderr)
            camp = checked.campaign
            hardware = _open_checked(camp.rig, camp.plan, args)
            try:
                resumed = repair.apply(checked)
            except BaseException:
                hardware.close()
                raise
            return _finish(args, camp, hardware, resumed)
    rig = _workable_rig(args)
    plan = _plan_from_args(rig, args)
    folder = args.out if args.out is not None else session.default_folder(rig)
    require_recording(f"{folder / RECORDING_NAME}, part of the campaign's record,")
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise campaign_folder.not_writable(folder, exc, "a new campaign") from exc
    with campaign_folder.lock(folder, "campaign") as held:
        try:
            session.check_new_folder(folder)
            campaign_folder.remove_stale_staging(folder)
            hardware = _open_checked(rig, plan, args)
            try:
                camp = session.create(folder, rig, plan, hardware.description)
            except BaseException:
                hardware.close()
                raise
        except CampaignExists as exc:
            raise CampaignError(f"{exc}; use --resume {exc.folder} to continue it, or choose "
                                "another --out") from None
        except BaseException:
            if created:  # leave no empty folder behind a run that never began
                held.release()
                with contextlib.suppress(OSError):
                    (folder / campaign_folder.LOCK_NAME).unlink()
                    folder.rmdir()
            raise
        return _finish(args, camp, hardware, None)


def _workable_rig(args: argparse.Namespace) -> Rig:
    """The rig of a new campaign: refused with its errors in ``rig check``, warnings printed."""
    from ..rigcheck import require_workable

    rig = resolve_rig(args.rig)
    for finding in require_workable(rig):  # errors raise; the warnings are worth a look
        print(f"ruanvision: warning: {finding.line(rig.source)}", file=sys.stderr)
    return rig


def _open_checked(rig: Rig, plan: Plan, args: argparse.Namespace) -> session.Hardware:
    """The hardware, once the plan is known to stay within the limits its driver reports."""
    hardware = open_hardware(rig, args)
    try:
        reported = hardware.driver.limits
        if reported is not None:
            plan.check_limits(reported.max_on_s, reported.cooldown_s)
            plan.check_pwm(reported.pwm_mask)
    except BaseException:
        hardware.close()
        raise
    return hardware


def _finish(args: argparse.Namespace, camp: session.Campaign, hardware: session.Hardware,
            resumed: JournalContents | None) -> int:
    t0 = time.monotonic()
    result = _run(args, camp, hardware, resumed)
    if isinstance(result, int):
        return result  # stopped: the exit status
    _print_summary(args, camp, len(result.measured), wall_s=time.monotonic() - t0)
    return 0


def _dry_run(args: argparse.Namespace, rig: Rig, plan: Plan, start: int) -> None:
    """The plan, its limits checked, and the run's duration: the waiting it plans, plus the
    frames it renders, tracks and encodes, at costs measured on this machine now."""
    from ..campaign.estimate import estimate, measure_costs

    port = args.port or rig.driver.port
    limits = devices.expected_limits(port)
    if limits is not None:
        plan.check_limits(*limits)
    simulated = port == devices.SIM_PORT and not args.camera_device and not args.replay
    speed = (args.speed or rig.campaign.sim_speed) if simulated else 1.0
    est = estimate(plan, measure_costs(rig, plan, simulated=simulated), speed=speed, start=start,
                   rest_check=not args.no_rest_check)
    c = est.costs
    if args.json:
        print(json.dumps({
            "steps": len(plan) - start, "robot_time_s": plan.duration_s(start=start),
            "robot_time_worst_s": plan.duration_s(worst=True, start=start),
            "max_on_s": plan.max_on_time_s(), "plan": plan.to_dict()[start:],
            "estimate": {"total_s": round(est.total_s, 2), "waiting_s": round(est.waiting_s, 2),
                         "speed": speed, "frames": est.frames, "kept_frames": est.kept,
                         "render_s": c.render_s, "track_s": c.track_s, "encode_s": c.encode_s}}))
        return
    print(plan.describe(start=start))
    per_frame = (c.render_s or 0.0) + c.track_s
    print(f"estimated run: about {format_duration(est.total_s)} on this machine as it is now, "
          "if every step settles at its first chance and none is measured again:")
    print(f"  {format_duration(est.waiting_s)} waiting (the robot time"
          + (f" at {speed:g}x real time, the simulated rig" if simulated else "") + ")")
    print(f"  {format_duration(est.frames * per_frame)} for {est.frames} frames "
          + ("rendered and tracked" if simulated else "tracked")
          + f" at {per_frame:.3f} s each (measured just now"
          + (f": {c.render_s:.3f} s rendering, {c.track_s:.3f} s tracking)" if c.render_s is not None
             else " on simulated frames of the rig's size; add the cameras' own capture time)"))
    print(f"  {format_duration(est.kept * c.encode_s)} encoding the {est.kept} kept frames as JPEG "
          f"({c.encode_s:.3f} s each)")


def _bar_fits(stream: TextIO) -> bool:
    """Whether ``stream`` is a terminal a bar can be drawn on (a pseudo-terminal that reports
    no width, as some CI runners allocate, shows a bar as nothing at all)."""
    try:
        return stream.isatty() and os.get_terminal_size(stream.fileno()).columns > 0
    except (OSError, ValueError):
        return False


def _run(args: argparse.Namespace, camp: session.Campaign, hardware: session.Hardware,
         resumed: JournalContents | None) -> RunResult | int:
    """The campaign with its progress bar; a run stopped by the hardware or a signal is an
    exit status, after the one-line message that says how to resume it."""
    on_terminal = not args.no_progress and _bar_fits(sys.stderr)
    bar = ProgressBar(camp.plan, len(camp.done), enabled=on_terminal)
    # Without the bar, a line per step: on stdout, unless stdout carries --json's summary.
    displays: list[Subscriber] = [bar] if on_terminal else [
        StepLog(camp.rig, camp.plan, sys.stderr if args.json else sys.stdout)]
    try:
        with stop_on_sigterm(Terminated):
            return session.run(camp, hardware, subscribers=displays, resumed=resumed,
                               check_rest=not args.no_rest_check,
                               warn=lambda text: bar.bar.write(f"ruanvision: warning: {text}",
                                                               file=sys.stderr))
    except (DriverError, CameraError) as exc:
        # The hardware failed mid-run (a cable pulled, a camera gone): not a user mistake.
        bar.close()
        print(f"ruanvision: campaign stopped: {exc}; {_springs(camp)}; the completed steps are in "
              f"{camp.folder}; continue with: ruanvision campaign --resume {camp.folder}",
              file=sys.stderr)
        return 1
    except OSError as exc:
        if isinstance(exc, USER_OS_ERRORS):
            raise  # a file the system refuses: the command line's one line, exit 2
        # The machine failed under the run (a full disk, an I/O error): the journal is whole.
        bar.close()
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"ruanvision: campaign stopped: cannot write {where}{exc.strerror or exc}; "
              f"{_springs(camp)}; the completed steps are in {camp.folder}; continue, once that "
              f"is fixed, with: ruanvision campaign --resume {camp.folder}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, Terminated) as exc:
        bar.close()
        print(f"ruanvision: campaign stopped ({'SIGTERM' if isinstance(exc, Terminated) else 'Ctrl-C'}); "
              f"{_springs(camp)}; the completed steps are in {camp.folder}; continue with: "
              f"ruanvision campaign --resume {camp.folder}", file=sys.stderr)
        return EXIT_TERMINATED if isinstance(exc, Terminated) else 130
    finally:
        bar.close()


def _springs(camp: session.Campaign) -> str:
    """What the journal's last stop says of the springs (the board's STATUS, or its watchdog)."""
    try:
        events = read_journal(camp.folder / JOURNAL_NAME).events
        proof = next(e["springs_off"] for e in reversed(events) if isinstance(e.get("springs_off"), dict))
    except (CampaignError, StopIteration):
        return "springs: not confirmed off (see the journal)"
    if proof.get("confirmed_by") == "board":
        return f"springs are off ({proof.get('detail')}, journalled)"
    return f"springs: {proof.get('detail')}"


def _print_summary(args: argparse.Namespace, camp: session.Campaign, measured_now: int,
                   wall_s: float) -> None:
    """The dataset written from the journal, and what the campaign folder now holds."""
    from .. import dataset  # pandas: only once a campaign has run

    journal = camp.folder / JOURNAL_NAME
    contents = read_journal(journal)
    data_files = dataset.write(dataset.build(contents, str(journal)), camp.folder)
    failed = [s for s in contents.steps if s["status"] != "ok"]
    summary: dict[str, Any] = {
        "folder": str(camp.folder), "steps": len(contents.steps), "planned": len(camp.plan),
        "failed": [{"index": s["index"], "config": s["config"], "reason": s["reason"]} for s in failed],
        "measured_now": measured_now, "wall_s": round(wall_s, 2),
        "recording": str(camp.folder / RECORDING_NAME), "journal": str(journal),
        "measurements": str(camp.folder / MEASUREMENTS_NAME),
        "dataset": [str(f) for f in data_files],
        "next": _next_steps(args, camp)}
    if args.json:
        print(json.dumps(summary))
        return
    print(f"campaign {camp.folder}: {len(contents.steps)} of {len(camp.plan)} steps measured "
          f"({measured_now} in this run, {wall_s:.1f} s), {len(failed)} failed")
    for s in failed:
        print(f"  failed: step {s['index']} {s['config']}: {s['reason']}")
    print(f"  recording:    {summary['recording']}  (ruanvision review to open it)")
    print(f"  journal:      {summary['journal']}")
    print(f"  measurements: {summary['measurements']}")
    print(f"  dataset:      {', '.join(summary['dataset'])}  (COLUMNS.md says what each column means)")
    predict, report = summary["next"]
    print(f"next: compare it with the model's workspace:\n  {predict}\n  {report}")


def _next_steps(args: argparse.Namespace, camp: session.Campaign) -> list[str]:
    """The commands that compare the campaign with the PCC model of its rig, as a report."""
    rig: str | None = args.rig
    if rig is None and args.resume is not None and Path(str(camp.header.get("rig_file", ""))).is_file():
        rig = str(camp.header["rig_file"])
    folder = shlex.quote(str(camp.folder))
    predicted = shlex.quote(str(camp.folder / "predicted.csv"))
    return [f"ruanvision predict{f' --rig {shlex.quote(rig)}' if rig else ''} --out {predicted}",
            f"ruanvision report {folder} {predicted} --out {shlex.quote(str(camp.folder / 'report'))}"]
