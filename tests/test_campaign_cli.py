"""`ruanvision campaign` end to end on the simulated rig: real driver on a pty, real tracker."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time

import pytest

from ruanvision.campaign.journal import read_journal
from ruanvision.cli import main


def test_a_small_campaign_then_its_dataset(tmp_path, capsys):
    out = tmp_path / "c"
    code = main(["campaign", "--configs", "0/0,A/0,0/BC", "--frames", "2", "--out", str(out),
                 "--no-progress", "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out)
    assert summary["steps"] == 3 and summary["failed"] == []
    contents = read_journal(out / "journal.jsonl")
    kinds = [e["kind"] for e in contents.events]
    assert kinds[0] == "start" and "rest_check" in kinds and kinds[-1] == "end"
    a0 = next(s for s in contents.steps if s["config"] == "A/0")
    truth = {m["name"]: m["position_mm"] for m in a0["truth"]["markers"]}
    for name, s in a0["summary"].items():
        err = sum((x - y) ** 2 for x, y in zip(s["position_mm"], truth[name], strict=True)) ** 0.5
        assert err < 0.3, (name, err)  # the real tracker on rendered frames
    assert (out / "dataset.csv").exists() and (out / "matrix.csv").exists()
    # The rings' radii are measured once, at rest, and held for the run: the simulated
    # rig's tape stands 0.2 mm proud of a body 0.4 mm wider than diameter_mm.
    rest = next(e for e in contents.events if e["kind"] == "rest_check")["check"]
    assert rest["ring_radii_from"] == "the rest pose"
    for name, (band, body) in rest["ring_radii_mm"].items():
        assert band == pytest.approx(15.4, abs=0.2) and body == pytest.approx(15.2, abs=0.2), name
        for frame in a0["frames"]:
            m = next(m for m in frame["markers"] if m["name"] == name)
            assert m["radius_mm"] == pytest.approx(band, abs=1e-3)
            assert all(0.0 < v < 0.5 for v in m["position_sigma_mm"]) and 0.0 < m["axis_sigma_deg"] < 1.0
    import pandas as pd
    table = pd.read_csv(out / "dataset.csv")
    for name in ("seg1", "seg2"):
        sig = table[[f"{name}_x_sigma_mm", f"{name}_y_sigma_mm", f"{name}_z_sigma_mm"]].to_numpy()
        assert ((sig > 0) & (sig < 0.5)).all()
        assert (table[f"{name}_radius_mm"] - rest["ring_radii_mm"][name][0]).abs().max() < 1e-3
    assert captured.err.count(" step ") == 3  # a line per step, on stderr: stdout is the JSON
    # the summary's next steps run as printed
    predict, report = summary["next"]
    assert main(shlex.split(predict)[1:]) == 0
    assert main([*shlex.split(report)[1:], "--no-recording", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])
    assert (out / "report" / "report.md").exists()
    # a finished campaign resumes to nothing more
    assert main(["campaign", "--resume", str(out), "--no-progress"]) == 0
    assert len(read_journal(out / "journal.jsonl").steps) == 3
    assert "3 of 3 steps measured (0 in this run" in capsys.readouterr().out


def test_dry_run_prints_the_plan_and_measures_nothing(tmp_path, capsys):
    assert main(["campaign", "--dry-run", "--repeats", "2", "--order", "shuffled", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "98 step(s)" in out and "100x real time" in out
    assert not any(tmp_path.iterdir())


def test_a_folder_that_holds_a_campaign_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["campaign", "--configs", "0/0", "--frames", "1", "--out", str(out), "--no-progress",
                 "--no-rest-check"]) == 0
    capsys.readouterr()
    assert main(["campaign", "--configs", "0/0", "--out", str(out), "--no-progress"]) == 2
    assert "use --resume" in capsys.readouterr().err


def test_sigterm_stops_with_springs_off_and_the_campaign_resumes(tmp_path):
    out = tmp_path / "c"
    env = {**os.environ, "CI": "1"}
    cmd = [sys.executable, "-m", "ruanvision", "campaign", "--configs", "A/0,B/0,C/0,0/A,0/B",
           "--frames", "1", "--no-progress", "--speed", "20"]
    proc = subprocess.Popen([*cmd, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and b'"type":"step"' not in (
            (out / "journal.jsonl").read_bytes() if (out / "journal.jsonl").exists() else b""):
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "springs are off" in err and "--resume" in err
    contents = read_journal(out / "journal.jsonl")
    assert 1 <= len(contents.steps) < 5
    assert contents.events[-1]["kind"] == "interrupted"
    # the board's own word that the springs are off, journalled with the stop
    proof = contents.events[-1]["springs_off"]
    assert proof["confirmed_by"] == "board" and proof["on_mask"] == 0
    done = subprocess.run([*cmd[:3], "campaign", "--resume", str(out), "--no-progress", "--json"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    final = read_journal(out / "journal.jsonl")
    assert sorted(s["config"] for s in final.steps) == sorted(["A/0", "B/0", "C/0", "0/A", "0/B"])


@pytest.mark.parametrize(("argv", "fragment"), [
    (["--resume", "{tmp}", "--frames", "2"], "--frames cannot change it"),
    (["--speed", "0"], "--speed must be positive"),
    (["--camera-device", "front=0", "--replay", "side=x"], "give one of them"),
    (["--camera-format", "front=YUYV"], "it goes with --camera-device"),
    (["--camera-device", "front=0", "--camera-device", "side=1", "--camera-format", "front=YUV"],
     "a pixel format of four characters"),
    (["--port", "/dev/ttyNOPE", "--dry-run", "--configs", "A/0"], None),
])
def test_flag_mistakes(tmp_path, capsys, argv, fragment):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if fragment is None:  # a dry run never opens the port
        assert main(["campaign", *argv]) == 0
        return
    with pytest.raises(SystemExit) as exc:
        main(["campaign", *argv])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and fragment in err and err.count("\n") == 1


@pytest.mark.parametrize(("argv", "fragment"), [
    (["--camera-format", "top=YUYV"], "--camera-format 'top=YUYV': no camera named 'top'"),
    (["--camera-format", "side=YUYV"], "--camera-format side=YUYV: camera 'side' has no --camera-device"),
])
def test_camera_format_mistakes_are_one_line_before_any_device_opens(tmp_path, capsys, argv, fragment):
    # The devices do not exist: a format mistake is found before they are opened.
    code = main(["campaign", "--out", str(tmp_path / "c"), "--camera-device", f"front={tmp_path}/none.avi",
                 *(["--camera-device", f"side={tmp_path}/none.avi"] if "top" in argv[1] else []), *argv])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and err.count("\n") == 1, err
    assert not (tmp_path / "c").exists()


# -- logs without a terminal, the estimate, the next step ------------------------------

def _lines(stream, sink):
    for line in stream:
        sink.put(line)
    sink.put(None)


def test_without_a_terminal_a_line_per_step_arrives_as_it_goes(tmp_path):
    """Read from a pipe (as nohup, a pipe or CI read it): every step's line arrives while the
    campaign still runs, and no progress bar is drawn."""
    import queue
    import threading

    out = tmp_path / "c"
    got = []
    with subprocess.Popen(
            [sys.executable, "-m", "ruanvision", "campaign", "--configs", "A/0,0/BC,CA/0", "--frames",
             "1", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "CI": "1"}) as proc:
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True).start()
        try:
            while (line := lines.get(timeout=120)) is not None:
                got.append(line.rstrip("\n"))
                if "step 1/3" in line:
                    running_at_first_step = proc.poll() is None
        except queue.Empty:
            proc.kill()
            raise
        err = proc.stderr.read()
        proc.wait(timeout=30)
    assert proc.returncode == 0, err
    assert running_at_first_step  # flushed at once, not at the end
    steps = [g for g in got if " step " in g]
    assert len(steps) == 3, got
    for k, (line, code) in enumerate(zip(steps, ["A/0", "0/BC", "CA/0"], strict=True)):
        clock, rest = line.split("  ", 1)
        time.strptime(clock, "%H:%M:%S")
        assert rest.startswith(f"step {k + 1}/3  {code:7s} ok: seg2 at (") and " mm, tilt " in rest
        assert rest.endswith("ETA 0m00s" if k == 2 else "s") and "; ETA " in rest
    assert any(g.endswith("start: 0 of 3 steps done") for g in got)
    assert any("rest check: ok" in g for g in got) and any("end: 3 of 3 steps done" in g for g in got)
    assert "\r" not in err and "step/s" not in err  # no tqdm bar without a terminal
    assert got[-2:] == [f"  ruanvision predict --out {out / 'predicted.csv'}",
                        f"  ruanvision report {out} {out / 'predicted.csv'} --out {out / 'report'}"]


def test_a_full_bar_says_done_not_the_last_stage(monkeypatch):
    import io

    from ruanvision.campaign.documents import Stage, StepEnded, StepStarted
    from ruanvision.campaign.plan import build_plan
    from ruanvision.commands.campaign import ProgressBar
    from ruanvision.configs import Configuration
    from ruanvision.rig import resolve_rig

    rig = resolve_rig(None)
    plan = build_plan(2, rig.campaign, [Configuration.parse("A/0"), Configuration.parse("B/0")])
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    bar = ProgressBar(plan, 0, enabled=True)
    for step, eta in zip(plan.steps, (20.0, 1.0), strict=True):
        bar(StepStarted(step, eta))
        bar(Stage(step, "cool", eta))
        bar(StepEnded(step, None, eta - 1.0 if eta > 1 else 0.0))
        if step.index == 0:
            assert bar.bar.postfix == "ETA 0m19s"  # the rest of the plan, not the stage passed
    bar.close()
    last = err.getvalue().rsplit("\r", 1)[-1]
    assert "2/2" in last and "done" in last and "cool" not in last and "ETA" not in last
