"""Fault injection on the campaign folder (issue 16): each defect found there, as a test.

A campaign folder is the lab's only record of days of work: whatever is done to
it (frames removed or zeroed, a journal cut, edited or swapped, two runs at once,
RERUN=off, a folder that cannot be written), a refusal changes nothing, nothing
that is the only copy of a measurement is lost, and every answer is one line.

The folders are made with the fake driver, black 8x8 frames and the truth tracker
on a manual clock (milliseconds each); ``campaign --resume`` runs through the CLI
with that hardware, except where a test needs the real driver or real processes.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ruanvision.campaign import session
from ruanvision.campaign.journal import read_journal
from ruanvision.campaign.plan import build_plan
from ruanvision.cli import main
from ruanvision.clock import ManualClock
from ruanvision.configs import Configuration
from ruanvision.sim.robot import SimRobot
from tests.campaign_fakes import BlankCameraSource, FakeDriver, TruthTracker

CONFIGS = [Configuration.parse(c) for c in ("0/0", "A/0", "0/BC", "B/0")]
LOCK_NAME = ".ruanvision-lock"  # the folder's lock file (its content: who holds it)


def verify(d: Path) -> list[str]:
    """What is wrong with the folder (imported here, so that the tests before it run on
    versions without it)."""
    from ruanvision.campaign.repair import verify_folder

    return verify_folder(d)


def take_lock(d: Path, command: str):
    from ruanvision.campaign import folder

    return folder.lock(d, command)


class NoisyCameraSource(BlankCameraSource):
    """Frames of noise (8x8, or a noisy corner on black frames of the rig's size): every
    campaign's frames differ, as real ones do."""

    def __init__(self, rig, robot, clock, full_size=False):
        super().__init__(rig, robot, clock, full_size=full_size)
        self.rng = np.random.default_rng()

    def grab(self):
        frames = super().grab()
        for name, img in frames.images.items():
            img = img.copy()
            img[:8, :8] = self.rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
            frames.images[name] = img
        return frames


def fake_hardware(rig, full_size=False, **driver_kw):
    clock = ManualClock()
    robot = SimRobot(rig)
    source = NoisyCameraSource(rig, robot, clock, full_size)
    driver = FakeDriver(robot, clock, n_segments=rig.robot.n_segments, **driver_kw)
    return session.Hardware(driver=driver, cameras=source, tracker=TruthTracker(source, rig), clock=clock,
                            description={"driver": "fake", "cameras": "blank"}, close=driver.close)


def make_campaign(folder: Path, rig, configs=CONFIGS, unplug_at=None, full_size=False) -> Path:
    camp = session.create(folder, rig, build_plan(rig.robot.n_segments, rig.campaign, configs), {})
    hw = fake_hardware(rig, full_size, unplug_at=unplug_at)
    try:
        session.run(camp, hw, check_rest=False)
    except Exception:
        if unplug_at is None:
            raise
    return folder


@pytest.fixture(scope="module")
def templates(tmp_path_factory, sim_rig, sim3_rig):
    root = tmp_path_factory.mktemp("templates")
    return {
        "done": make_campaign(root / "done", sim_rig),
        "half": make_campaign(root / "half", sim_rig, unplug_at=3),  # steps 0 and 1 committed
        "other": make_campaign(root / "other", sim3_rig,
                               [Configuration.parse(c) for c in ("0/0/0", "A/0/0", "0/BC/0", "B/0/0")]),
        # for real processes: one frame a step, one step of two left to measure
        "short": make_campaign(root / "short", rig_with_frames(sim_rig, 1), CONFIGS[:2], unplug_at=2),
        # frames of the rig's size, for reprocess (which checks them against the rig)
        "full": make_campaign(root / "full", rig_with_frames(sim_rig, 1), CONFIGS[:3], full_size=True),
    }


def rig_with_frames(rig, frames):
    import tomlkit

    from ruanvision.rig import parse_rig

    doc = tomlkit.parse(rig.text)
    doc.setdefault("campaign", tomlkit.table())["frames"] = frames
    return parse_rig(tomlkit.dumps(doc), rig.source)


@pytest.fixture
def folder(templates, tmp_path):
    return lambda name="done": Path(shutil.copytree(templates[name], tmp_path / name))


@pytest.fixture
def fake_cli(monkeypatch):
    """The CLI's campaign runs on the fake hardware of the folder's rig."""
    monkeypatch.setattr("ruanvision.commands.campaign.open_hardware", lambda rig, args: fake_hardware(rig))


def snapshot(folder: Path) -> dict[str, str]:
    """Every file of the folder (the lock's information aside) and its SHA-256."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != LOCK_NAME}


def cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def resume(capsys, folder, *extra):
    return cli(capsys, "campaign", "--resume", folder, "--no-progress", "--no-rest-check", *extra)


def one_line_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if not ln.startswith("ruanvision: note:")]
    assert len(lines) == 1 and lines[0].startswith("ruanvision: error: "), err
    assert "Traceback" not in err
    return lines[0]


def journal_lines(folder: Path) -> list[str]:
    return (folder / "journal.jsonl").read_text().splitlines()


def write_lines(folder: Path, lines: list[str]) -> None:
    (folder / "journal.jsonl").write_text("\n".join(lines) + "\n")


def step_line(folder: Path, index: int) -> int:
    """0-based position in the file of step ``index``'s record."""
    return next(i for i, ln in enumerate(journal_lines(folder))
                if '"type":"step"' in ln and json.loads(ln)["index"] == index)


# -- defect 1: a failed --resume destroyed the recording and deleted measurements.csv ------

def _remove_a_frame(d: Path) -> None:
    (d / "frames" / "step-0001" / "front-0.jpg").unlink()


def _remove_frames(d: Path) -> None:
    shutil.rmtree(d / "frames")


def _step_99(d: Path) -> None:
    lines = journal_lines(d)
    i = step_line(d, 2)
    rec = json.loads(lines[i])
    rec["index"] = 99
    lines[i] = json.dumps(rec)
    write_lines(d, lines)


@pytest.mark.parametrize("damage", [_remove_a_frame, _remove_frames, _step_99])
def test_a_refused_resume_changes_nothing(folder, fake_cli, capsys, damage):
    d = folder()
    damage(d)
    before = snapshot(d)
    code, _, err = resume(capsys, d)
    assert code == 2
    line = one_line_error(err)
    assert ("nothing was changed" in line) or ("journal.jsonl:" in line)
    assert snapshot(d) == before  # campaign.rrd and measurements.csv included, byte for byte


# -- defect 2: no lock on the folder ---------------------------------------------------------

def test_a_second_writer_is_refused_with_the_holders_pid(folder, fake_cli, capsys):
    d = folder("half")
    before = snapshot(d)
    held = take_lock(d, "campaign --resume")
    try:
        for argv in (("campaign", "--resume", d, "--no-progress"), ("dataset", d)):
            code, _, err = cli(capsys, *argv)
            line = one_line_error(err)
            assert code == 2 and f"PID {os.getpid()}" in line and "campaign --resume" in line
            assert "started" in line
    finally:
        held.release()
    assert snapshot(d) == before
    assert resume(capsys, d)[0] == 0  # released: the folder is usable at once
    assert sorted(read_journal(d / "journal.jsonl").done) == [0, 1, 2, 3]


def test_a_lock_left_by_a_killed_run_is_taken_over(folder, fake_cli, capsys):
    d = folder("half")
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from pathlib import Path; from ruanvision.campaign import folder; "
        f"folder.lock(Path({str(d)!r}), 'campaign'); print('locked', flush=True); time.sleep(60)")],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        code, _, err = resume(capsys, d)
        assert code == 2 and f"PID {holder.pid}" in err
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()
    # Its lock file (with its PID) is still there: the kernel released the lock itself.
    assert str(holder.pid) in (d / LOCK_NAME).read_text()
    code, _, err = resume(capsys, d)
    assert code == 0, err
    assert sorted(read_journal(d / "journal.jsonl").done) == [0, 1, 2, 3]


def _start(argv, env):
    return subprocess.Popen([sys.executable, "-m", "ruanvision", *map(str, argv)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@pytest.mark.parametrize("pair", [
    ("resume", "resume"),
    ("resume", "dataset"),
    ("new", "new"),
])
def test_two_simultaneous_runs_leave_the_folder_valid(folder, tmp_path, pair):
    """Real processes, the simulated rig: one of them writes, the other is refused (or, for
    dataset, may also run before or after); the folder is valid either way."""
    d = folder("short") if "resume" in pair else tmp_path / "new"
    env = {**os.environ, "CI": "1"}
    argv = {"resume": ["campaign", "--resume", d, "--no-progress", "--no-rest-check", "--speed", "400"],
            "dataset": ["dataset", d],
            "new": ["campaign", "--out", d, "--configs", "0/0", "--frames", "1", "--no-progress",
                    "--no-rest-check", "--speed", "400"]}
    procs = [_start(argv[kind], env) for kind in pair]
    results = [(p.wait(timeout=180), *p.communicate()) for p in procs]
    codes = [r[0] for r in results]
    for code, _, err in results:
        assert code in (0, 2) and "Traceback" not in err, err
        if code == 2:
            assert "in use by another ruanvision (PID" in err or "already recorded here" in err, err
    if pair[1] != "dataset":
        assert sorted(codes) == [0, 2], results
    assert verify(d) == []
    contents = read_journal(d / "journal.jsonl")
    if codes[0] == 0:  # the campaign ran: it finished
        assert contents.done == set(range(len(contents.header["plan"])))


# -- defect 3: a corrupt frame silently replaced the good copy -----------------------------

def _zero(path: Path) -> bytes:
    good = path.read_bytes()
    path.write_bytes(b"\0" * len(good))
    return good


def test_a_corrupt_frame_is_named_then_recovered_from_the_recording(folder, fake_cli, capsys):
    d = folder()
    frame = d / "frames" / "step-0002" / "side-1.jpg"
    good = _zero(frame)
    before = snapshot(d)
    code, _, err = resume(capsys, d)
    line = one_line_error(err)
    assert code == 2 and "step 2 (0/BC) camera side frame 1" in line and "SHA-256" in line
    assert "--recover-frames" in line and "--remeasure-steps 2" in line
    assert snapshot(d) == before  # the recording still holds the good copy
    code, _, err = resume(capsys, d, "--recover-frames")
    assert code == 0, err
    assert "1 frame(s) recovered from the recording, each verified against its SHA-256" in err
    assert frame.read_bytes() == good
    assert verify(d) == []


def test_a_frame_no_recording_holds_is_measured_again_and_the_old_one_kept(folder, fake_cli, capsys):
    d = folder()
    frame = d / "frames" / "step-0001" / "front-0.jpg"
    zeroed = b"\0" * len(frame.read_bytes())
    frame.write_bytes(zeroed)
    (d / "campaign.rrd").unlink()
    code, _, err = resume(capsys, d, "--recover-frames")
    assert code == 2 and "hold no copy" in one_line_error(err) and "--remeasure-steps 1" in err
    old = json.loads(journal_lines(d)[step_line(d, 1)])
    code, _, err = resume(capsys, d, "--remeasure-steps", "1")
    assert code == 0, err
    contents = read_journal(d / "journal.jsonl")
    assert sorted(contents.done) == [0, 1, 2, 3]
    assert [s.record["time"] for s in contents.set_aside] == [old["time"]]  # kept, set aside
    assert contents.steps[-1]["index"] == 1 and contents.steps[-1]["time"] != old["time"]
    kept = list((d / "kept").glob("*/frames/step-0001/front-0.jpg"))
    assert len(kept) == 1 and kept[0].read_bytes() == zeroed  # nothing deleted
    assert verify(d) == []


def test_reprocess_names_the_step_and_camera_of_a_corrupt_frame(folder, tmp_path, monkeypatch, sim_rig):
    """A recording whose copy of a frame is not the committed one: that step is skipped, saying
    which camera and frame, and the others are re-processed."""
    from ruanvision.campaign import outputs
    from ruanvision.campaign.recording import RerunRecording
    from ruanvision.review import reprocess as rp
    from ruanvision.review.rrd import open_recording
    from tests.campaign_fakes import TruthTracker as Tracker

    d = folder("full")
    _zero(d / "frames" / "step-0002" / "front-0.jpg")
    camp, contents = session.load(d)
    # What the old code did: rebuild the recording from the frames on disk, unchecked.
    monkeypatch.setattr(session, "load_jpegs", lambda f, record, cams: [
        {cam: (outputs.step_dir(f, record.index) / outputs.frame_file(cam, k)).read_bytes() for cam in cams}
        for k in range(len(record.frames))])
    bad = tmp_path / "bad.rrd"
    rec = RerunRecording(bad, camp.rig)
    session.replay(camp, contents, rec)
    rec.close()
    monkeypatch.undo()
    source = BlankCameraSource(sim_rig, SimRobot(sim_rig), ManualClock())
    source.grab()
    with open_recording(bad) as opened:
        result = rp.reprocess(opened, tmp_path / "re", tracker_factory=lambda rig: Tracker(source, rig))
    assert result.steps == 2
    assert result.skipped == ((2, "camera front frame 0 in the recording: its SHA-256 is not the "
                                   "committed frame's"),)


def test_a_journal_without_frame_hashes_still_resumes_with_a_warning(folder, fake_cli, capsys):
    d = folder("half")
    lines = journal_lines(d)
    for i, ln in enumerate(lines):
        rec = json.loads(ln)
        rec.pop("frame_digests", None)
        rec.pop("campaign_id", None)
        rec.pop("rig_sha256", None)
        lines[i] = json.dumps(rec)
    write_lines(d, lines)
    code, _, err = resume(capsys, d)
    assert code == 0, err
    assert "2 step(s) were recorded before frames were hashed" in err
    assert sorted(read_journal(d / "journal.jsonl").done) == [0, 1, 2, 3]
    # ... and a zeroed frame of such a step is still caught (it is no JPEG)
    _zero(d / "frames" / "step-0000" / "side-0.jpg")
    code, _, err = resume(capsys, d)
    assert code == 2 and "not a whole JPEG" in one_line_error(err)


def test_frames_of_a_step_the_journal_does_not_hold_go_aside_and_the_step_is_measured_anew(
        folder, fake_cli, capsys):
    """A run stopped between writing a step's frames and committing it leaves a frame folder
    the journal holds no record of; here one whose camera file is a folder too (written
    over, the resume stopped half-way with exit 2 and left a half-built frame). The resume
    keeps that folder aside, whole, and measures the step into a new one."""
    d = folder("half")
    stale = d / "frames" / "step-0002"
    stale.mkdir(parents=True, exist_ok=True)
    (stale / "front-0.jpg").write_bytes(b"stale")
    (stale / "side-0.jpg").mkdir()
    code, _, err = resume(capsys, d)
    assert code == 0, err
    assert "1 frame folder(s) of steps the journal holds no record of" in err
    assert sorted(read_journal(d / "journal.jsonl").done) == [0, 1, 2, 3]
    kept = list((d / "kept").glob("*/frames/step-0002"))
    assert len(kept) == 1 and (kept[0] / "front-0.jpg").read_bytes() == b"stale"
    assert (stale / "side-0.jpg").is_file() and (stale / "side-0.jpg").read_bytes()[:2] == b"\xff\xd8"
    assert not list(d.glob("frames/step-*/.*.new"))
    assert verify(d) == []


def test_a_file_that_cannot_be_swapped_in_leaves_no_half_built_replacement(tmp_path):
    from ruanvision.campaign.folder import write_atomically

    (tmp_path / "side-0.jpg").mkdir()  # a folder where the file goes
    with pytest.raises(IsADirectoryError):
        write_atomically(tmp_path / "side-0.jpg", b"\xff\xd8")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["side-0.jpg"]


# -- defect 5: a journal, frames or recording of another campaign ---------------------------

@pytest.mark.parametrize("name", ["journal.jsonl", "campaign.rrd"])
def test_a_journal_or_recording_of_another_campaign_is_refused(name, folder, templates, fake_cli, capsys):
    d = folder()
    shutil.copy(templates["other"] / name, d / name)
    before = snapshot(d)
    code, _, err = resume(capsys, d)
    line = one_line_error(err)
    assert code == 2 and "not from the same campaign" in line and "nothing was changed" in line
    assert snapshot(d) == before


def test_with_no_recording_to_tell_the_frames_refuse_a_journal_of_another_campaign(
        folder, templates, fake_cli, capsys):
    d = folder()
    shutil.copy(templates["other"] / "journal.jsonl", d / "journal.jsonl")
    (d / "campaign.rrd").unlink()
    before = snapshot(d)
    code, _, err = resume(capsys, d)
    assert code == 2 and "none of the frames is the one the journal recorded" in one_line_error(err)
    assert snapshot(d) == before


def test_frames_of_another_campaign_are_refused(folder, templates, fake_cli, capsys):
    d = folder()
    other = folder("half")
    # the same plan, steps 0 and 1 measured by another campaign: its frames differ
    shutil.rmtree(d / "frames" / "step-0001")
    shutil.copytree(other / "frames" / "step-0001", d / "frames" / "step-0001")
    code, _, err = resume(capsys, d)
    line = one_line_error(err)
    assert code == 2 and "step 1 (A/0) camera front frame 0" in line and "committed" in line
    assert "--remeasure-steps 1" in line and "step 0" not in line


def test_the_header_says_who_the_campaign_is(folder):
    from ruanvision.campaign.journal import rig_sha256

    h = read_journal(folder() / "journal.jsonl").header
    assert len(h["campaign_id"]) == 36 and len(h["recording_id"]) == 36
    assert h["rig_sha256"] == rig_sha256(h["rig_text"])


# -- defects 6 and 10: journal lines of the wrong shape -------------------------------------

def _replace_step(index, change):
    def damage(d: Path) -> None:
        lines = journal_lines(d)
        i = step_line(d, index)
        lines[i] = change(lines[i])
        write_lines(d, lines)
    return damage


def _edit(**changes):
    def change(line):
        rec = json.loads(line)
        for k, v in changes.items():
            if v is None:
                rec.pop(k)
            else:
                rec[k] = v
        return json.dumps(rec)
    return change


# Line 1 is the campaign record, 2 the start event, 3 step 0, 4 step 1.
DAMAGE = {
    "bare step": (_replace_step(1, lambda ln: '{"type":"step"}'), ":4: a step record without an index",
                  "--set-aside-lines 4"),
    "list": (_replace_step(1, lambda ln: "[1,2,3]"), ":4: a list ([1, 2, 3]), not a journal record",
             "--set-aside-lines 4"),
    "index two": (_replace_step(1, _edit(index="two")), ":4: step index 'two' is not a whole number",
                  "--set-aside-lines 4"),
    "index 99": (_replace_step(1, _edit(index=99)), ":4: step index 99 is not a step of the plan (0 to 3)",
                 "--set-aside-lines 4"),
    "cut mid-journal": (_replace_step(1, lambda ln: ln[: len(ln) // 2]), ":4: not JSON",
                        "--set-aside-lines 4"),
    "no frames": (_replace_step(1, _edit(frames=None)), ":4: step 1 has no frames",
                  "--remeasure-steps 1"),
    "wrong config": (_replace_step(1, _edit(config="B/0")), ":4: step 1 is recorded as configuration",
                     "--remeasure-steps 1"),
    "positions of four numbers": (
        _replace_step(1, lambda ln: ln.replace('"position_mm":[', '"position_mm":[1,', 1)),
        ":4: step 1's record is malformed", "--remeasure-steps 1"),
    "twice": (lambda d: write_lines(d, [*journal_lines(d), journal_lines(d)[step_line(d, 1)]]),
              "step 1 is recorded twice (lines 4 and", "--remeasure-steps 1"),
}


@pytest.mark.parametrize("name", DAMAGE)
def test_a_damaged_journal_line_is_one_line_naming_it_and_its_repair(name, folder, fake_cli, capsys):
    damage, said, fix = DAMAGE[name]
    d = folder()
    assert step_line(d, 1) == 3
    damage(d)
    before = snapshot(d)
    n_lines = len(journal_lines(d))
    for argv in (("campaign", "--resume", d, "--no-progress"), ("dataset", d),
                 ("campaign", "--resume", d, "--dry-run")):
        code, _, err = cli(capsys, *argv)
        line = one_line_error(err)
        assert code == 2 and f"{d / 'journal.jsonl'}" in line and said in line, line
        assert fix in line, line
    assert snapshot(d) == before
    # the repair it names: the damaged line stays in the journal; step 1 is measured again
    code, _, err = resume(capsys, d, *fix.split())
    assert code == 0, err
    contents = read_journal(d / "journal.jsonl")
    assert sorted(contents.done) == [0, 1, 2, 3] and contents.steps[-1]["index"] == 1
    assert len(journal_lines(d)) > n_lines and verify(d) == []


def test_reprocess_of_an_older_recording_with_a_damaged_journal_beside_it(folder, tmp_path, capsys):
    """An older recording keeps no records: reprocess reads the journal beside it, checked."""
    from rerun.chunk import RrdReader

    d = folder()
    old = d / "old.rrd"
    RrdReader(d / "campaign.rrd").stream().drop(content=["/steps", "/campaign"]).write_rrd(
        old, application_id="ruanvision",
        recording_id=read_journal(d / "journal.jsonl").header["recording_id"])
    _step_99(d)
    code, _, err = cli(capsys, "reprocess", old, "--out", tmp_path / "re", "--no-progress")
    line = one_line_error(err)
    assert code == 2 and f"{d / 'journal.jsonl'}:5: step index 99 is not a step of the plan" in line
    assert not (tmp_path / "re").exists()


def test_reprocess_skips_a_step_whose_record_in_the_recording_is_damaged(folder, tmp_path, sim_rig):
    from ruanvision.review import reprocess as rp
    from ruanvision.review.rrd import open_recording

    d = folder("full")
    source = BlankCameraSource(sim_rig, SimRobot(sim_rig), ManualClock())
    source.grab()
    with open_recording(d / "campaign.rrd") as opened:
        real = rp.campaign_source(opened)
        real.records[1]["config"] = "B/0"  # as a damaged copy in the recording would read
        original = rp.campaign_source
        rp.campaign_source = lambda o: real
        try:
            result = rp.reprocess(opened, tmp_path / "re",
                                  tracker_factory=lambda rig: TruthTracker(source, rig))
        finally:
            rp.campaign_source = original
    assert result.steps == 2
    assert result.skipped[0][0] == 1 and "its record is damaged: step 1 is recorded as configuration 'B/0'" \
        in result.skipped[0][1]


# -- defect 9: an empty or partial journal header -------------------------------------------

@pytest.mark.parametrize("content", [b"", b'{"type":"campaign","format":1,"na'])
def test_a_journal_without_a_whole_header_gets_one_answer(tmp_path, fake_cli, capsys, content):
    d = tmp_path / "c"
    d.mkdir()
    (d / "journal.jsonl").write_bytes(content)
    code, _, err = resume(capsys, d)
    line = one_line_error(err)
    assert code == 2 and "holds no campaign yet" in line and f"--out {d}" in line
    code, _, err = cli(capsys, "dataset", d)
    assert code == 2 and "holds no campaign yet" in one_line_error(err)
    code, _, err = cli(capsys, "campaign", "--out", d, "--configs", "0/0,A/0", "--no-progress",
                       "--no-rest-check")
    assert code == 0, err  # what both said: start it again with --out
    assert sorted(read_journal(d / "journal.jsonl").done) == [0, 1]


def test_a_journal_is_created_whole_or_not_at_all(tmp_path, sim_rig, monkeypatch):
    from ruanvision.campaign import journal

    def fail(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(journal.os, "link", fail)
    with pytest.raises(Exception, match="No space left"):
        session.create(tmp_path / "c", sim_rig, build_plan(2, sim_rig.campaign, CONFIGS), {})
    assert not (tmp_path / "c" / "journal.jsonl").exists()


# -- defect 10: the lesser ones --------------------------------------------------------------

def test_after_a_mid_journal_cut_the_old_recording_is_kept_and_the_lost_steps_named(
        folder, fake_cli, capsys):
    d = folder()
    old_rrd = (d / "campaign.rrd").read_bytes()
    lines = journal_lines(d)
    del lines[step_line(d, 1): step_line(d, 2) + 1]  # steps 1 and 2 lost from the journal
    write_lines(d, lines)
    code, _, err = resume(capsys, d)
    assert code == 0, err
    assert "holds step(s) 1-2 that the journal does not" in err
    assert "step(s) 1-2 will be measured again" in err
    kept = list((d / "kept").glob("*/campaign.rrd"))
    assert len(kept) == 1 and kept[0].read_bytes() == old_rrd
    assert verify(d) == []


def test_rerun_off_refuses_to_start_a_campaign_it_could_not_record(tmp_path, folder, fake_cli, capsys,
                                                                    monkeypatch):
    monkeypatch.setenv("RERUN", "off")
    code, _, err = cli(capsys, "campaign", "--out", tmp_path / "new", "--configs", "0/0", "--no-progress")
    assert code == 2 and "RERUN=off" in one_line_error(err) and "campaign.rrd" in err
    assert not (tmp_path / "new").exists()
    d = folder()
    before = snapshot(d)
    code, _, err = resume(capsys, d)
    assert code == 2 and "RERUN=off" in one_line_error(err)
    assert snapshot(d) == before


def test_a_folder_that_cannot_be_written_is_one_line(folder, fake_cli, capsys, monkeypatch):
    d = folder()
    before = snapshot(d)
    real_open = os.open

    def denied(path, flags, *args):  # what a user without write permission gets
        if str(path).endswith(LOCK_NAME) or (flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT)
                                                             and str(d) in str(path)):
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", denied)
    for argv in (("campaign", "--resume", d, "--no-progress"), ("dataset", d)):
        code, _, err = cli(capsys, *argv)
        line = one_line_error(err)
        assert code == 2 and f"{d}: not writable (Permission denied)" in line
    monkeypatch.undo()
    assert snapshot(d) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_one_line(folder, fake_cli, capsys):
    d = folder()
    for p in [d, *d.rglob("*")]:
        p.chmod(p.stat().st_mode & ~0o222)
    try:
        code, _, err = resume(capsys, d)
        assert code == 2 and "not writable" in one_line_error(err)
    finally:
        for p in [d, *d.rglob("*")]:
            p.chmod(p.stat().st_mode | 0o200)


def test_a_failed_rebuild_changes_nothing(folder, fake_cli, capsys, monkeypatch):
    d = folder()
    before = snapshot(d)
    from ruanvision.campaign import recording

    def full(self, *a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recording.RecordingWriter, "log_step", full)
    code, _, err = resume(capsys, d)
    assert code == 2 and "No space left on device" in one_line_error(err)
    assert "nothing was changed" in err
    assert snapshot(d) == before
    assert not list(d.glob(".*.new"))  # no half-built replacement left behind


def test_dataset_files_are_swapped_in_whole(folder, capsys, monkeypatch):
    import pandas as pd

    d = folder()
    assert cli(capsys, "dataset", d)[0] == 0
    before = snapshot(d)

    def full(self, *a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_csv", full)
    code, _, err = cli(capsys, "dataset", d)
    assert code == 2 and "the files already there are as they were" in one_line_error(err)
    assert snapshot(d) == before


# -- the springs proven off on every stop ---------------------------------------------------

def _real_driver_hardware(rig, tracker_kw=None):
    import dataclasses

    from ruanvision.clock import SimClock
    from ruanvision.devices import open_driver
    from tests.campaign_fakes import RecordingSource

    clock = SimClock(400.0)
    robot = SimRobot(rig)
    source = RecordingSource(rig, robot, clock)
    # One reconnection attempt: a board that is gone is not waited for.
    spec = dataclasses.replace(rig.driver, settings=dataclasses.replace(
        rig.driver.settings, reconnect_attempts=1, reconnect_delay_s=0.0))
    driver = open_driver(spec, 2, robot=robot, clock=clock)
    tracker = TruthTracker(source, rig)
    return session.Hardware(driver=driver, cameras=source, tracker=tracker, clock=clock,
                            description={"driver": "sim"}, close=driver.close), driver, tracker, robot


def test_a_normal_end_journals_the_boards_status_after_off(tmp_path, sim_rig):
    hw, *_ = _real_driver_hardware(sim_rig)
    camp = session.create(tmp_path / "c", sim_rig, build_plan(2, sim_rig.campaign, CONFIGS[1:2]), {})
    session.run(camp, hw, check_rest=False)
    end = read_journal(tmp_path / "c" / "journal.jsonl").events[-1]
    assert end["kind"] == "end"
    proof = end["springs_off"]
    assert proof["confirmed_by"] == "board" and proof["on_mask"] == 0 and proof["springs_on"] == []
    assert proof["detail"] == "the board reports every spring off"


def test_ctrl_c_journals_the_boards_status_after_off(tmp_path, sim_rig):
    hw, _, tracker, robot = _real_driver_hardware(sim_rig)
    tracker.raise_at, tracker.exc = 4, KeyboardInterrupt()
    camp = session.create(tmp_path / "c", sim_rig, build_plan(2, sim_rig.campaign, CONFIGS[1:3]), {})
    with pytest.raises(KeyboardInterrupt):
        session.run(camp, hw, check_rest=False)
    stop = read_journal(tmp_path / "c" / "journal.jsonl").events[-1]
    assert stop["kind"] == "interrupted" and stop["springs_off"]["confirmed_by"] == "board"
    assert stop["springs_off"]["on_mask"] == 0 and robot.mask == 0


def test_a_lost_link_journals_that_the_watchdog_cuts_within_its_time(tmp_path, sim_rig):
    from ruanvision.errors import DriverDisconnected

    hw, driver, tracker, _ = _real_driver_hardware(sim_rig)
    watchdog_s = driver.limits.watchdog_s
    original = tracker.track

    def unplug(images):
        if tracker.calls == 3:
            driver.device.stop()  # the board is gone mid-step
        return original(images)

    tracker.track = unplug
    camp = session.create(tmp_path / "c", sim_rig, build_plan(2, sim_rig.campaign, CONFIGS[1:3]), {})
    with pytest.raises(DriverDisconnected):
        session.run(camp, hw, check_rest=False)
    stop = read_journal(tmp_path / "c" / "journal.jsonl").events[-1]
    proof = stop["springs_off"]
    assert stop["kind"] == "interrupted" and proof["confirmed_by"] == "watchdog"
    assert proof["watchdog_s"] == watchdog_s
    assert f"{watchdog_s:g} s after the host's last line" in proof["detail"]


def test_the_lock_is_held_for_the_whole_run(folder, monkeypatch, capsys):
    """While a resume measures, the folder is locked (checked from inside the run)."""
    d = folder("half")
    seen = []

    def hardware(rig, args):
        hw = fake_hardware(rig)
        grab = hw.cameras.grab

        def spy():
            fd = os.open(d / LOCK_NAME, os.O_RDWR)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                seen.append("free")
            except BlockingIOError:
                seen.append("held")
            finally:
                os.close(fd)
            return grab()

        hw.cameras.grab = spy
        return hw

    monkeypatch.setattr("ruanvision.commands.campaign.open_hardware", hardware)
    t0 = time.monotonic()
    assert resume(capsys, d)[0] == 0
    assert seen and set(seen) == {"held"} and time.monotonic() - t0 < 60


def test_no_file_in_the_folder_can_block_a_run(folder, fake_cli, capsys):
    """FIFOs where the recording and the next step's frame go: the run neither blocks nor
    loses the FIFO (kept aside); a FIFO as the journal is one line."""
    d = folder("half")
    os.mkfifo(d / "campaign.rrd.x")
    (d / "campaign.rrd").unlink()
    os.rename(d / "campaign.rrd.x", d / "campaign.rrd")
    (d / "frames" / "step-0002").mkdir(parents=True, exist_ok=True)
    os.mkfifo(d / "frames" / "step-0002" / "front-0.jpg")
    code, _, err = resume(capsys, d)
    assert code == 0, err
    assert "is not a regular file" in err and list((d / "kept").glob("*/campaign.rrd"))
    assert verify(d) == []
    e = folder("done")
    (e / "journal.jsonl").unlink()
    os.mkfifo(e / "journal.jsonl")
    code, _, err = resume(capsys, e)
    assert code == 2 and "not a regular file" in one_line_error(err)
