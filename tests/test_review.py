"""Reviewing recordings: the summary reads back what the campaign measured, repair, re-processing,
the headless screenshot and the web viewer in headless Chromium.

One simulated campaign (3 configurations, one failing) is run once for the module; every test
works on copies of it. Tests that need Chromium or a Vulkan driver skip when the Debian
package is missing, and fail instead when RUANVISION_REQUIRE_BROWSER=1 (as in CI).
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from ruanvision import cli, dataset
from ruanvision.campaign import session
from ruanvision.campaign.journal import read_journal
from ruanvision.campaign.plan import build_plan
from ruanvision.campaign.runner import decode_jpeg
from ruanvision.clock import ManualClock
from ruanvision.configs import Configuration
from ruanvision.errors import RecordingError
from ruanvision.review import reprocess as rp
from ruanvision.review.rrd import has_footer, open_recording
from ruanvision.review.summary import summarize
from ruanvision.sim.robot import SimRobot
from tests.campaign_fakes import FakeBand, FakeDriver, FakeResult, RecordingSource, TruthTracker

REPO = Path(__file__).resolve().parent.parent
CONFIGS = ("0/0", "A/0", "0/BC")
FAILING = "0/BC"  # seg2 "not seen" in this configuration
REQUIRE = os.environ.get("RUANVISION_REQUIRE_BROWSER") == "1"


def need(ok: bool, reason: str) -> None:
    """Skip without the package, unless CI requires it: then it is a failure."""
    if ok:
        return
    if REQUIRE:
        pytest.fail(f"{reason} (RUANVISION_REQUIRE_BROWSER=1)")
    pytest.skip(reason)


# -- the campaign -------------------------------------------------------------------

class _FailOneConfig(TruthTracker):
    """The truth tracker, but seg2 is not found while the springs of FAILING are on."""

    def __init__(self, source, rig, driver):
        super().__init__(source, rig)
        self.driver = driver
        self.mask = Configuration.parse(FAILING).mask

    def track(self, images):
        result = super().track(images)
        if self.driver.calls and self.driver.calls[-1] == ("set", self.mask):
            result.markers[1] = {"name": "seg2", "found": False, "reason": "not seen by camera side"}
        return result


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, sim_rig):
    """A finished simulated campaign folder (journal, frames, campaign.rrd, measurements, dataset)."""
    folder = tmp_path_factory.mktemp("review") / "camp"
    settings = session.replace_settings(sim_rig.campaign, retries=0)
    plan = build_plan(2, settings, [Configuration.parse(c) for c in CONFIGS])
    clock = ManualClock()
    robot = SimRobot(sim_rig)
    source = RecordingSource(sim_rig, robot, clock)
    driver = FakeDriver(robot, clock)
    tracker = _FailOneConfig(source, sim_rig, driver)
    hw = session.Hardware(driver=driver, cameras=source, tracker=tracker, clock=clock,
                          description={"driver": "fake", "cameras": "sim"}, close=driver.close)
    session.run(session.create(folder, sim_rig, plan, hw.description), hw)
    dataset.write(dataset.build(read_journal(folder / "journal.jsonl")), folder)
    return folder


@pytest.fixture
def journal(campaign):
    return read_journal(campaign / "journal.jsonl")


def run_cli(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def rerun_children() -> list[int]:
    """Processes of ours (children and their descendants) still alive: must be none after a test."""
    me, found = os.getpid(), []
    parents: dict[int, int] = {}
    for stat in glob.glob("/proc/[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = Path(stat).read_text().rsplit(")", 1)[1].split()
            if fields[0] != "Z":
                parents[int(stat.split("/")[2])] = int(fields[1])
    for pid in parents:
        p = pid
        while p in parents and p > 1:
            p = parents[p]
            if p == me:
                found.append(pid)
                break
    return found


# -- summary --------------------------------------------------------------------------

def test_the_summary_reads_back_what_the_campaign_measured(campaign, journal):
    with open_recording(campaign / "campaign.rrd") as opened:
        assert not opened.repaired and opened.note is None
        s = summarize(opened)
    assert s.recording_id == journal.header["recording_id"] and s.rig_name == "ruan-2seg-sim"
    assert s.markers == ("seg1", "seg2") and s.cameras == ("front", "side") and s.step_source == "steps"
    assert s.kind == "campaign"
    assert [st.index for st in s.steps] == [r["index"] for r in journal.steps]
    for st, rec in zip(s.steps, journal.steps, strict=True):
        assert (st.config, st.repeat, st.status, st.reason) == (
            rec["config"], rec["repeat"], rec["status"], rec["reason"])
        assert st.frames == len(rec["frames"]) == 3
        assert st.springs_on == Configuration.parse(rec["config"]).springs
        for m in st.markers:
            want = rec["summary"][m.name]
            assert m.found == bool(want["n"])
            if m.found:
                # positions travel as float32 in the recording
                np.testing.assert_allclose(m.position_mm, want["position_mm"], atol=1e-3)
                assert m.tilt_deg == pytest.approx(want["tilt_deg"], abs=1e-9)
                assert m.reprojection_px == pytest.approx(want["reprojection_px"], abs=1e-9)
    failed = [st for st in s.steps if st.status == "failed"]
    assert [st.config for st in failed] == [FAILING]
    assert "seg2 not found (not seen by camera side)" in failed[0].reason
    assert failed[0].found == ("seg1",)


def test_the_recording_opens_on_the_step_timeline_at_its_last_step(campaign):
    from rerun.blueprint.components import PlayState
    from rerun.chunk import RrdReader

    reader = RrdReader(campaign / "campaign.rrd")
    [store] = reader.blueprints()
    panel: dict[str, object] = {}
    for chunk in reader.stream(store=store).filter(content="/time_panel").to_chunks():
        for row in chunk.to_record_batch().to_pylist():
            panel.update({k: v for k, v in row.items() if k.startswith("TimePanelBlueprint:")})
    assert panel["TimePanelBlueprint:timeline"] == ["step"]
    # following: the viewer moves to the last step as the data arrives (0.41 has no time cursor)
    assert panel["TimePanelBlueprint:play_state"] == [PlayState.Following.value]


def test_summary_command_prints_the_table_and_json(campaign, journal, capsys):
    code, out, err = run_cli(capsys, "review", campaign / "campaign.rrd", "--summary")
    assert code == 0 and err == ""
    assert "3 step(s): 2 ok, 1 failed" in out
    assert f"step 2 {FAILING}: failed: seg2 not found (not seen by camera side)" in out
    rest = journal.steps[0]["summary"]["seg2"]["position_mm"]
    assert f"{rest[2]:8.2f}" in out  # the rest height of seg2, as measured
    code, out, _ = run_cli(capsys, "review", campaign / "campaign.rrd", "--summary", "--json")
    data = json.loads(out)
    assert data["counts"] == {"steps": 3, "ok": 2, "failed": 1, "incomplete": 0}
    assert [st["config"] for st in data["steps"]] == list(CONFIGS)
    assert data["steps"][2]["markers"][1] == {"name": "seg2", "found": False}


def test_an_older_recording_without_step_records_is_summarised_from_its_log(campaign, journal, tmp_path):
    from rerun.chunk import RrdReader

    old = tmp_path / "old.rrd"
    RrdReader(campaign / "campaign.rrd").stream().drop(content=["/steps", "/campaign"]).write_rrd(
        old, application_id="ruanvision", recording_id=journal.header["recording_id"])
    with open_recording(old) as opened:
        s = summarize(opened)
    assert s.step_source == "log" and s.rig_name is None
    assert [(st.config, st.status, st.reason) for st in s.steps] == [
        (r["config"], r["status"], r["reason"]) for r in journal.steps]


# -- repair ---------------------------------------------------------------------------

def test_a_recording_cut_short_is_repaired_and_still_reviewed(campaign, journal, tmp_path, capsys):
    data = (campaign / "campaign.rrd").read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(len(data) * 0.75)])  # mid-message, as a crash mid-write leaves it
    assert not has_footer(cut)
    code, out, err = run_cli(capsys, "review", cut, "--summary")
    assert code == 0, err
    assert "has no footer" in out and "repaired copy" in out
    code, out, _ = run_cli(capsys, "review", cut, "--summary", "--json")
    s = json.loads(out)
    assert s["repaired"] is True and "rerun rrd optimize" in s["note"]
    complete = [st for st in s["steps"] if st["status"] != "incomplete"]
    assert 1 <= len(complete) < 3
    for st, rec in zip(complete, journal.steps, strict=False):
        assert (st["config"], st["status"]) == (rec["config"], rec["status"])
        np.testing.assert_allclose(st["markers"][0]["position_mm"],
                                   rec["summary"]["seg1"]["position_mm"], atol=1e-3)
    assert cut.read_bytes() == data[: int(len(data) * 0.75)]  # the original is never written


_WRITER = """
import sys, time
sys.path.insert(0, {repo!r})
from pathlib import Path
import dataclasses
from ruanvision.campaign import session
from ruanvision.campaign.recording import RerunRecording
folder = Path({folder!r})
camp, contents = session.load(folder)
camp = dataclasses.replace(camp, header={{**camp.header, "name": "killed"}})
w = RerunRecording(Path({out!r}), camp.rig)
session.replay(camp, dataclasses.replace(contents, steps=contents.steps[:2], events=[]), w)
w.writer.rec.flush()
print("ready", flush=True)
time.sleep(60)
"""


def test_a_recording_whose_writer_was_killed_is_repaired(campaign, tmp_path, capsys):
    out = tmp_path / "killed.rrd"
    code = _WRITER.format(repo=str(REPO), folder=str(campaign), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "CI": "1"})
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    finally:
        proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
    assert not has_footer(out)
    code, text, err = run_cli(capsys, "review", out, "--summary", "--json")
    assert code == 0, err
    s = json.loads(text)
    assert s["repaired"] and [st["config"] for st in s["steps"]] == list(CONFIGS[:2])
    assert all(st["status"] == "ok" and st["frames"] == 3 for st in s["steps"])


# -- bad input ------------------------------------------------------------------------

def test_bad_input_is_one_line_and_status_2(campaign, tmp_path, capsys):
    notrrd = tmp_path / "notes.rrd"
    notrrd.write_text("not a recording\n")
    for argv, message in [
        (("review", tmp_path / "missing.rrd", "--summary"), "no such recording"),
        (("review", notrrd, "--summary"), "not a Rerun recording"),
        (("review", tmp_path, "--summary"), "not a file"),
        (("reprocess", tmp_path / "missing.rrd", "--out", tmp_path / "o"), "no such recording"),
        (("reprocess", campaign / "campaign.rrd", "--out", campaign), "already recorded here"),
    ]:
        code, out, err = run_cli(capsys, *argv)
        assert code == 2 and out == "", argv
        assert err.count("\n") == 1 and message in err, err


def test_a_port_in_use_is_refused(campaign, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code, _, err = run_cli(capsys, "review", campaign / "campaign.rrd", "--web", "--port", port)
    assert code == 2 and f"port {port} on 127.0.0.1 is in use" in err and err.count("\n") == 1
    assert rerun_children() == []


def test_conflicting_flags_are_usage_errors(campaign, capsys):
    for argv in (["--json"], ["--step", "1"], ["--web", "--summary"], ["--summary", "--port", "9"]):
        with pytest.raises(SystemExit) as exc:
            cli.main(["review", str(campaign / "campaign.rrd"), *argv])
        assert exc.value.code == 2
    capsys.readouterr()


# -- re-processing ----------------------------------------------------------------------

def _key(images) -> str:
    h = hashlib.sha256()
    for name in sorted(images):
        h.update(name.encode())
        h.update(np.ascontiguousarray(images[name]).tobytes())
    return h.hexdigest()


class ReplayTracker:
    """Says of each frame what the campaign's tracker said of it, recognising the frame by its pixels.

    It knows the kept JPEGs (decoded) of every step; an image it never saw, or the cameras'
    images paired wrongly, raises. ``shift_mm`` moves every found marker.
    """

    def __init__(self, folder: Path, steps, cameras, shift_mm=(0.0, 0.0, 0.0)):
        self.answers = {}
        for rec in steps:
            for k, frame in enumerate(rec["frames"]):
                images = {c: decode_jpeg((folder / "frames" / f"step-{rec['index']:04d}" / f"{c}-{k}.jpg")
                                         .read_bytes()) for c in cameras}
                self.answers[_key(images)] = frame
        self.shift = np.asarray(shift_mm, float)
        self.calls = 0

    def track(self, images):
        self.calls += 1
        frame = self.answers[_key(images)]
        markers = []
        for m in frame["markers"]:
            m = dict(m)
            if m.get("found"):
                m["position_mm"] = (np.asarray(m["position_mm"]) + self.shift).tolist()
            markers.append(m)
        dets = {cam: tuple(FakeBand(b["marker"], np.asarray(b["corners_px"])) for b in bands)
                for cam, bands in frame["bands"].items()}
        return FakeResult(markers, dets)


def test_reprocessing_a_lone_recording_reproduces_the_measurements(campaign, journal, tmp_path, capsys):
    lone = tmp_path / "lone" / "campaign.rrd"  # no journal beside it: the recording must suffice
    lone.parent.mkdir()
    shutil.copy(campaign / "campaign.rrd", lone)
    tracker = ReplayTracker(campaign, journal.steps, ("front", "side"))
    out = tmp_path / "again"
    with open_recording(lone) as opened:
        result = rp.reprocess(opened, out, tracker_factory=lambda rig: tracker)
    assert tracker.calls == 9 and result.steps == 3 and result.skipped == ()
    assert result.campaign_from.endswith("(its campaign record)")
    for name in ("measurements.csv", "dataset.csv", "matrix.csv", "failed.csv"):
        assert (out / name).read_text() == (campaign / name).read_text(), name
    new = read_journal(out / "journal.jsonl")
    assert new.ended and new.header["reprocessed_from"]["recording_id"] == journal.header["recording_id"]
    assert new.header["rig_text"] == journal.header["rig_text"]
    assert new.header["recording_id"] != journal.header["recording_id"]
    for a, b in zip(new.steps, journal.steps, strict=True):
        assert (a["status"], a["reason"], a["summary"]) == (b["status"], b["reason"], b["summary"])
        assert a["reprocessed"]["status"] == b["status"]
        for k in range(3):
            assert (out / "frames" / f"step-{a['index']:04d}" / f"side-{k}.jpg").read_bytes() == (
                campaign / "frames" / f"step-{b['index']:04d}" / f"side-{k}.jpg").read_bytes()
    assert all(m.moved_mm == 0 for c in result.changes for m in c.markers if m.found_before)
    assert [(c.config, c.status_before, c.status_after) for c in result.changes] == [
        ("0/0", "ok", "ok"), ("A/0", "ok", "ok"), (FAILING, "failed", "failed")]
    # the new folder is a campaign like any other, and its recording reviews the same
    session.load(out)
    _, text, _ = run_cli(capsys, "review", out / "campaign.rrd", "--summary", "--json")
    assert [st["status"] for st in json.loads(text)["steps"]] == ["ok", "ok", "failed"]


def test_reprocess_prints_the_change_per_configuration(campaign, journal, tmp_path, capsys, monkeypatch):
    tracker = ReplayTracker(campaign, journal.steps, ("front", "side"), shift_mm=(1.0, 0.0, 0.0))
    monkeypatch.setattr(rp, "default_tracker", lambda rig: tracker)
    code, out, err = run_cli(capsys, "reprocess", campaign / "campaign.rrd", "--out", tmp_path / "r",
                             "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["tracker"].endswith("ReplayTracker") and data["status_after"] == {"ok": 2, "failed": 1}
    for change in data["changes"]:
        for m in change["markers"]:
            if m["found_before"]:
                assert m["moved_mm"] == pytest.approx(1.0, abs=1e-9)
                np.testing.assert_allclose(m["delta_mm"], [1.0, 0.0, 0.0], atol=1e-9)
            else:
                assert m["moved_mm"] is None and change["config"] == FAILING
    code, out, _ = run_cli(capsys, "reprocess", campaign / "campaign.rrd", "--out", tmp_path / "r2")
    assert code == 0
    line = next(ln for ln in out.splitlines() if ln.startswith("A/0"))
    assert "seg1" in line and "1.000" in line and "+1.000" in line and "ok -> ok" in line


def test_an_older_recording_is_reprocessed_with_the_journal_beside_it(campaign, journal, tmp_path):
    from rerun.chunk import RrdReader

    folder = tmp_path / "old"
    folder.mkdir()
    old = folder / "campaign.rrd"
    RrdReader(campaign / "campaign.rrd").stream().drop(content=["/steps", "/campaign"]).write_rrd(
        old, application_id="ruanvision", recording_id=journal.header["recording_id"])
    tracker = ReplayTracker(campaign, journal.steps, ("front", "side"))
    with open_recording(old) as opened, pytest.raises(RecordingError, match=r"no journal\.jsonl"):
        rp.reprocess(opened, tmp_path / "x", tracker_factory=lambda rig: tracker)
    assert not (tmp_path / "x").exists()
    shutil.copy(campaign / "journal.jsonl", folder / "journal.jsonl")
    with open_recording(old) as opened:
        result = rp.reprocess(opened, tmp_path / "y", tracker_factory=lambda rig: tracker)
    assert result.campaign_from == str(folder / "journal.jsonl") and result.steps == 3
    assert (tmp_path / "y" / "measurements.csv").read_text() == (campaign / "measurements.csv").read_text()


def test_a_recording_without_camera_frames_cannot_be_reprocessed(campaign, journal, tmp_path, capsys):
    from rerun.chunk import RrdReader

    bare = tmp_path / "bare.rrd"
    RrdReader(campaign / "campaign.rrd").stream().drop(content="/world/cameras/**").write_rrd(
        bare, application_id="ruanvision", recording_id=journal.header["recording_id"])
    code, _, err = run_cli(capsys, "reprocess", bare, "--out", tmp_path / "o")
    assert code == 2 and "keeps no camera frames" in err
    assert not (tmp_path / "o").exists()


def test_reprocess_with_the_real_tracker(campaign, journal, tmp_path):
    try:
        from ruanvision.tracking import Tracker  # noqa: F401
    except ImportError:
        pytest.skip("ruanvision.tracking (the ring tracker) is not in this tree yet")
    with open_recording(campaign / "campaign.rrd") as opened:
        result = rp.reprocess(opened, tmp_path / "real")
    assert result.tracker.startswith("ruanvision.tracking") and result.steps == 3
    for rec in read_journal(tmp_path / "real" / "journal.jsonl").steps[:2]:  # 0/0 and A/0
        truth = {m["name"]: m["position_mm"] for m in rec["truth"]["markers"]}
        for name, s in rec["summary"].items():
            assert s["n"] == 3, (rec["config"], name)
            # the real tracker on the kept JPEGs of the simulated cameras, against the simulation
            assert np.linalg.norm(np.subtract(s["position_mm"], truth[name])) < 2.0, (rec["config"], name)


@pytest.fixture(scope="module")
def lossless_campaign(tmp_path_factory, sim_rig_text):
    """A real simulated campaign (the ring tracker) whose cameras give lossless frames, one step."""
    base = tmp_path_factory.mktemp("lossless")
    rig = base / "lossless.toml"
    text = sim_rig_text.replace("jpeg_quality = 85", "jpeg_quality = 0")
    assert text != sim_rig_text
    rig.write_text(text)
    folder = base / "camp"
    assert cli.main(["campaign", "--rig", str(rig), "--configs", "A/0", "--out", str(folder),
                     "--no-progress"]) == 0
    return folder


def _frame_radii(path: Path) -> list[float]:
    return [m["radius_mm"] for rec in read_journal(path).steps for f in rec["frames"]
            for m in f["markers"] if m.get("found")]


def test_reprocess_measures_as_the_run_measured(lossless_campaign, tmp_path, capsys):
    """The kept frames are JPEG whatever the cameras gave, and the rest pose's frames are
    not kept: a re-processing holds the radii the run's rest check measured and takes
    each camera's frames as the run's tracker took them (here lossless), from the
    rest checks the recording keeps (or the journal beside an older one)."""
    from rerun.chunk import RrdReader

    from ruanvision.review.rrd import rest_checks
    from ruanvision.tracking import Tracker

    journal = read_journal(lossless_campaign / "journal.jsonl")
    checks = session.rest_checks(journal)
    assert len(checks) == 1 and checks[0]["jpeg_frames"] == {"front": False, "side": False}
    radii = checks[0]["ring_radii_mm"]
    assert set(radii) == {"seg1", "seg2"}
    assert rest_checks(lossless_campaign / "campaign.rrd") == checks
    live_radii = _frame_radii(lossless_campaign / "journal.jsonl")

    lone = tmp_path / "lone" / "campaign.rrd"  # no journal beside it
    lone.parent.mkdir()
    shutil.copy(lossless_campaign / "campaign.rrd", lone)
    trackers = []

    def factory(rig):
        trackers.append(Tracker(rig))
        return trackers[-1]

    with open_recording(lone) as opened:
        result = rp.reprocess(opened, tmp_path / "held", tracker_factory=factory)
    told = trackers[-1]
    assert told.jpeg_frames == {"front": False, "side": False}  # not what the kept frames' blocks say
    assert {k: list(v[:2]) for k, v in told.held_radii_mm.items()} == radii
    assert result.as_recorded["jpeg_frames"] == {"front": False, "side": False}
    assert {k: v[:2] for k, v in result.as_recorded["held_radii_mm"].items()} == radii
    new = read_journal(tmp_path / "held" / "journal.jsonl")
    assert session.rest_checks(new) == checks  # copied: the new folder measures as the run did
    assert new.header["reprocessed_from"]["jpeg_frames"] == {"front": False, "side": False}
    held = sorted(v[0] for v in radii.values())
    again = _frame_radii(tmp_path / "held" / "journal.jsonl")
    assert len(again) == len(live_radii) == 6
    assert all(min(abs(r - h) for h in held) < 1e-5 for r in again)  # (held by a stiff prior)
    np.testing.assert_allclose(sorted(again), sorted(live_radii), atol=1e-4)  # the journal's 4 decimals

    # --fit-radii: every frame's own
    with open_recording(lone) as opened:
        fitted = rp.reprocess(opened, tmp_path / "fitted", tracker_factory=factory, fit_radii=True)
    assert trackers[-1].held_radii_mm == {} and "held_radii_mm" not in fitted.as_recorded
    own = _frame_radii(tmp_path / "fitted" / "journal.jsonl")
    assert max(min(abs(r - h) for h in held) for r in own) > 1e-3

    # An older recording keeps no rest checks: the journal beside it has them.
    old = tmp_path / "old" / "campaign.rrd"
    old.parent.mkdir()
    RrdReader(lossless_campaign / "campaign.rrd").stream().drop(content="/rest").write_rrd(
        old, application_id="ruanvision", recording_id=journal.header["recording_id"])
    assert rest_checks(old) == []
    with open_recording(old) as opened:
        assert rp.reprocess(opened, tmp_path / "o1", tracker_factory=factory).as_recorded == {}
    code, out, _ = run_cli(capsys, "reprocess", old, "--out", tmp_path / "o1cli", "--no-progress")
    assert code == 0 and "ring radii fitted per frame (the run recorded none)" in out
    assert "frames taken for JPEG or lossless by their 8x8 blocks (the run recorded no rest check" in out
    shutil.copy(lossless_campaign / "journal.jsonl", old.parent / "journal.jsonl")
    with open_recording(old) as opened:
        from_journal = rp.reprocess(opened, tmp_path / "o2", tracker_factory=factory)
    assert from_journal.as_recorded == result.as_recorded

    code, out, _ = run_cli(capsys, "reprocess", lone, "--out", tmp_path / "cli", "--no-progress")
    assert code == 0
    assert f"ring radii held at the run's rest pose's (seg1 {radii['seg1'][0]:.3f} mm" in out
    assert "frames measured as the run's cameras gave them: front lossless, side lossless" in out
    code, out, _ = run_cli(capsys, "reprocess", lone, "--out", tmp_path / "cli2", "--no-progress",
                           "--fit-radii")
    assert code == 0 and "ring radii fitted per frame (--fit-radii)" in out


def test_rest_checks_come_back_in_order_and_a_damaged_one_is_left_out(tmp_path):
    import rerun as rr

    from ruanvision.campaign.recording import APP_ID, REST_ENTITY
    from ruanvision.review.rrd import rest_checks

    path = tmp_path / "rests.rrd"
    rec = rr.RecordingStream(APP_ID, recording_id="rests")
    rec.save(str(path))
    rec.log(REST_ENTITY, rr.AnyValues(n=2, check=json.dumps({"status": "ok", "run": 2})))
    rec.log(REST_ENTITY, rr.AnyValues(n=3, check="{not json"))
    rec.log(REST_ENTITY, rr.AnyValues(n=1, check=json.dumps({"status": "ok", "run": 1})))
    rec.log(REST_ENTITY, rr.AnyValues(n=4, check=json.dumps([1, 2])))
    rec.flush()
    rec.disconnect()
    assert rest_checks(path) == [{"status": "ok", "run": 1}, {"status": "ok", "run": 2}]


# -- the viewers --------------------------------------------------------------------------

def _lavapipe() -> bool:
    return bool(glob.glob("/usr/share/vulkan/icd.d/lvp_icd.*.json"))


def _shows_the_camera_frames(png: bytes, background_rgb=(52, 56, 62)) -> float:
    """Share of the picture in the simulated cameras' backdrop colour: the frames are on screen."""
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int)
    d = np.abs(img[..., ::-1] - np.array(background_rgb)).max(axis=-1)
    return float((d <= 12).mean())


def test_a_screenshot_of_a_step_renders_headless(campaign, tmp_path, capsys):
    need(_lavapipe(), "headless screenshots need Debian's mesa-vulkan-drivers (lavapipe)")
    out = tmp_path / "step1.png"
    code, text, err = run_cli(capsys, "review", campaign / "campaign.rrd", "--screenshot", out,
                              "--step", "1", "--size", "1280x720")
    assert code == 0, err
    assert text.startswith(f"wrote {out} (step 1, 1280x720")
    png = out.read_bytes()
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (720, 1280, 3)
    assert _shows_the_camera_frames(png) > 0.05
    code, _, err = run_cli(capsys, "review", campaign / "campaign.rrd", "--screenshot", out, "--step", "7")
    assert code == 2 and "no step 7 (steps 0 to 2)" in err
    assert rerun_children() == []


def test_the_native_viewer_is_started_with_analytics_off_on_loopback(campaign, tmp_path, monkeypatch, capsys):
    fake = tmp_path / "rerun"
    log = tmp_path / "args.json"
    fake.write_text(f"#!{sys.executable}\nimport json, os, sys\n"
                    f"seen = {{'argv': sys.argv[1:], 'ci': os.environ.get('CI')}}\n"
                    f"json.dump(seen, open({str(log)!r}, 'w'))\n")
    fake.chmod(0o755)
    monkeypatch.setenv("RERUN_CLI_PATH", str(fake))
    monkeypatch.setenv("DISPLAY", ":99")
    code, _, err = run_cli(capsys, "review", campaign / "campaign.rrd")
    assert code == 0, err
    seen = json.loads(log.read_text())
    assert seen["ci"] == "1"
    argv = seen["argv"]
    assert argv[argv.index("--bind") + 1] == "127.0.0.1" and argv[-1] == str(campaign / "campaign.rrd")
    monkeypatch.delenv("DISPLAY")
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, _, err = run_cli(capsys, "review", campaign / "campaign.rrd")
    assert code == 2 and "use --web" in err


def test_the_web_viewer_shows_the_recording_in_headless_chromium(campaign, journal, tmp_path):
    from tests import browser

    need(browser.chromium_path() is not None, "the web viewer test needs Debian's chromium")
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "ruanvision", "review", str(campaign / "campaign.rrd"),
                             "--web"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=REPO)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("web viewer for "), (line, "" if proc.poll() is None else proc.stderr.read())
        url = line.split(" open ", 1)[1].strip()
        assert url.startswith("http://127.0.0.1:")
        with browser.Browser(tmp_path / "profile") as b:
            b.page("Page.navigate", {"url": url})
            deadline = time.monotonic() + 60
            state = ""
            while time.monotonic() < deadline:
                state = b.evaluate("window._handle ? new TextDecoder('latin1').decode("
                                   "window._handle.viewer_state()) : ''") or ""
                if journal.header["recording_id"] in state and "robot (3-D)" in state:
                    break
                time.sleep(0.5)
            # the page's viewer holds our recording, laid out by its blueprint
            assert journal.header["recording_id"] in state
            for view in ("robot (3-D)", "front", "side", "tilt (deg)", "springs on"):
                assert view in state
            share = 0.0
            while time.monotonic() < deadline and share <= 0.05:
                share = _shows_the_camera_frames(b.screenshot_png())
                time.sleep(0.5)
            assert share > 0.05, "the camera frames never appeared on the page"
            # it opens where a reviewer starts: the step timeline, at the last step
            last = journal.steps[-1]["index"]
            cursor: tuple[str | None, int | None] = (None, None)
            while time.monotonic() < deadline and cursor != ("step", last):
                cursor = browser.viewer_cursor(b.evaluate(browser.VIEWER_STATE_JS) or "")
                time.sleep(0.3)
            assert cursor == ("step", last)
            # nothing left the machine: every request went to 127.0.0.1 or was refused by the page's CSP
            outside = [(u, why) for u, why in b.requests() if not u.startswith("http://127.0.0.1:")]
            assert all(why == "csp" for _, why in outside), outside
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=15)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
            err = proc.stderr.read()
            proc.stderr.close()
    assert code == 0, err
    assert "viewer stopped" in err
    port = int(url.split(":")[2].split("/")[0])
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", port)) != 0  # the server is gone


def test_the_web_proxy_adds_its_policy_and_serves_loopback_hosts_only(tmp_path):
    import http.client
    import threading
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    from ruanvision.review.rerun_tool import free_port
    from ruanvision.review.web_proxy import CspProxy

    (tmp_path / "index.html").write_text("<p>viewer</p>")

    class Quiet(SimpleHTTPRequestHandler):
        def __init__(self, *a, **kw):
            super().__init__(*a, directory=str(tmp_path), **kw)

        def log_message(self, *args):
            pass

    upstream = ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    thread = threading.Thread(target=upstream.serve_forever, daemon=True)
    thread.start()
    try:
        with CspProxy(free_port(), upstream.server_address[1], grpc_port=4321) as proxy:
            for host, status in (("127.0.0.1", 200), ("localhost", 200), ("evil.example", 403)):
                conn = http.client.HTTPConnection("127.0.0.1", proxy.port, timeout=10)
                try:
                    conn.request("GET", "/index.html", headers={"Host": f"{host}:{proxy.port}"})
                    resp = conn.getresponse()
                    body = resp.read()
                finally:
                    conn.close()
                assert resp.status == status, host
                if status == 200:
                    assert body == b"<p>viewer</p>"
                    csp = resp.getheader("Content-Security-Policy")
                    assert "default-src 'none'" in csp and "connect-src 'self' http://127.0.0.1:4321" in csp
    finally:
        upstream.shutdown()
        upstream.server_close()
        thread.join(timeout=5)


def test_a_killed_ruanvision_leaves_no_rerun_server_running(tmp_path):
    """SIGKILL (a CI job's timeout, the OOM killer) cannot be caught: the rerun child,
    in its own session so that Ctrl-C reaches ruanvision first, must die with it."""
    script = ("import sys, time\n"
              "from ruanvision.review.viewer import WebViewer\n"
              "with WebViewer(None) as web:\n"
              "    print(web._proc.pid, flush=True)\n"
              "    time.sleep(120)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)}, cwd=tmp_path)
    rerun_pid = None
    try:
        assert proc.stdout is not None
        rerun_pid = int(proc.stdout.readline())
        assert Path(f"/proc/{rerun_pid}").exists()
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while Path(f"/proc/{rerun_pid}").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not Path(f"/proc/{rerun_pid}").exists(), "the rerun server outlived ruanvision"
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()
        if rerun_pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(rerun_pid, signal.SIGKILL)  # (what the test failed on: not left behind)
