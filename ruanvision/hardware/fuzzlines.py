"""Random and mutated protocol lines, for fuzzing the device and the host parser.

A seeded generator of command lines (host to device) and reply lines (device
to host): well-formed ones, well-formed ones with bad content (unsafe masks,
wrong argument counts, unknown verbs, big numbers) and a correct checksum, and
mutations of good lines (flipped bits, dropped, inserted or swapped bytes,
truncation, overlong lines, random bytes). No line contains ``\\n`` before its
end, so each one is exactly one line for the receiver.
"""

from __future__ import annotations

import random

from . import protocol as p

_VERBS = ("HELLO", "PING", "SET", "OFF", "STATUS", "DUTY")


def _good_command(rng: random.Random) -> str:
    seq = str(rng.randint(0, p.MAX_SEQ))
    verb = rng.choice(_VERBS)
    if verb == "SET":
        return f"{seq} SET {rng.randint(0, 0x1FF):03X}"
    if verb == "DUTY":
        return f"{seq} DUTY {rng.randint(0, 8)} {rng.choice([0, 255, rng.randint(0, 255)])}"
    return f"{seq} {verb}"


def _odd_command(rng: random.Random) -> str:
    """Checksum-valid but wrong: every device must refuse it with an error."""
    seq = str(rng.randint(0, p.MAX_SEQ))
    choices = [
        f"{seq} SET {rng.choice(['007', '038', '1C0', '1FF', '0FF', 'FFF', '200', 'E00'])}",
        f"{seq} SET {rng.randint(0, 0xFFFF):X}", f"{seq} SET", f"{seq} SET 1 2", f"{seq} SET -1",
        f"{seq} SET 0x1", f"{seq} PING extra", f"{seq} HELLO 1", f"{seq} ping", f"{seq} FOO",
        f"{seq}  PING", f"{seq} PING ", f" {seq} PING", f"{seq}", f"{seq} ", "- PING",
        f"{rng.randint(10000, 99999)} PING", f"a{seq} PING", f"{seq} DUTY 9 10", f"{seq} DUTY 0 256",
        f"{seq} DUTY 6 128", f"{seq} DUTY 0", f"{seq} DUTY 0 1 2", f"{seq} DUTY 0 0128",
        f"{seq} DUTY -0 5", f"{seq} STATUS on=1", f"{seq} SET 1FF " + "A" * rng.randint(1, 40),
    ]
    return rng.choice(choices)


def _mutate(rng: random.Random, line: bytes) -> bytes:
    data = bytearray(line)
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(6)
        if op == 0 and data:
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
        elif op == 1 and data:
            del data[rng.randrange(len(data))]
        elif op == 2:
            data.insert(rng.randint(0, len(data)), rng.randrange(256))
        elif op == 3 and len(data) > 1:
            i = rng.randrange(len(data) - 1)
            data[i], data[i + 1] = data[i + 1], data[i]
        elif op == 4 and data:
            del data[rng.randrange(len(data)):]
        else:
            data += bytes(rng.randrange(256) for _ in range(rng.randint(1, 80)))
    return bytes(b for b in data if b != 0x0A)


def command_lines(n: int, seed: int = 0) -> list[bytes]:
    """``n`` lines for a device, each ending in one ``\\n``: about a quarter good,
    a quarter odd but checksum-valid, a quarter mutated, a quarter random."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        kind = rng.randrange(4)
        if kind == 0:
            line = p.frame(_good_command(rng))[:-1]
        elif kind == 1:
            text = _odd_command(rng)
            raw = text.encode()
            line = raw + b"*%02X" % p.crc8(raw)
        elif kind == 2:
            line = _mutate(rng, p.frame(_good_command(rng))[:-1])
        else:
            line = bytes(rng.randrange(256) for _ in range(rng.randint(0, 90)))
            line = bytes(b for b in line if b != 0x0A)
        out.append(line + b"\n")
    return out


def _good_reply(rng: random.Random) -> str:
    seq = rng.choice(["-", str(rng.randint(0, p.MAX_SEQ))])
    return rng.choice([
        f"{seq} OK PONG", f"{seq} OK SET on={rng.randint(0, 0x1FF):03X}", f"{seq} OK OFF",
        f"{seq} ERR {rng.choice(['UNSAFE segment=1', 'CHECKSUM', 'COOLING springs=001 ms=12', 'ARG'])}",
        f"{seq} OK STATUS on=001 cut=000 wd=0 on_ms=1,0,0,0,0,0,0,0,0 cool_ms=0,0,0,0,0,0,0,0,0 "
        "duty=255,255,255,255,255,255,255,255,255",
        f"{seq} OK HELLO proto=1 fw=x/1 springs=9 pwm=03F max_on_ms=15000 cool_ms=8000 wdog_ms=1000",
        "- BOOT proto=1 fw=ruan-driver/1.0", f"{seq} OK", f"{seq} OK a=b=c", f"{seq} MAYBE x",
        f"{seq} OK PONG x=1 x=2", f"{seq} OK =1", f"{seq}", f"{seq} OK SET on=ZZZ",
    ])


def reply_lines(n: int, seed: int = 0) -> list[bytes]:
    """``n`` lines a host might receive, each without its ``\\n``."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        kind = rng.randrange(3)
        good = p.frame(_good_reply(rng))[:-1]
        if kind == 0:
            out.append(good)
        elif kind == 1:
            out.append(_mutate(rng, good))
        else:
            out.append(bytes(b for b in (rng.randrange(256) for _ in range(rng.randint(0, 300)))
                             if b != 0x0A))
    return out
