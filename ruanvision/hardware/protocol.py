"""The SMA driver's serial line protocol, version 1: pure framing and messages.

Shared by the host client and the simulated device, and implemented the same
way by the firmware (``firmware/ruan_driver/ruan_driver.ino``; the protocol
reference is ``firmware/README.md``). Nothing here touches a port.

A line, in both directions::

    PAYLOAD "*" HH "\\n"

``HH`` is the CRC-8 (polynomial 0x07, initial value 0, no reflection, no final
XOR: CRC-8/SMBUS) of the payload's bytes, in two hex digits. A ``\\r`` anywhere
is ignored (terminals send ``\\r\\n``). The payload is printable ASCII.

Host to device, at most :data:`MAX_COMMAND_LINE` bytes before the newline::

    SEQ VERB [ARG ...]          SEQ: 1-4 decimal digits, echoed verbatim

Device to host::

    SEQ OK VERB [KEY=VALUE ...]     the command was carried out
    SEQ ERR CODE [KEY=VALUE ...]    it was refused, nothing changed
    - ERR CODE                      a line whose SEQ could not be trusted
    - BOOT proto=1 fw=NAME/VER      unsolicited, once after a reset

Every newline the device receives is answered by exactly one line.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field

from ..errors import DriverProtocolError

PROTOCOL_VERSION = 1

#: Longest host-to-device line the device accepts (bytes before "\n", "\r" not
#: counted): the firmware's line buffer. Longer lines are answered ``ERR LONG``.
MAX_COMMAND_LINE = 64
#: Longest device-to-host line the host accepts (a STATUS of 9 springs is ~200).
MAX_REPLY_LINE = 512

#: Line-level error codes (reply SEQ is ``-``): the line itself was unusable.
FRAME, CHECKSUM, LONG, SYNTAX = "FRAME", "CHECKSUM", "LONG", "SYNTAX"
LINE_ERRORS = frozenset({FRAME, CHECKSUM, LONG, SYNTAX})
#: Command-level error codes (reply SEQ echoed).
UNKNOWN, ARG, RANGE, UNSAFE, COOLING, NOPWM = "UNKNOWN", "ARG", "RANGE", "UNSAFE", "COOLING", "NOPWM"

VERBS = ("HELLO", "PING", "SET", "OFF", "STATUS", "DUTY")

_HEX = b"0123456789ABCDEFabcdef"
_SEQ_RE = re.compile(r"^[0-9]{1,4}$")
_TOKEN_RE = re.compile(r"^[!-~]+$")  # printable, no space
MAX_SEQ = 9999


# -- framing ---------------------------------------------------------------

def crc8(data: bytes) -> int:
    """CRC-8/SMBUS of ``data``: polynomial 0x07, init 0x00 -> 0..255."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def frame(payload: str) -> bytes:
    """``'12 PING'`` -> ``b'12 PING*HH\\n'``; the payload must be printable ASCII without ``*``."""
    if not isinstance(payload, str) or not payload:
        raise ValueError(f"payload must be a non-empty string, got {payload!r}")
    raw = payload.encode("ascii", errors="strict") if payload.isascii() else None
    if raw is None or any(b < 0x20 or b > 0x7E or b == 0x2A for b in raw):
        raise ValueError(f"payload {payload!r} is not printable ASCII without '*'")
    return raw + b"*%02X\n" % crc8(raw)


class FrameError(DriverProtocolError):
    """A line failed framing: ``code`` is FRAME, CHECKSUM or LONG."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


def unframe(line: bytes, max_len: int = MAX_COMMAND_LINE) -> str:
    """Check one received line (without its ``\\n``) and return its payload.

    The checks run in this order, the same in the firmware, so both sides give
    the same code: longer than ``max_len`` (``\\r`` removed first) -> LONG;
    no ``*HH`` trailer of two hex digits, or a payload byte outside 0x20-0x7E
    (or empty) -> FRAME; CRC mismatch -> CHECKSUM. Raises :class:`FrameError`.
    """
    data = bytes(line).replace(b"\r", b"")
    if len(data) > max_len:
        raise FrameError(LONG, f"line of {len(data)} bytes is longer than {max_len}")
    if len(data) < 4 or data[-3] != 0x2A or data[-2] not in _HEX or data[-1] not in _HEX:
        raise FrameError(FRAME, f"line {data!r} does not end in '*' and two hex digits")
    payload = data[:-3]
    if any(b < 0x20 or b > 0x7E for b in payload):
        raise FrameError(FRAME, f"line {data!r} has a byte that is not printable ASCII")
    expected = int(data[-2:], 16)
    actual = crc8(payload)
    if actual != expected:
        raise FrameError(CHECKSUM, f"line {data!r}: checksum {expected:02X}, computed {actual:02X}")
    return payload.decode("ascii")


@dataclass
class LineSplitter:
    """Cuts a byte stream into lines at ``\\n``, dropping ``\\r``.

    A line longer than ``max_len`` keeps only its first ``max_len + 1`` bytes
    (so :func:`unframe` still calls it LONG) without growing the buffer: the
    firmware's buffer works the same way.
    """

    max_len: int = MAX_COMMAND_LINE
    _buf: bytearray = field(default_factory=bytearray)
    _overflow: bool = False

    def feed(self, data: bytes) -> list[bytes]:
        lines: list[bytes] = []
        for byte in data:
            if byte == 0x0A:
                lines.append(bytes(self._buf))
                self._buf.clear()
                self._overflow = False
            elif byte == 0x0D:
                continue
            elif len(self._buf) <= self.max_len:
                self._buf.append(byte)
            else:
                self._overflow = True
        return lines

    @property
    def pending(self) -> int:
        """Bytes of an unfinished line held back."""
        return len(self._buf)

    def clear(self) -> None:
        self._buf.clear()
        self._overflow = False


# -- messages --------------------------------------------------------------

def format_command(seq: int, verb: str, *args: str | int) -> bytes:
    """A framed command line: ``format_command(7, 'SET', '01C')`` -> ``b'7 SET 01C*HH\\n'``."""
    if not 0 <= seq <= MAX_SEQ:
        raise ValueError(f"sequence number {seq!r} is outside 0-{MAX_SEQ}")
    words = [str(seq), verb, *(str(a) for a in args)]
    for w in words:
        if not _TOKEN_RE.match(w):
            raise ValueError(f"command word {w!r} is empty or has a space or control byte")
    line = frame(" ".join(words))
    if len(line) - 1 > MAX_COMMAND_LINE:
        raise ValueError(f"command {line!r} is longer than {MAX_COMMAND_LINE} bytes")
    return line


@dataclass(frozen=True)
class Command:
    """A command as the device reads it; ``seq`` is kept verbatim to be echoed."""

    seq: str
    verb: str
    args: tuple[str, ...]


class CommandRejected(Exception):
    """Device side: a command line that must be answered ``SEQ ERR CODE [KEY=VALUE ...]``."""

    def __init__(self, seq: str, code: str, fields: Mapping[str, object] | None = None) -> None:
        self.seq = seq
        self.code = code
        self.fields: dict[str, object] = dict(fields or {})
        super().__init__(" ".join([seq, "ERR", code, *(f"{k}={v}" for k, v in self.fields.items())]))

    def reply(self) -> bytes:
        return format_reply(self.seq, "ERR", self.code, self.fields)


def parse_command(payload: str) -> Command:
    """Device side: split a checked payload into SEQ, VERB, ARGs.

    The words are separated by single spaces; a SEQ that is not 1-4 digits, or
    an empty word, is SYNTAX (with SEQ ``-`` when SEQ itself is bad).
    """
    words = payload.split(" ")
    seq = words[0]
    if not _SEQ_RE.match(seq):
        raise CommandRejected("-", SYNTAX)
    if len(words) < 2 or any(not w for w in words[1:]):
        raise CommandRejected(seq, SYNTAX)
    return Command(seq, words[1], tuple(words[2:]))


@dataclass(frozen=True)
class Reply:
    """A device-to-host line: ``seq`` None for ``-``; ``kind`` OK, ERR or BOOT;
    ``name`` the verb (OK) or error code (ERR); ``fields`` its KEY=VALUE words."""

    seq: int | None
    kind: str
    name: str
    fields: Mapping[str, str]

    def field(self, key: str) -> str:
        try:
            return self.fields[key]
        except KeyError:
            raise DriverProtocolError(
                f"reply {self.kind} {self.name} lacks field {key!r} (has {sorted(self.fields)})"
            ) from None

    def int_field(self, key: str, base: int = 10) -> int:
        """A decimal (or, with ``base=16``, hex) field as an int."""
        text = self.field(key)
        digits = "0123456789ABCDEFabcdef" if base == 16 else "0123456789"
        if not text or len(text) > 9 or not all(c in digits for c in text):
            raise DriverProtocolError(f"reply {self.name}: field {key}={text!r} is not a number")
        return int(text, base)

    def int_list(self, key: str) -> tuple[int, ...]:
        text = self.field(key)
        parts = text.split(",")
        if not all(p.isascii() and p.isdigit() and len(p) <= 9 for p in parts):
            raise DriverProtocolError(f"reply {self.name}: field {key}={text!r} is not a list of numbers")
        return tuple(int(p) for p in parts)


def parse_reply(payload: str) -> Reply:
    """Host side: a checked payload -> :class:`Reply`; raises DriverProtocolError."""
    words = payload.split(" ")
    if len(words) < 2 or any(not w for w in words):
        raise DriverProtocolError(f"reply {payload!r} is not 'SEQ KIND ...'")
    seq_text, kind = words[0], words[1]
    if seq_text == "-":
        seq = None
    elif _SEQ_RE.match(seq_text):
        seq = int(seq_text)
    else:
        raise DriverProtocolError(f"reply {payload!r}: {seq_text!r} is not a sequence number")
    rest = words[2:]
    if kind == "BOOT":
        name = "BOOT"
    elif kind in ("OK", "ERR"):
        if not rest or "=" in rest[0]:
            raise DriverProtocolError(f"reply {payload!r}: {kind} without a verb or code")
        name, rest = rest[0], rest[1:]
    else:
        raise DriverProtocolError(f"reply {payload!r}: unknown kind {kind!r}")
    fields: dict[str, str] = {}
    for w in rest:
        key, sep, value = w.partition("=")
        if not sep or not key or key in fields:
            raise DriverProtocolError(f"reply {payload!r}: {w!r} is not a new KEY=VALUE")
        fields[key] = value
    if kind == "OK" and seq is None:
        raise DriverProtocolError(f"reply {payload!r}: OK without a sequence number")
    return Reply(seq, kind, name, fields)


def format_reply(seq: str, kind: str, name: str, fields: Mapping[str, object] | None = None) -> bytes:
    """Device side: a framed reply line, fields in the given order."""
    words = [seq, kind] + ([name] if name else [])
    words += [f"{k}={v}" for k, v in (fields or {}).items()]
    return frame(" ".join(words))


def format_mask(mask: int) -> str:
    """A spring bitmask in the protocol's form: three upper-case hex digits."""
    return f"{mask:03X}"


def parse_mask_arg(seq: str, text: str) -> int:
    """Device side: SET's argument, 1-3 hex digits -> mask; else ERR ARG."""
    if not 1 <= len(text) <= 3 or any(c not in "0123456789ABCDEFabcdef" for c in text):
        raise CommandRejected(seq, ARG, {"arg": "mask"})
    return int(text, 16)


def parse_uint_arg(seq: str, text: str, maximum: int, what: str) -> int:
    """Device side: a decimal argument 0..maximum (at most 3 digits) -> int; else ERR ARG."""
    if not 1 <= len(text) <= 3 or not all(c in "0123456789" for c in text) or int(text) > maximum:
        raise CommandRejected(seq, ARG, {"arg": what})
    return int(text)
