"""A small TensorBoard event-file writer and reader for scalars, with no dependencies.

TensorBoard reads ``events.out.tfevents.*`` files: TFRecord framing (length, masked CRC-32C of
the length, an ``Event`` protocol buffer, masked CRC-32C of the data). Scalars need only three
messages, encoded here by hand::

    Event   { double wall_time = 1; int64 step = 2; string file_version = 3; Summary summary = 5; }
    Summary { repeated Value value = 1; }
    Value   { string tag = 1; float simple_value = 2; }

``tensorboard --logdir DIR`` shows the files; :func:`read_scalars` reads them back (the tests
use it to check the tags).
"""

from __future__ import annotations

import os
import socket
import struct
import time
from collections.abc import Iterator, Mapping
from pathlib import Path


def _crc_table() -> list[int]:
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc_table()


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli), as TFRecord uses."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc = _TABLE[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def _masked_crc(data: bytes) -> int:
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(n: int) -> bytes:
    out = bytearray()
    n &= (1 << 64) - 1  # int64 as protobuf encodes it
    while True:
        bits = n & 0x7F
        n >>= 7
        if n:
            out.append(bits | 0x80)
        else:
            out.append(bits)
            return bytes(out)


def _field_bytes(number: int, payload: bytes) -> bytes:
    return _varint((number << 3) | 2) + _varint(len(payload)) + payload


def encode_event(
    wall_time: float, step: int, scalars: Mapping[str, float] | None = None, version: str = ""
) -> bytes:
    """One ``Event`` message: a file-version header or a summary of scalars."""
    msg = b"\x09" + struct.pack("<d", wall_time) + b"\x10" + _varint(step)
    if version:
        msg += _field_bytes(3, version.encode())
    if scalars:
        values = b"".join(
            _field_bytes(1, _field_bytes(1, tag.encode()) + b"\x15" + struct.pack("<f", value))
            for tag, value in scalars.items()
        )
        msg += _field_bytes(5, values)
    return msg


def _record(data: bytes) -> bytes:
    header = struct.pack("<Q", len(data))
    return (
        header
        + struct.pack("<I", _masked_crc(header))
        + data
        + struct.pack("<I", _masked_crc(data))
    )


class SummaryWriter:
    """Appends scalar summaries to a new event file in ``logdir``."""

    def __init__(self, logdir: str | Path) -> None:
        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        now = time.time()
        name = f"events.out.tfevents.{int(now)}.{socket.gethostname()}.{os.getpid()}.fleetbid"
        self.path = self.logdir / name
        self._file = self.path.open("ab")
        self._file.write(_record(encode_event(now, 0, version="brain.Event:2")))
        self._file.flush()

    def add_scalars(
        self, scalars: Mapping[str, float], step: int, wall_time: float | None = None
    ) -> None:
        """Write ``{tag: value}`` at ``step`` as one event (non-finite values are skipped)."""
        finite = {k: float(v) for k, v in scalars.items() if v == v and abs(v) != float("inf")}
        when = time.time() if wall_time is None else wall_time
        self._file.write(_record(encode_event(when, step, finite)))

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> SummaryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- reading back


def _read_varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7


def _fields(buf: bytes) -> Iterator[tuple[int, int, object]]:
    i = 0
    while i < len(buf):
        key, i = _read_varint(buf, i)
        number, wire = key >> 3, key & 7
        value: object
        if wire == 0:
            value, i = _read_varint(buf, i)
        elif wire == 1:
            value, i = buf[i : i + 8], i + 8
        elif wire == 5:
            value, i = buf[i : i + 4], i + 4
        elif wire == 2:
            n, i = _read_varint(buf, i)
            value, i = buf[i : i + n], i + n
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        yield number, wire, value


def read_events(path: str | Path) -> Iterator[tuple[float, int, dict[str, float]]]:
    """``(wall_time, step, {tag: value})`` for each event of a file; CRCs are checked."""
    data = Path(path).read_bytes()
    i = 0
    while i < len(data):
        header = data[i : i + 8]
        (length,) = struct.unpack("<Q", header)
        (crc,) = struct.unpack("<I", data[i + 8 : i + 12])
        if crc != _masked_crc(header):
            raise ValueError(f"{path}: bad length CRC at byte {i}")
        body = data[i + 12 : i + 12 + length]
        (crc,) = struct.unpack("<I", data[i + 12 + length : i + 16 + length])
        if crc != _masked_crc(body):
            raise ValueError(f"{path}: bad data CRC at byte {i}")
        i += 16 + length
        wall, step, scalars = 0.0, 0, {}
        for number, _wire, value in _fields(body):
            if number == 1:
                (wall,) = struct.unpack("<d", value)  # type: ignore[arg-type]
            elif number == 2:
                step = int(value)  # type: ignore[call-overload]
            elif number == 5:
                for _n, _w, entry in _fields(value):  # type: ignore[arg-type]
                    parts = {n: v for n, _w2, v in _fields(entry)}  # type: ignore[arg-type]
                    tag = parts[1].decode()  # type: ignore[attr-defined]
                    (scalars[tag],) = struct.unpack("<f", parts[2])  # type: ignore[arg-type]
        yield wall, step, scalars


def read_scalars(logdir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar in the event files of ``logdir``: ``{tag: [(step, value), …]}``."""
    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(Path(logdir).glob("events.out.tfevents.*")):
        for _wall, step, scalars in read_events(path):
            for tag, value in scalars.items():
                out.setdefault(tag, []).append((step, value))
    return out
