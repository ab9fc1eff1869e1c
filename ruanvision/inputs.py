"""Reading files a user names: regular files only, bounded sizes, image headers checked first.

Every reader here refuses, with one line naming the file, what could hang or
exhaust the machine before anything is decoded: a FIFO, a device or a socket
(opening a FIFO blocks until a writer comes; opening an Arduino's port resets
it), a file larger than the limit of its kind, an image whose header claims
more pixels than :data:`MAX_IMAGE_PIXELS` or another size than the camera's.

Image formats read: PNG, JPEG, BMP, TIFF, WebP and PNM (PBM/PGM/PPM), the ones
whose header gives the size without decoding.
"""

from __future__ import annotations

import contextlib
import os
import stat
import struct
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError, RuanvisionError

#: Largest image file read, in bytes (an uncompressed 50-megapixel BMP is 150 MB).
MAX_IMAGE_BYTES = 250_000_000
#: Largest image decoded, in pixels (width x height; 8192 x 6103 fits).
MAX_IMAGE_PIXELS = 50_000_000
#: Largest rig file read, in bytes (the shipped ones are about 6 kB).
MAX_RIG_BYTES = 1_000_000

IMAGE_FORMATS = "PNG, JPEG, BMP, TIFF, WebP or PNM"


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISDIR, "a folder")):
        if test(mode):
            return name
    return "not a regular file"


def _size_text(n: int) -> str:
    for unit, div in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= div:
            return f"{n / div:.1f} {unit}"
    return f"{n} bytes"


def read_regular_file(path: str | Path, *, what: str, max_bytes: int,
                      error: type[RuanvisionError] = InputError) -> bytes:
    """The bytes of ``path``, a regular file of at most ``max_bytes``; else ``error`` naming it.

    ``what`` names the kind of file in messages ("image", "rig file"). The file
    is examined with ``stat`` before it is opened, and opened non-blocking, so
    that a FIFO or a device is refused without waiting on it or touching it.
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read this {what}: {exc.strerror}") from None
    except ValueError as exc:  # an embedded NUL in the name
        raise error(f"{path!r}: not a usable file name ({exc})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = _kind(st.st_mode)
        raise error(f"{path}: is {kind}, not a regular file: give the {what} itself")
    if st.st_size > max_bytes:
        raise error(f"{path}: {_size_text(st.st_size)} is over the {_size_text(max_bytes)} "
                    f"limit for {what}s: not read")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"{path}: cannot read this {what}: {exc.strerror}") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # replaced between stat and open
            raise error(f"{path}: is {_kind(os.fstat(fd).st_mode)}, not a regular file")
        chunks = []
        left = max_bytes + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as exc:
        raise error(f"{path}: cannot read this {what}: {exc.strerror}") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > max_bytes:
        raise error(f"{path}: grew beyond {_size_text(max_bytes)} while being read")
    return data


# -- image headers ----------------------------------------------------------------

_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def image_header(data: bytes) -> tuple[str, int, int] | None:
    """(format, width, height) from an image's header, without decoding it.

    None when the bytes are not one of the formats read here or the header is
    cut short or malformed.
    """
    try:
        if data.startswith(b"\x89PNG\r\n\x1a\n"):
            if data[12:16] != b"IHDR":
                return None
            w, h = struct.unpack(">II", data[16:24])
            return "PNG", w, h
        if data.startswith(b"\xff\xd8"):
            return _jpeg_header(data)
        if data.startswith(b"BM"):
            (dib,) = struct.unpack("<I", data[14:18])
            if dib == 12:
                w, h = struct.unpack("<hh", data[18:22])
            else:
                w, h = struct.unpack("<ii", data[18:26])
            return "BMP", w, abs(h)
        if data[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff_header(data)
        if data.startswith(b"RIFF") and data[8:12] == b"WEBP":
            return _webp_header(data)
        if data[:1] == b"P" and data[1:2] in b"123456" and len(data) > 2:
            return _pnm_header(data)
    except struct.error:  # cut short inside the header
        return None
    return None


def _jpeg_header(data: bytes) -> tuple[str, int, int] | None:
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # standalone markers
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, or the scan before any frame header
            return None
        (length,) = struct.unpack(">H", data[i + 2:i + 4])
        if length < 2:
            return None
        if marker in _JPEG_SOF:
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return "JPEG", w, h
        i += 2 + length
    return None


def _tiff_header(data: bytes) -> tuple[str, int, int] | None:
    end = "<" if data[:2] == b"II" else ">"
    (ifd,) = struct.unpack(end + "I", data[4:8])
    (count,) = struct.unpack(end + "H", data[ifd:ifd + 2])
    size: dict[int, int] = {}
    for k in range(count):
        at = ifd + 2 + 12 * k
        tag, kind = struct.unpack(end + "HH", data[at:at + 4])
        if tag in (256, 257):
            if kind == 3:
                (value,) = struct.unpack(end + "H", data[at + 8:at + 10])
            elif kind == 4:
                (value,) = struct.unpack(end + "I", data[at + 8:at + 12])
            else:
                return None
            size[tag] = value
    if 256 not in size or 257 not in size:
        return None
    return "TIFF", size[256], size[257]


def _webp_header(data: bytes) -> tuple[str, int, int] | None:
    chunk = data[12:16]
    if chunk == b"VP8X":
        w = int.from_bytes(data[24:27], "little") + 1
        h = int.from_bytes(data[27:30], "little") + 1
        return ("WebP", w, h) if len(data) >= 30 else None
    if chunk == b"VP8L":
        (bits,) = struct.unpack("<I", data[21:25])
        return "WebP", (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8 ":
        w, h = struct.unpack("<HH", data[26:30])
        return "WebP", w & 0x3FFF, h & 0x3FFF
    return None


def _pnm_header(data: bytes) -> tuple[str, int, int] | None:
    tokens: list[bytes] = []
    i = 2
    while len(tokens) < 2 and i < min(len(data), 4096):
        c = data[i:i + 1]
        if c == b"#":
            j = data.find(b"\n", i)
            i = len(data) if j < 0 else j + 1
        elif c.isspace():
            i += 1
        else:
            j = i
            while j < len(data) and not data[j:j + 1].isspace() and data[j:j + 1] != b"#":
                j += 1
            tokens.append(data[i:j])
            i = j
    if len(tokens) < 2 or not all(t.isdigit() and len(t) <= 9 for t in tokens):
        return None
    return "PNM", int(tokens[0]), int(tokens[1])


def check_image_header(data: bytes, where: str,
                       expected_px: tuple[int, int] | None = None) -> tuple[str, int, int]:
    """The header's (format, width, height), or InputError: not an image read here, no
    pixels, over :data:`MAX_IMAGE_PIXELS`, or (with ``expected_px`` = (width, height)) another
    size than expected. ``where`` starts every message (a file name, or "step 3 camera front")."""
    head = image_header(data)
    if head is None:
        if not data:
            raise InputError(f"{where}: empty file, not an image")
        raise InputError(f"{where}: not a readable image (expected {IMAGE_FORMATS}; its header "
                         "is missing, cut short or damaged)")
    fmt, w, h = head
    if w <= 0 or h <= 0:
        raise InputError(f"{where}: the {fmt} header says {w}x{h} pixels: a damaged file")
    if w * h > MAX_IMAGE_PIXELS:
        raise InputError(f"{where}: the {fmt} header says {w}x{h} pixels, more than the "
                         f"{MAX_IMAGE_PIXELS / 1e6:g}-megapixel limit: not decoded")
    if expected_px is not None and (w, h) != expected_px and (h, w) != expected_px:
        raise SizeMismatch(where, (w, h), expected_px)
    return head


class SizeMismatch(InputError):
    """An image of another size than its camera's."""

    def __init__(self, where: str, got_px: tuple[int, int], expected_px: tuple[int, int]) -> None:
        super().__init__(f"{where}: image is {got_px[0]}x{got_px[1]}, expected {expected_px[0]}x"
                         f"{expected_px[1]}")
        self.got_px = got_px
        self.expected_px = expected_px


def decode_image(data: bytes, where: str, *, flags: int = cv2.IMREAD_COLOR,
                 expected_px: tuple[int, int] | None = None) -> np.ndarray:
    """Decode image bytes after checking the header; InputError naming ``where`` otherwise.

    ``expected_px`` (width, height) is checked in the header before decoding and in
    the decoded image after (EXIF orientation can turn it).
    """
    check_image_header(data, where, expected_px)
    with quiet_native_stderr():
        try:
            image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
        except cv2.error as exc:
            last = (str(exc).strip().splitlines() or ["?"])[-1]
            raise InputError(f"{where}: OpenCV cannot decode this image ({last})") from None
    if image is None:
        raise InputError(f"{where}: not an image OpenCV can read (truncated or damaged)")
    if expected_px is not None and (image.shape[1], image.shape[0]) != expected_px:
        raise SizeMismatch(where, (image.shape[1], image.shape[0]), expected_px)
    return image


def read_image(path: str | Path, *, flags: int = cv2.IMREAD_COLOR,
               expected_px: tuple[int, int] | None = None) -> np.ndarray:
    """An image file, decoded (BGR uint8 by default); InputError naming the file otherwise."""
    data = read_regular_file(path, what="image", max_bytes=MAX_IMAGE_BYTES)
    return decode_image(data, str(path), flags=flags, expected_px=expected_px)


@contextlib.contextmanager
def quiet_native_stderr() -> Iterator[None]:
    """Silence what the image codecs print on file descriptor 2 (libpng's "PNG input
    buffer is incomplete"): the error is reported once, as our one line."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real descriptor 2 (embedded use)
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
