"""fault://, the serial line that spoils what crosses it, on a bare pty."""

from __future__ import annotations

import os
import select
import tty

import pytest
import serial

from ruanvision.sim import protocol_fault


@pytest.fixture
def pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    os.close(master)
    os.close(slave)


def test_faults_are_applied_then_used_up(pty):
    master, path = pty
    protocol_fault.register()
    with serial.serial_for_url(protocol_fault.url(path, tx_flip=1, inject_tx=b"9 PING*00\n", line="t1"),
                               timeout=0.5) as ser:
        ser.write(b"AB\n")
        ser.write(b"AB\n")
        expected = b"9 PING*00\n" + b"EB\n" + b"AB\n"  # 0x41 ^ 0x04 = 0x45
        assert _read(master, len(expected)) == expected
        protocol_fault.faults("t1").rx_flips = 1
        os.write(master, b"\nAB\n")
        assert ser.read(4) == b"\n@B\n"  # the first payload byte: 0x41 ^ 0x01


def _read(fd: int, n: int, timeout_s: float = 5.0) -> bytes:
    """Up to ``n`` bytes from a pty: a loaded machine hands the writes over in pieces."""
    out = b""
    while len(out) < n and select.select([fd], [], [], timeout_s)[0]:
        out += os.read(fd, n - len(out))
    return out


def test_an_unknown_option_is_refused(pty):
    _, path = pty
    protocol_fault.register()
    with pytest.raises(serial.SerialException, match="unknown option 'drop'"):
        serial.serial_for_url(f"fault://{path}?drop=1")
