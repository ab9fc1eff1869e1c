"""The host client against each device: the simulated one and the firmware in simavr.

Written once, parametrised over backends (conftest.py), so the simulated device
and the sketch are held to the same behaviour.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from ruanvision.configs import Configuration, UnsafeConfigurationError
from ruanvision.errors import (
    ConfigurationError,
    DriverDisconnected,
    DriverProtocolError,
    DriverRefused,
    SpringCoolingDown,
)
from ruanvision.hardware import protocol as p

from .conftest import Backend


def cfg(code: str) -> Configuration:
    return Configuration.parse(code, 2)


# -- handshake and commands ----------------------------------------------------

def test_handshake_reports_the_limits(backend: Backend) -> None:
    with backend.client() as d:
        lim = d.limits
        assert lim is not None
        assert lim.protocol == p.PROTOCOL_VERSION
        assert lim.n_springs == 9
        assert lim.pwm_mask == 0x03F
        assert (lim.max_on_s, lim.cooldown_s, lim.watchdog_s) == (15.0, 8.0, 1.0)
        assert lim.firmware == ("ruan-sim/1.0" if backend.kind == "sim" else "ruan-driver/1.0")
        assert d.ping() < 0.1


def test_set_status_off_switch_the_outputs(backend: Backend) -> None:
    with backend.client() as d:
        assert backend.outputs() == 0
        d.set_springs(cfg("A/BC"))
        want = 0b110_001
        assert backend.wait_outputs(lambda m: m == want) == want
        time.sleep(0.2)
        st = d.status()
        assert st.on_mask == want and st.configuration == cfg("A/BC")
        assert st.springs_on == ("1A", "2B", "2C")
        on = [t for i, t in enumerate(st.on_time_s) if want >> i & 1]
        assert all(0.15 <= t <= 0.5 for t in on), st.on_time_s
        assert st.on_time_s[1] == 0.0 and st.duty == (1.0,) * 6
        # AB -> BC on segment 2 keeps 2B on (its timer too) and never passes through ABC.
        d.set_springs(cfg("A/AB"))
        st2 = d.status()
        assert st2.on_mask == 0b011_001 and st2.on_time_s[0] >= on[0]
        d.all_off()
        assert backend.wait_outputs(lambda m: m == 0) == 0
        st3 = d.status()
        assert st3.on_mask == 0 and not st3.watchdog_tripped and st3.cut_mask == 0
        assert all(7.0 < st3.cooldown_s[i] <= 8.0 for i in (0, 3, 4))
        assert st3.cooldown_s[1] == 0.0
    if backend.robot is not None:
        assert backend.robot.mask == 0


def test_three_springs_are_refused_by_host_and_device(backend: Backend, raw) -> None:
    with backend.client() as d:
        sent = d.stats.commands
        with pytest.raises(UnsafeConfigurationError, match="segment 2"):
            d.set_mask(0b111_000)
        with pytest.raises(ConfigurationError, match="3 segment"):
            d.set_springs(Configuration.parse("A/B/C"))
        assert d.stats.commands == sent  # refused before anything was sent
    link = raw(backend.path)
    assert link.command(5, "SET", "038") == "5 ERR UNSAFE segment=2"
    assert link.command(6, "SET", "1C0") == "6 ERR UNSAFE segment=3"
    assert link.command(7, "SET", "200") == "7 ERR RANGE mask=200 springs=9"
    assert backend.outputs() == 0


def test_every_bad_line_gets_its_error(backend: Backend, raw) -> None:
    link = raw(backend.path)
    good = p.format_command(3, "PING")
    corrupted = good.replace(b"PING", b"PINH")
    assert link.ask(corrupted) == "- ERR CHECKSUM"
    assert link.ask(b"hello\n") == "- ERR FRAME"
    assert link.ask(b"\n") == "- ERR FRAME"
    assert link.ask(b"X" * 70 + b"\n") == "- ERR LONG"
    assert link.ask(b"\x01 PING*00\n") == "- ERR FRAME"
    for payload, reply in [("12345 PING", "- ERR SYNTAX"), ("8  PING", "8 ERR SYNTAX"),
                           ("8", "8 ERR SYNTAX"), ("8 FLY", "8 ERR UNKNOWN"),
                           ("8 PING now", "8 ERR ARG arg=count"), ("8 SET 1234", "8 ERR ARG arg=mask"),
                           ("8 DUTY 9 1", "8 ERR ARG arg=spring"), ("8 DUTY 1 256", "8 ERR ARG arg=duty"),
                           ("8 DUTY 6 128", "8 ERR NOPWM spring=6"), ("0042 PING", "0042 OK PONG")]:
        line = payload.encode()
        assert link.ask(line + b"*%02X\n" % p.crc8(line)) == reply, payload
    assert link.ask(good.replace(b"\n", b"\r\n")) == "3 OK PONG"


def test_duty_is_set_and_reported(backend: Backend) -> None:
    duty = (0.5, 1.0, 0.0, 1.0, 1.0, 0.25)
    with backend.client(duty=duty) as d:
        st = d.status()
        assert st.duty == tuple(round(v * 255) / 255 for v in duty)
    with pytest.raises(DriverRefused, match="NOPWM"):
        backend.client(duty=(1.0,) * 6 + (0.5,))


def test_set_duty_by_spring_name_changes_a_spring_that_is_on(backend: Backend) -> None:
    with backend.client() as d:
        d.set_springs(cfg("A/0"))
        d.set_duty({"1A": 0.5, "2B": 0.25})
        st = d.status()
        assert st.on_mask == 1 and st.duty[:6] == (128 / 255, 1.0, 1.0, 1.0, 64 / 255, 1.0)
        with pytest.raises(ConfigurationError, match="'3A'"):
            d.set_duty({"3A": 0.5})
        with pytest.raises(ConfigurationError, match="must be 0-1"):
            d.set_duty({"1A": 1.5})


# -- retries ----------------------------------------------------------------------

def test_corrupted_commands_are_resent(backend: Backend) -> None:
    with backend.client(faults=True) as d:
        backend.faults().tx_flips = 2  # the next two lines get one flipped bit each
        d.set_springs(cfg("B/0"))
        assert d.stats.line_errors == 2 and d.stats.retries == 2
        assert backend.wait_outputs(lambda m: m == 0b010) == 0b010


def test_corrupted_replies_are_retried(backend: Backend) -> None:
    with backend.client(faults=True) as d:
        backend.faults().rx_flips = 1  # the next reply byte received gets a flipped bit
        assert d.ping() < 1.0
        assert d.stats.corrupt_replies >= 1 and d.stats.retries >= 1


def test_stale_replies_are_dropped(backend: Backend) -> None:
    with backend.client(faults=True) as d:
        # Somebody else's command: its reply arrives while ours is in flight.
        backend.faults().inject_tx = p.format_command(9000, "PING")
        d.status()
        assert d.stats.stale_replies >= 1


def test_a_burst_is_answered_line_by_line(backend: Backend, raw) -> None:
    link = raw(backend.path)
    lines = [p.format_command(100 + i, "SET" if i % 5 == 0 else "PING",
                              *(["038" if i % 10 == 0 else "001"] if i % 5 == 0 else []))
             for i in range(60)]
    link.send(b"".join(lines))
    replies = link.lines(len(lines), timeout_s=1.0)
    seqs = []
    for line in replies:
        payload = p.unframe(line, p.MAX_REPLY_LINE)  # the device never sends a bad line
        words = payload.split(" ")
        if words[0] != "-":
            seqs.append(int(words[0]))
            i = int(words[0]) - 100
            if i % 10 == 0:
                assert words[1:3] == ["ERR", "UNSAFE"]
            else:
                assert words[1] == "OK"
    assert len(seqs) == len(set(seqs)) and seqs == sorted(seqs)
    if backend.kind == "sim":
        assert len(replies) == len(lines)
    else:
        # The UNO's 64-byte receive buffer overflows under a burst, as on the board:
        # lost bytes make bad lines, answered with errors; most lines still get through.
        assert len(seqs) >= len(lines) // 3
    assert link.command(999, "PING") == "999 OK PONG"


# -- watchdog and heartbeats ----------------------------------------------------------

def test_heartbeats_keep_the_springs_on(backend: Backend) -> None:
    with backend.client() as d:
        d.set_springs(cfg("C/0"))
        time.sleep(2.5 / backend.watchdog_speed)
        st = d.status()
        assert st.on_mask == 0b100 and not st.watchdog_tripped
        assert d.stats.heartbeats >= 5 and d.heartbeat_error is None


def test_watchdog_cuts_a_silent_host(backend: Backend, raw) -> None:
    link = raw(backend.path)
    assert link.command(1, "SET", "011").startswith("1 OK SET")
    t_sent = link.last_write_s
    assert backend.wait_outputs(lambda m: m == 0x011, 1.0) == 0x011
    assert backend.wait_outputs(lambda m: m == 0, 2.5 / backend.watchdog_speed) == 0
    if backend.kind == "sim":
        t_off = backend.timeline()[-1][0]
        latency = t_off - t_sent
    else:
        assert backend.board is not None
        t_off = backend.board.mask_timeline()[-1][0]
        latency = t_off - backend.board.rx_newlines[-1]
    print(f"watchdog latency [{backend.kind}]: {latency * 1000:.1f} ms")
    assert latency == pytest.approx(1.0, abs=0.05)
    status = link.command(2, "STATUS")
    assert " on=000 " in status and " wd=1 " in status


def test_a_host_that_vanishes_mid_command(backend: Backend, raw) -> None:
    link = raw(backend.path)
    assert link.command(1, "SET", "002").startswith("1 OK SET")
    link.send(b"2 SET 0")  # half a line, then the host is gone
    link.close()
    assert backend.wait_outputs(lambda m: m == 0, 2.5 / backend.watchdog_speed) == 0
    # The next host's first line lands on the stale half line; its retry goes through.
    with backend.client() as d:
        st = d.status()
        assert st.watchdog_tripped is False  # the handshake's OFF cleared it
        assert d.stats.line_errors >= 1


# -- the link goes away ------------------------------------------------------------------

def test_reconnects_after_the_cable_is_pulled(backend: Backend) -> None:
    with backend.client() as d:
        d.set_springs(cfg("A/0"))
        backend.unplug()
        with pytest.raises(DriverDisconnected, match="link lost"):
            for _ in range(20):  # a heartbeat may notice first; the next command does anyway
                d.ping()
                time.sleep(0.02)
        backend.replug()
        d.set_springs(cfg("0/A"))
        assert d.stats.reconnects == 1
        assert backend.wait_outputs(lambda m: m == 0b001_000) == 0b001_000


def test_reconnection_gives_up_after_its_attempts(backend: Backend) -> None:
    with backend.client(reconnect_attempts=2) as d:
        backend.unplug()
        t0 = time.monotonic()
        with pytest.raises(DriverDisconnected):
            for _ in range(20):
                d.ping()
                time.sleep(0.02)
        with pytest.raises(DriverDisconnected, match="2 reconnection attempt"):
            d.ping()
        assert time.monotonic() - t0 < 3.0
        backend.replug()  # let the fixture stop it cleanly


def test_close_switches_everything_off(backend: Backend) -> None:
    d = backend.client()
    d.set_springs(cfg("AB/C"))
    backend.wait_outputs(lambda m: m == 0b100_011)
    d.close()
    d.close()  # idempotent
    assert backend.outputs() == 0


def test_ctrl_c_switches_everything_off(backend: Backend) -> None:
    with pytest.raises(KeyboardInterrupt), backend.client() as d:
        d.set_springs(cfg("CA/0"))
        backend.wait_outputs(lambda m: m == 0b101)
        raise KeyboardInterrupt
    assert backend.outputs() == 0


def test_exit_switches_everything_off(backend: Backend, raw) -> None:
    script = textwrap.dedent(f"""
        from ruanvision.configs import Configuration
        from ruanvision.hardware.client import SerialDriver
        from ruanvision.settings import DriverSettings
        d = SerialDriver({backend.path!r}, 2,
                         settings=DriverSettings(heartbeat_s={0.25 / backend.watchdog_speed}))
        d.open()
        d.set_springs(Configuration.parse("B/B", 2))
        print("on", flush=True)
        # no close(): interpreter exit must switch the springs off
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30,
                          cwd=str(__import__("pathlib").Path(__file__).parents[2]))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "on"
    assert backend.outputs() == 0
    status = raw(backend.path).command(1, "STATUS")
    assert " wd=0 " in status  # switched off by the host at exit, not by the watchdog


def test_version_mismatch_is_a_clear_error(backend: Backend, monkeypatch: pytest.MonkeyPatch) -> None:
    from ruanvision.hardware import client

    monkeypatch.setattr(client, "SUPPORTED_PROTOCOL", 2)
    with pytest.raises(DriverProtocolError, match="speaks protocol version 1"):
        backend.client()


# -- spring timers (fast clocks) ----------------------------------------------------------

def test_cooldown_is_enforced_by_host_and_device(fast_backend: Backend, raw) -> None:
    b = fast_backend
    with b.client() as d:
        d.set_springs(cfg("A/0"))
        d.all_off()
        with pytest.raises(SpringCoolingDown) as info:
            d.set_springs(cfg("A/A"))
        assert info.value.springs == ("1A",)
        assert 7.0 < info.value.remaining_s <= 8.0
        assert b.outputs() == 0
        # The device refuses it on its own too.
        d._model_reset(9)  # forget the host's model: the board must still say no
        with pytest.raises(SpringCoolingDown, match="1A") as dev:
            d.set_springs(cfg("A/0"))
        assert dev.value.fields["springs"] == "001"
        b.device_sleep(8.3)
        d.set_springs(cfg("A/0"))
        assert b.wait_outputs(lambda m: m == 1) == 1


def test_on_time_limit_cuts_a_spring(fast_backend: Backend) -> None:
    b = fast_backend
    with b.client() as d:
        d.set_springs(cfg("0/BC"))
        t0 = b.clock.now()
        assert b.wait_outputs(lambda m: m == 0b110_000) == 0b110_000
        assert b.wait_outputs(lambda m: m == 0, 20.0 / b.speed) == 0
        held = b.clock.now() - t0
        assert 14.0 < held < 16.5
        st = d.status()
        assert st.cut_mask == 0b110_000 and st.springs_cut == ("2B", "2C"), (d.stats, held)
        assert st.on_mask == 0 and not st.watchdog_tripped
        assert 7.0 < st.cooldown_s[4] <= 8.0
        if b.board is not None:
            on_t = next(t for t, m in b.board.mask_timeline() if m == 0b110_000)
            off_t = b.board.mask_timeline()[-1][0]
            assert off_t - on_t == pytest.approx(15.0, abs=0.005)  # measured on the pins
        else:
            assert b.device is not None
            ev = b.device.events
            on_e = next(e for e in ev if e.mask == 0b110_000)
            assert ev[-1].spring_s - on_e.spring_s == pytest.approx(15.0, abs=0.05)
