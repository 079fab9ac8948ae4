"""Streaming log readers: any python-can log format -> chunks of frames as numpy arrays.

A :class:`Chunk` holds up to ``chunk_size`` frames in log order as flat arrays (record
number, timestamp, ID, flags, length, payload bytes), so decoding and statistics can be
vectorised per frame ID and memory stays constant whatever the log size.

Formats (chosen by suffix, ``.gz`` allowed on every one, or forced with ``fmt``):

* ``.blf``  own reader (:class:`BlfSource`): the container walk of python-can's
  ``BLFReader`` with the per-object ``Message`` construction replaced by a numpy view over
  runs of same-size CAN objects. Timestamps are bit-identical to python-can's
  (``ticks / 1e5`` or ``ticks / 1e9`` is the correctly rounded quotient, like
  ``float(Decimal(ticks) * factor)``). Objects spanning containers, padding, CAN FD,
  error frames and unknown object types are handled like python-can. A corrupt container
  body is skipped and counted. A damaged container header (bad signature or size) is
  counted (``corrupt_header``) and the read resynchronises on the next top-level log
  container; a container whose size swallows the next one hands the bytes after its own
  data back, so the swallowed containers are read too; either ends the read "corrupt"
  (:attr:`LogSource.corrupt`). A truncated file or ``.gz`` stops the read with the object,
  container and byte reached, after every frame before the damage was handed on. Two BLF files concatenated (``cat a.blf b.blf``) are both
  read, each with its own start time, and said so in :attr:`LogSource.notes`.
* ``.log``  own candump ``-L`` parser (:class:`CandumpSource`), the full format python-can
  reads and writes: ``(ts) iface ID#DATA [R|T]``, IDs of exactly 3 (11-bit) or 8 (29-bit) hex digits,
  remote frames ``ID#R[len]``, CAN FD ``ID##<flags>DATA``, error frames (CAN_ERR_FLAG).
  A garbled line is counted with its line number and skipped.
* ``.asc .trc .csv .mf4 .db``  python-can's own readers (:class:`PythonCanSource`), fed
  through a line-counting wrapper so every frame and every problem carries its line
  number. A reader exception on one line is counted and the reader resumes on the next
  line with its header state kept (``.mf4`` needs ``asammdf``, ``.db`` is SQLite). A line
  python-can reads without making a frame of it is counted too: as ``garbled``, or as an
  ignored object when it is a log event that is no CAN frame (ASC ``Statistic:``,
  ``Status:``, TRC status lines); headers, comments and blank lines are not counted.

Record numbers: the 1-based *line* of a text log, the 1-based *object* (inside the log
containers) of a BLF, the 1-based *record* (message) of MF4/SQLite; :attr:`LogSource.unit`
names which.
"""

from __future__ import annotations

import gzip
import io
import logging
import math
import re
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from brdct_hil.errors import UserError

__all__ = [
    "FLAG_BRS",
    "FLAG_ERR",
    "FLAG_ESI",
    "FLAG_EXT",
    "FLAG_FD",
    "FLAG_RTR",
    "FLAG_RX",
    "FORMATS",
    "BlfSource",
    "CandumpSource",
    "Chunk",
    "LogSource",
    "Problems",
    "PythonCanSource",
    "ReadFailure",
    "Timeline",
    "detect_format",
    "open_source",
]

FLAG_EXT = 0x01
FLAG_RTR = 0x02
FLAG_ERR = 0x04
FLAG_FD = 0x08
FLAG_RX = 0x10
FLAG_BRS = 0x20
FLAG_ESI = 0x40

#: Input formats by name (``--format``); ``log`` is candump ``-L``.
FORMATS: dict[str, str] = {
    "blf": ".blf",
    "asc": ".asc",
    "log": ".log",
    "candump": ".log",
    "trc": ".trc",
    "csv": ".csv",
    "mf4": ".mf4",
    "db": ".db",
}


class ReadFailure(Exception):
    """The log cannot be read further (unreadable, truncated, corrupt beyond resync).

    ``truncated``: the file ends early (cut inside an object, a ``.gz`` stream ended), as
    opposed to damaged or not a log at all.
    """

    def __init__(self, text: str, *, truncated: bool = False) -> None:
        super().__init__(text)
        self.truncated = truncated


def _read_error(where: str, exc: BaseException) -> ReadFailure:
    """A read error of the (possibly gzipped) file: EOFError is a stream cut short."""
    if isinstance(exc, EOFError):
        return ReadFailure(f"{where}: file truncated: {exc}", truncated=True)
    return ReadFailure(f"{where}: read error (corrupt file?): {exc}")


def id_fault(can_id: int, extended: bool) -> str | None:
    """Why ``can_id`` is no ID of its format (11-bit: up to 0x7FF, 29-bit: up to 0x1FFFFFFF),
    else None. An ID out of range is never masked into range: the frame is garbled."""
    top = 0x1FFFFFFF if extended else 0x7FF
    if 0 <= can_id <= top:
        return None
    return f"{'29' if extended else '11'}-bit ID 0x{can_id:X} above 0x{top:X}"


# -- problem collector -----------------------------------------------------------------------


@dataclass
class Problems:
    """Counts per reason and the first ``keep`` problems with their location."""

    keep: int = 200
    counts: dict[str, int] = field(default_factory=dict)
    first: list[dict[str, Any]] = field(default_factory=list)

    def add(self, reason: str, unit: str, where: int | None, detail: str = "", **extra: Any) -> None:
        self.counts[reason] = self.counts.get(reason, 0) + 1
        if len(self.first) < self.keep:
            item: dict[str, Any] = {"reason": reason}
            if where is not None:
                item[unit] = int(where)
            item.update({k: v for k, v in extra.items() if v is not None})
            if detail:
                item["detail"] = detail
            self.first.append(item)

    def add_many(self, reason: str, unit: str, where: np.ndarray, detail: str = "", **extra: Any) -> None:
        """Bulk version: ``where`` is an array of locations (first ones kept)."""
        n = int(where.size)
        if not n:
            return
        room = max(0, self.keep - len(self.first))
        for w in where[:room].tolist():
            item: dict[str, Any] = {"reason": reason, unit: int(w)}
            item.update({k: v for k, v in extra.items() if v is not None})
            if detail:
                item["detail"] = detail
            self.first.append(item)
        self.counts[reason] = self.counts.get(reason, 0) + n

    @property
    def dropped(self) -> int:
        return sum(self.counts.values()) - len(self.first)


# -- chunks ---------------------------------------------------------------------------------


@dataclass
class Chunk:
    """Frames in log order. ``data`` is ``(n, width)`` uint8, zero padded beyond ``length``."""

    rec: np.ndarray  # int64 line / object / record number
    t: np.ndarray  # float64 timestamp [s], as python-can reports it
    can_id: np.ndarray  # uint32 arbitration ID (29 bits)
    flags: np.ndarray  # uint8 FLAG_* bits
    length: np.ndarray  # uint8 payload bytes
    data: np.ndarray  # uint8 (n, 8) or (n, 64)

    #: set by :class:`Timeline`: True where the log's timestamp was unusable (replaced)
    t_bad: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.rec.size)

    @staticmethod
    def concat(parts: list[Chunk]) -> Chunk:
        if len(parts) == 1:
            return parts[0]
        width = max(p.data.shape[1] for p in parts)
        datas = [p.data if p.data.shape[1] == width else _widen(p.data, width) for p in parts]
        return Chunk(
            np.concatenate([p.rec for p in parts]),
            np.concatenate([p.t for p in parts]),
            np.concatenate([p.can_id for p in parts]),
            np.concatenate([p.flags for p in parts]),
            np.concatenate([p.length for p in parts]),
            np.concatenate(datas),
        )

    def payload(self, i: int) -> bytes:
        return self.data[i, : self.length[i]].tobytes()


def _widen(data: np.ndarray, width: int) -> np.ndarray:
    out = np.zeros((data.shape[0], width), dtype=np.uint8)
    out[:, : data.shape[1]] = data
    return out


class _RowBuffer:
    """Collects single frames (slow paths) and array blocks (fast paths) into chunks."""

    def __init__(self) -> None:
        self.parts: list[Chunk] = []
        self.n_parts = 0
        self.rows_rec: list[int] = []
        self.rows_t: list[float] = []
        self.rows_id: list[int] = []
        self.rows_flags: list[int] = []
        self.rows_data: list[bytes] = []

    def __len__(self) -> int:
        return self.n_parts + len(self.rows_rec)

    def row(self, rec: int, t: float, can_id: int, flags: int, data: bytes) -> None:
        self.rows_rec.append(rec)
        self.rows_t.append(t)
        self.rows_id.append(can_id)
        self.rows_flags.append(flags)
        self.rows_data.append(data)

    def block(self, chunk: Chunk) -> None:
        self._flush_rows()
        if len(chunk):
            self.parts.append(chunk)
            self.n_parts += len(chunk)

    def flush(self) -> None:
        """Turn the single rows collected so far into arrays (bounds the Python objects alive)."""
        self._flush_rows()

    def _flush_rows(self) -> None:
        if not self.rows_rec:
            return
        datas = self.rows_data
        width = 8 if max(map(len, datas)) <= 8 else 64
        buf = b"".join(d.ljust(width, b"\0") for d in datas)
        n = len(datas)
        chunk = Chunk(
            np.array(self.rows_rec, dtype=np.int64),
            np.array(self.rows_t, dtype=np.float64),
            np.array(self.rows_id, dtype=np.uint32),
            np.array(self.rows_flags, dtype=np.uint8),
            np.fromiter(map(len, datas), dtype=np.uint8, count=n),
            np.frombuffer(buf, dtype=np.uint8).reshape(n, width),
        )
        self.rows_rec, self.rows_t, self.rows_id, self.rows_flags, self.rows_data = [], [], [], [], []
        self.parts.append(chunk)
        self.n_parts += n

    def take(self) -> Chunk | None:
        self._flush_rows()
        if not self.parts:
            return None
        chunk = Chunk.concat(self.parts)
        self.parts, self.n_parts = [], 0
        return chunk


# -- sources --------------------------------------------------------------------------------


def detect_format(path: Path, fmt: str | None = None) -> tuple[str, bool]:
    """``(suffix, gzipped)`` of ``path``; ``fmt`` (a :data:`FORMATS` key) overrides the suffix."""
    suffixes = [s.lower() for s in path.suffixes]
    gz = bool(suffixes) and suffixes[-1] == ".gz"
    if fmt and fmt != "auto":
        try:
            return FORMATS[fmt], gz
        except KeyError:
            raise UserError(f"unknown log format {fmt!r} (known: {', '.join(sorted(FORMATS))})") from None
    real = suffixes[-2] if gz and len(suffixes) >= 2 else (suffixes[-1] if suffixes and not gz else "")
    if real not in FORMATS.values():
        known = ", ".join(sorted(set(FORMATS.values())))
        raise UserError(
            f"{path}: cannot tell the log format from the suffix {''.join(path.suffixes) or '(none)'!r} "
            f"(known: {known}, each optionally .gz); use --format"
        )
    return real, gz


class LogSource:
    """Base: a log file read as chunks. ``problems`` collects read problems."""

    unit = "record"
    name = "?"

    def __init__(self, path: Path, gz: bool, problems: Problems) -> None:
        self.path = path
        self.gz = gz
        self.problems = problems
        try:
            self.size = path.stat().st_size
        except OSError:
            self.size = 0
        self._raw: BinaryIO | None = None
        self.records = 0  # last record number reached
        self.ignored_objects = 0  # non-frame objects skipped (BLF markers, ...)
        self.notes: list[str] = []  # facts about the log worth a line in the report
        self.truncated: str | None = None  # read to its end, but the log says it ends early (why)
        self.corrupt: str | None = None  # read to its end past damage that lost part of it (the first)

    def position(self) -> int:
        """Bytes of the file consumed so far (for the progress bar)."""
        raw = self._raw
        try:
            return raw.tell() if raw is not None and not raw.closed else self.size
        except (OSError, ValueError):
            return 0

    def _open_binary(self) -> BinaryIO:
        try:
            raw = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        except OSError as exc:
            raise ReadFailure(f"cannot open: {exc.strerror or exc}") from None
        self._raw = raw
        if self.gz:
            return gzip.GzipFile(fileobj=raw, mode="rb")  # type: ignore[return-value]
        return raw

    def close(self) -> None:
        if self._raw is not None:
            self._raw.close()

    def chunks(self, size: int) -> Iterator[Chunk]:  # pragma: no cover - abstract
        raise NotImplementedError


# -- timestamps -----------------------------------------------------------------------------

#: how many frames after a step are searched for time coming back (an outlier, or a run of them)
_OUTLIER_LOOKAHEAD = 256
#: a step forward longer than this [s] is a jump of the clock, not a quiet bus (frames are ms apart)
_JUMP_S = 60.0


class Timeline:
    """Makes the timestamps of a log usable for timing: finite and never going backwards.

    Applied to every chunk in log order (:meth:`apply`). A log whose time is finite and
    monotonic is left bit-for-bit as it is. Otherwise, each kind counted as a problem with
    its record number and the raw value:

    * ``timestamp_nonfinite`` (nan, inf): the frame takes the previous frame's time;
    * ``timestamp_outlier``: one frame (or a short run, up to 16 frames) out of line with
      its neighbours -- behind the frame before it while the frames after it come back, or
      ahead of both the frame before and the frame after it; it takes the previous time;
    * ``timestamp_backwards``: time steps back and stays back (clock set back, logs
      appended): the rest of the log is shifted so that the step counts as zero;
    * ``timestamp_jump``: time steps forward by more than 60 s and stays there (clock set
      forward): the rest of the log is shifted back so that the step counts as zero.

    An outlier run (e.g. frames stamped 0.0 amid epoch times) is found up to 256 frames
    long; each of its frames is counted.

    The frames themselves are kept (decoded, counted, re-run); :attr:`Chunk.t_bad` marks
    the ones whose time was replaced, so the statistics skip the steps to and from them.
    """

    def __init__(self, problems: Problems, unit: str) -> None:
        self.problems = problems
        self.unit = unit
        self.offset = 0.0  # added to the raw time since a step back
        self.last_raw: float | None = None  # raw and handed-on time of the last frame kept as it was
        self.last: float | None = None
        self.prev_raw: float | None = None  # the same for the kept frame before it
        self.prev: float | None = None

    def apply(self, chunk: Chunk) -> None:
        t = chunk.t
        if not len(chunk):
            return
        step = np.diff(t)
        clean = bool(np.isfinite(t).all()) and bool((step >= 0).all()) and bool((step <= _JUMP_S).all())
        if clean and (self.last_raw is None or self.last_raw <= t[0] <= self.last_raw + _JUMP_S):
            if self.offset:
                chunk.t = t + self.offset
            if t.size >= 2:
                self.prev_raw, self.prev = float(t[-2]), float(chunk.t[-2])
            else:
                self.prev_raw, self.prev = self.last_raw, self.last
            self.last_raw, self.last = float(t[-1]), float(chunk.t[-1])
            return
        chunk.t, chunk.t_bad = self._repair(chunk.t, chunk.rec)

    def _repair(self, raw: np.ndarray, rec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = np.empty(raw.size, dtype=np.float64)
        bad = np.zeros(raw.size, dtype=bool)
        values = raw.tolist()
        last_i = -1  # index in this chunk of the last frame kept (-1: an earlier chunk)
        for i, x in enumerate(values):
            if not math.isfinite(x):
                self._count("timestamp_nonfinite", rec[i], x)
                bad[i] = True
                out[i] = self._hold(values, i)
                continue
            if self.last_raw is not None and x > self.last_raw + _JUMP_S:
                ahead = values[i + 1 : i + 1 + _OUTLIER_LOOKAHEAD]
                bad[i] = True
                if any(v <= self.last_raw + _JUMP_S for v in ahead if math.isfinite(v)):  # time comes back
                    self._count("timestamp_outlier", rec[i], x)
                    out[i] = self.last
                    continue
                self._count("timestamp_jump", rec[i], x, f"{x - self.last_raw:.6g} s")
                self.offset = self.last - x  # type: ignore[operator]
            elif self.last_raw is not None and x < self.last_raw:
                ahead = values[i + 1 : i + 1 + _OUTLIER_LOOKAHEAD]
                if any(v >= self.last_raw for v in ahead if math.isfinite(v)):  # time comes back: this one is off
                    self._count("timestamp_outlier", rec[i], x)
                    bad[i] = True
                    out[i] = self.last
                    continue
                if last_i == i - 1 >= 0 and self.prev_raw is not None and x >= self.prev_raw:
                    # the frame before jumped ahead of both its neighbours: it was the outlier
                    self._count("timestamp_outlier", rec[i - 1], self.last_raw)
                    bad[i - 1] = True
                    out[i - 1] = self.prev
                    self.last_raw, self.last = self.prev_raw, self.prev
                else:
                    self._count("timestamp_backwards", rec[i], x, f"{x - self.last_raw:.6g} s")
                    self.offset = self.last - x  # type: ignore[operator]
            out[i] = x + self.offset
            self.prev_raw, self.prev = self.last_raw, self.last
            self.last_raw, self.last = x, float(out[i])
            last_i = i
        return out, bad

    def _hold(self, values: list[float], i: int) -> float:
        """Time for a frame without one: the previous frame's, else the next finite one's."""
        if self.last is not None:
            return self.last
        nxt = next((v for v in values[i + 1 :] if math.isfinite(v)), 0.0)
        return nxt + self.offset

    def _count(self, reason: str, rec: Any, raw: float, detail: str = "") -> None:
        self.problems.add(reason, self.unit, int(rec), f"timestamp {raw!r}" + (f" (step {detail})" if detail else ""))


# ---- BLF -----------------------------------------------------------------------------------

_FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
_OBJ_BASE = struct.Struct("<4sHHLL")
_OBJ_V1 = struct.Struct("<LHHQ")
_OBJ_V2 = struct.Struct("<LBxHQ8x")
_CONTAINER = struct.Struct("<H6xL4x")
_CAN_MSG = struct.Struct("<HBBL8s")
_CAN_FD_MSG = struct.Struct("<HBBLLBBB5x64s")
_CAN_FD_MSG_64 = struct.Struct("<BBBBLLLLLLLHBBL")
_CAN_ERROR_EXT = struct.Struct("<HHLBBBxLLH2x8s")
_LOG_CONTAINER = 10
_CAN_MESSAGE = 1
_CAN_MESSAGE2 = 86
_CAN_ERROR_EXT_T = 73
_CAN_FD_MESSAGE = 100
_CAN_FD_MESSAGE_64 = 101
_EXT = 0x80000000
_LOBJ = int.from_bytes(b"LOBJ", "little")
_DLC2LEN = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def _blf_dtype(stride: int) -> np.dtype:
    """One header-v1 CAN_MESSAGE(2) object of ``stride`` bytes as a numpy record."""
    return np.dtype(
        {
            "names": ["sig", "hver", "size", "type", "tflags", "ts", "chan", "mflags", "dlc", "id", "data"],
            "formats": ["<u4", "<u2", "<u4", "<u4", "<u4", "<u8", "<u2", "u1", "u1", "<u4", ("u1", (8,))],
            "offsets": [0, 6, 8, 12, 16, 24, 32, 34, 35, 36, 40],
            "itemsize": stride,
        }
    )


class BlfSource(LogSource):
    unit = "object"
    name = "blf"

    def chunks(self, size: int) -> Iterator[Chunk]:
        """Frames of every log container; on damage the frames read before it come first, then
        :class:`ReadFailure` says where (object, container, byte) and what."""
        buf = _RowBuffer()
        try:
            yield from self._walk(size, buf)
        except ReadFailure:
            chunk = buf.take()
            if chunk is not None:
                yield chunk
            raise

    def _read(self, f: BinaryIO, n: int, container: int) -> bytes:
        """Up to ``n`` bytes; a ``.gz`` cut short returns what it still had (its frames are kept)."""
        parts: list[bytes] = []
        got = 0
        if self._back:  # bytes handed back by a container that had swallowed them
            part, self._back = self._back[:n], self._back[n:]
            parts.append(part)
            got = len(part)
        try:
            while got < n:
                part = f.read1(n - got) if self.gz else f.read(n - got)  # type: ignore[attr-defined]
                if not part:
                    break
                parts.append(part)
                got += len(part)
        except EOFError as exc:  # the gzip stream ended early
            if not got:
                raise ReadFailure(self._where(container, f"file truncated ({exc})"), truncated=True) from None
        except (OSError, zlib.error) as exc:
            raise ReadFailure(self._where(container, f"read error: {exc}")) from None
        self._offset += got
        return b"".join(parts)

    def _unread(self, data: bytes) -> None:
        """Hand ``data`` back: the next reads return it before the rest of the file."""
        self._back = data + self._back
        self._offset -= len(data)

    def _damaged(self, container: int, text: str) -> None:
        """A damaged object header (the log goes on after it): counted; the read ends corrupt."""
        self.problems.add("corrupt_header", self.unit, self._obj + 1, self._where(container, text))
        if self.corrupt is None:
            self.corrupt = self._where(container, text)

    def _resync(self, f: BinaryIO, window: bytes, container: int, why: str) -> None:
        """Skip to the next top-level log container (``LOBJ`` of type 10) after ``window``."""
        start = self._at
        pos = 1
        while True:
            idx = window.find(b"LOBJ", pos)
            if idx >= 0 and idx + 16 <= len(window):
                if int.from_bytes(window[idx + 12 : idx + 16], "little") == _LOG_CONTAINER:
                    self._unread(window[idx:])
                    self._damaged(container, f"{why}: {self._offset - start} bytes skipped to the next log container")
                    return
                pos = idx + 1
                continue
            keep = max(pos, len(window) - 15 if idx < 0 else idx)
            more = self._read(f, 1 << 16, container)
            if not more:
                self._damaged(container, f"{why}: {self._offset - start} bytes without a further log container: not read")
                return
            window, pos = window[keep:] + more, 0

    def _file_header(self, f: BinaryIO, head: bytes) -> None:
        """Parse a BLF file header whose first ``len(head)`` bytes were read already."""
        from can.io.blf import systemtime_to_timestamp

        head += self._read(f, _FILE_HEADER.size - len(head), 0)
        if len(head) < _FILE_HEADER.size:
            raise ReadFailure(f"not a BLF file: {len(head)} bytes, shorter than the {_FILE_HEADER.size}-byte header")
        header = _FILE_HEADER.unpack(head)
        if header[0] != b"LOGG":
            raise ReadFailure(f"not a BLF file: signature {header[0]!r}, expected b'LOGG'")
        self.start_timestamp = systemtime_to_timestamp(header[14:22])
        self.object_count = header[12]
        self._file_start = self._offset - len(head)
        self._header_size, self._declared_size = header[1], header[10]
        self._read(f, max(0, header[1] - _FILE_HEADER.size), 0)

    def _file_end(self) -> None:
        """At the end of one BLF file: does its header say it was closed, and this long?"""
        size = self._offset - self._file_start
        declared = self._declared_size
        if self.truncated is not None:
            return
        if declared == self._header_size and size > declared:
            # python-can (like CANoe) writes the real size into the header when the log is closed
            self.truncated = (f"BLF file header at byte {self._file_start} was never completed (it says {declared} bytes, "
                              f"{size} are there): the writer did not close the log (killed or crashed?); "
                              f"every frame up to the end was read")
        elif declared > size:
            self.truncated = f"BLF file at byte {self._file_start} is {size} bytes, its header says {declared}: cut short?"

    def _walk(self, size: int, buf: _RowBuffer) -> Iterator[Chunk]:
        self._offset = 0  # bytes of the (decompressed) stream consumed
        self._at = 0  # where the current top-level object starts
        self._obj = 0  # inner objects seen
        self._dtypes: dict[int, np.dtype] = {}
        self._back = b""
        f = self._open_binary()
        self._file_header(f, b"")
        tail = b""
        container = 0
        while True:
            self._at = self._offset
            base = self._read(f, _OBJ_BASE.size, container)
            if not base:
                break
            if base[:4] == b"LOGG":
                # a second BLF file appended to the first (cat a.blf b.blf): read it too
                self._offset -= len(base)
                self._file_end()
                self._offset += len(base)
                self._file_header(f, base)
                self.notes.append(f"two BLF files concatenated: a second file header at byte {self._at} "
                                  f"(after object {self._obj}); both read, each with its own start time")
                if tail.strip(b"\0"):
                    self.problems.add("truncated", self.unit, self._obj + 1, f"{len(tail)} bytes of an incomplete object before the second file header")
                tail = b""
                continue
            if len(base) < _OBJ_BASE.size:
                raise ReadFailure(self._where(container, f"file truncated inside an object header ({len(base)} of 16 bytes)"), truncated=True)
            signature, _, _, obj_size, obj_type = _OBJ_BASE.unpack(base)
            if signature != b"LOBJ" or obj_size < _OBJ_BASE.size:
                self._resync(f, base, container, f"corrupt object header (signature {signature!r}, size {obj_size})")
                tail = b""
                continue
            want = obj_size - _OBJ_BASE.size
            body = self._read(f, want, container)
            pad = self._read(f, obj_size % 4, container)
            truncated = len(body) < want
            if obj_type != _LOG_CONTAINER:
                self.ignored_objects += 1
                if truncated:
                    raise ReadFailure(self._where(container, "file truncated inside a top-level object"), truncated=True)
                continue
            container += 1
            if len(body) < _CONTAINER.size:
                raise ReadFailure(self._where(container, "file truncated inside a log container header"), truncated=True)
            method, declared = _CONTAINER.unpack_from(body)
            payload = body[_CONTAINER.size :]
            if method == 0:
                data, rest = payload[:declared], payload[declared:]
                if rest:
                    truncated = self._swallowed(rest + pad, container, declared, len(payload))
            elif method == 2:
                try:
                    inflate = zlib.decompressobj()
                    data = inflate.decompress(payload)
                    if inflate.eof and (inflate.unused_data or truncated):
                        truncated = self._swallowed(inflate.unused_data + pad, container, declared, len(data))
                    elif not inflate.eof and not truncated:
                        self.problems.add("corrupt_container", self.unit, self._obj,
                                          f"log container {container}: compressed stream ends early (object size too small?)")
                    if inflate.eof and len(data) != declared:
                        self.problems.add("corrupt_container", self.unit, self._obj,
                                          f"log container {container}: {len(data)} bytes inflated, its header says {declared}")
                except zlib.error as exc:
                    if truncated:
                        raise ReadFailure(self._where(container, f"file truncated inside log container ({exc})"), truncated=True) from None
                    self.problems.add("corrupt_container", self.unit, self._obj, f"log container {container}: {exc}; skipped")
                    tail = b""
                    continue
            else:
                self.problems.add("corrupt_container", self.unit, self._obj, f"log container {container}: unknown compression method {method}; skipped")
                tail = b""
                continue
            if tail:
                data = tail + data
            pos = self._parse(data, buf, container)
            tail = data[pos:]
            if truncated:  # the frames salvaged from it are yielded by chunks()
                raise ReadFailure(
                    self._where(container, f"file truncated inside log container {container} "
                                f"({len(body)} of {want} bytes); frames up to there were read"), truncated=True)
            while len(buf) >= size:
                chunk = buf.take()
                assert chunk is not None
                yield chunk
        chunk = buf.take()
        if chunk is not None:
            yield chunk
        self._file_end()
        if tail.strip(b"\0"):
            self.problems.add("truncated", self.unit, self._obj + 1, f"{len(tail)} bytes of an incomplete object at the end of the last container")

    def _swallowed(self, extra: bytes, container: int, declared: int, used: int) -> bool:
        """A container whose object size reaches past its own data: the bytes after it (``extra``)
        are handed back from the next ``LOBJ`` on, so the containers it swallowed are read too.
        Returns False (the container itself is complete, not cut)."""
        self._damaged(container, f"log container {container}: object size reaches {len(extra)} bytes past its data "
                                 f"({used} bytes, header says {declared} uncompressed)")
        idx = extra.find(b"LOBJ")
        if idx >= 0:
            self._unread(extra[idx:])
        return False

    def _where(self, container: int, text: str) -> str:
        return f"object {self._obj} (log container {container}, byte {self._at}): {text}"

    def _parse(self, data: bytes, buf: _RowBuffer, container: int) -> int:
        """Parse complete objects of ``data``; return where the incomplete tail starts."""
        n_data = len(data)
        pos = 0
        slow_budget = 0
        unpack_base = _OBJ_BASE.unpack_from
        while True:
            if pos + 16 > n_data:
                return pos
            if data[pos : pos + 4] != b"LOBJ":
                found = data.find(b"LOBJ", pos, pos + 8)
                if found < 0:
                    if pos + 8 > n_data:
                        return pos
                    # resynchronise on the next signature (python-can gives up here)
                    found = data.find(b"LOBJ", pos)
                    self.problems.add("garbled", self.unit, self._obj + 1,
                                      f"log container {container}: no object signature at offset {pos}; "
                                      + ("resynchronised" if found >= 0 else "rest of the container skipped"))
                    if found < 0:
                        return n_data
                pos = found
                if pos + 16 > n_data:
                    return pos
            _, header_size, header_version, obj_size, obj_type = unpack_base(data, pos)
            if obj_size < 16:
                self.problems.add("garbled", self.unit, self._obj + 1, f"log container {container}: object size {obj_size}")
                pos += 4
                continue
            next_pos = pos + obj_size
            if next_pos > n_data:
                return pos
            # fast path: a run of same-size header-v1 CAN messages
            if slow_budget <= 0 and header_version == 1 and obj_type in (_CAN_MESSAGE, _CAN_MESSAGE2) and obj_size % 4 == 0 and obj_size >= 48:
                taken = self._fast_run(data, pos, obj_size, buf)
                if taken:
                    pos += taken * obj_size
                    continue
                slow_budget = 64
            slow_budget -= 1
            self._obj += 1
            self._slow_object(data, pos, header_size, header_version, obj_size, obj_type, buf)
            pos = next_pos

    def _fast_run(self, data: bytes, pos: int, stride: int, buf: _RowBuffer) -> int:
        n = (len(data) - pos) // stride
        dt = self._dtypes.get(stride)
        if dt is None:
            dt = self._dtypes[stride] = _blf_dtype(stride)
        recs = np.frombuffer(data, dtype=dt, count=n, offset=pos)
        ok = (recs["sig"] == _LOBJ) & (recs["hver"] == 1) & (recs["size"] == stride)
        typ = recs["type"]
        ok &= (typ == _CAN_MESSAGE) | (typ == _CAN_MESSAGE2)
        m = n if ok.all() else int(np.argmin(ok))
        if m == 0:
            return 0
        recs = recs[:m]
        ticks = recs["ts"].astype(np.float64)
        tflags = recs["tflags"]
        if (tflags == 2).all():
            t = ticks / 1e9
        else:
            t = np.where(tflags == 1, ticks / 1e5, ticks / 1e9)
        t = t + self.start_timestamp
        raw_id = recs["id"]
        mflags = recs["mflags"]
        flags = np.where(raw_id & _EXT, FLAG_EXT, 0).astype(np.uint8)
        flags |= np.where(mflags & 0x80, FLAG_RTR, 0).astype(np.uint8)
        flags |= np.where(mflags & 0x01, 0, FLAG_RX).astype(np.uint8)
        dlc = recs["dlc"]
        length = np.minimum(dlc, 8).astype(np.uint8)
        data8 = np.array(recs["data"], dtype=np.uint8)  # copy out of the container buffer
        if (length < 8).any():  # python-can keeps data[:dlc] only
            data8[np.arange(8)[None, :] >= length[:, None]] = 0
        rec = np.arange(self._obj + 1, self._obj + m + 1, dtype=np.int64)
        self._obj += m
        can_id = raw_id & ~np.uint32(_EXT)
        bad = can_id > np.where(raw_id & _EXT, np.uint32(0x1FFFFFFF), np.uint32(0x7FF))
        if bad.any():  # never masked into range
            self.problems.add_many("garbled", self.unit, rec[bad], "ID above 0x7FF (11-bit) or 0x1FFFFFFF (29-bit)")
            keep = ~bad
            rec, t, can_id, flags, length, data8 = rec[keep], t[keep], can_id[keep], flags[keep], length[keep], data8[keep]
        buf.block(Chunk(rec, t, can_id.astype(np.uint32), flags, length, data8))
        return m

    def _frame(self, buf: _RowBuffer, t: float, raw_id: int, flags: int, payload: bytes) -> None:
        """One frame of a BLF object (``raw_id``: bit 31 says 29-bit); an ID out of range is garbled."""
        can_id = raw_id & ~_EXT
        fault = id_fault(can_id, bool(raw_id & _EXT))
        if fault is not None:
            self.problems.add("garbled", self.unit, self._obj, fault)
            return
        buf.row(self._obj, t, can_id, flags, payload)

    def _slow_object(
        self, data: bytes, pos: int, header_size: int, header_version: int, obj_size: int, obj_type: int, buf: _RowBuffer
    ) -> None:
        p = pos + _OBJ_BASE.size
        if header_version == 1:
            tflags, _, _, ticks = _OBJ_V1.unpack_from(data, p)
            p += _OBJ_V1.size
        elif header_version == 2:
            tflags, _, _, ticks = _OBJ_V2.unpack_from(data, p)
            p += _OBJ_V2.size
        else:
            self.problems.add("garbled", self.unit, self._obj, f"unknown object header version {header_version}")
            return
        t = (ticks / 1e5 if tflags == 1 else ticks / 1e9) + self.start_timestamp
        try:
            if obj_type in (_CAN_MESSAGE, _CAN_MESSAGE2):
                _, mflags, dlc, can_id, payload = _CAN_MSG.unpack_from(data, p)
                flags = (FLAG_EXT if can_id & _EXT else 0) | (FLAG_RTR if mflags & 0x80 else 0) | (0 if mflags & 1 else FLAG_RX)
                self._frame(buf, t, can_id, flags, payload[: min(dlc, 8)])
            elif obj_type == _CAN_ERROR_EXT_T:
                m = _CAN_ERROR_EXT.unpack_from(data, p)
                dlc, can_id, payload = m[5], m[7], m[9]
                buf.row(self._obj, t, can_id & 0x1FFFFFFF, FLAG_ERR | FLAG_RX | (FLAG_EXT if can_id & _EXT else 0), payload[: min(dlc, 8)])
            elif obj_type == _CAN_FD_MESSAGE:
                _, mflags, dlc, can_id, _, _, fd_flags, valid, payload = _CAN_FD_MSG.unpack_from(data, p)
                flags = (FLAG_EXT if can_id & _EXT else 0) | (FLAG_RTR if mflags & 0x80 else 0) | (0 if mflags & 1 else FLAG_RX)
                flags |= (FLAG_FD if fd_flags & 1 else 0) | (FLAG_BRS if fd_flags & 2 else 0) | (FLAG_ESI if fd_flags & 4 else 0)
                self._frame(buf, t, can_id, flags, payload[:valid])
            elif obj_type == _CAN_FD_MESSAGE_64:
                m = _CAN_FD_MSG_64.unpack_from(data, p)
                valid, can_id, fd_flags, direction, ext_off = m[2], m[4], m[6], m[12], m[13]
                n_field = min(valid, (ext_off or obj_size) - header_size - _CAN_FD_MSG_64.size)
                start = p + _CAN_FD_MSG_64.size
                payload = data[start : start + max(0, n_field)].ljust(valid, b"\0")
                flags = (FLAG_EXT if can_id & _EXT else 0) | (FLAG_RTR if fd_flags & 0x10 else 0) | (0 if direction else FLAG_RX)
                flags |= (FLAG_FD if fd_flags & 0x1000 else 0) | (FLAG_BRS if fd_flags & 0x2000 else 0) | (FLAG_ESI if fd_flags & 0x4000 else 0)
                self._frame(buf, t, can_id, flags, payload[:64])
            else:
                self.ignored_objects += 1
        except struct.error as exc:
            self.problems.add("garbled", self.unit, self._obj, f"object type {obj_type}: {exc}")


# ---- candump -L ----------------------------------------------------------------------------

_CAN_ERR_FLAG = 0x20000000
#: a candump ID: exactly 3 hex digits (11-bit) or 8 (29-bit, error frames with CAN_ERR_FLAG)
_CANDUMP_ID = re.compile(r"[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8}")


class _LineCounter:
    """Text line iterator over a binary stream that counts lines (python-can readers use it)."""

    def __init__(self, binary: BinaryIO) -> None:
        self._text = io.TextIOWrapper(binary, encoding="utf-8", errors="replace", newline=None)  # type: ignore[arg-type]
        self.line = 0
        self.blocks_begun = self.blocks_ended = 0  # ASC "Begin Triggerblock" / "End TriggerBlock" lines
        self.pending: list[tuple[int, str]] | None = None  # (number, text) of lines no frame came from yet
        self.spill: Any = None  # called with the current line number when ``pending`` grows long
        self._pushed: list[str] = []
        self.closed = False

    def __iter__(self) -> _LineCounter:
        return self

    def __next__(self) -> str:
        if self._pushed:
            return self._pushed.pop()
        line = self._text.readline()
        if not line:
            raise StopIteration
        self.line += 1
        if self.pending is not None:
            self.pending.append((self.line, line))
            if len(self.pending) > 4096 and self.spill is not None:  # many lines without a frame
                self.spill(self.line)
        if line[:1] in ("B", "E", "b", "e"):
            low = line[:18].lower()
            self.blocks_begun += low.startswith("begin triggerblock")
            self.blocks_ended += low.startswith("end triggerblock")
        return line

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def push(self, line: str) -> None:
        """Hand ``line`` out next without counting it (a synthetic header)."""
        self._pushed.append(line)

    def close(self) -> None:
        self.closed = True


class CandumpSource(LogSource):
    unit = "line"
    name = "log"

    def chunks(self, size: int) -> Iterator[Chunk]:
        f = self._open_binary()
        read = getattr(f, "read1", f.read)  # one raw read per call: a truncated .gz keeps what came before
        buf = _RowBuffer()
        problems = self.problems
        no = good = 0  # lines, frames read
        rest = b""
        eof = False
        while not eof:
            try:
                block = read(1 << 20)
            except (OSError, EOFError, zlib.error) as exc:
                chunk = buf.take()
                if chunk is not None:
                    yield chunk
                raise _read_error(f"line {no + 1}", exc) from None
            if block:
                block = rest + block
                cut = block.rfind(b"\n") + 1
                if cut == 0:
                    rest = block
                    continue
                rest = block[cut:]
                block = block[:cut]
            else:
                eof = True
                block, rest = rest, b""
                if not block:
                    break
            unterminated = eof and not block.endswith(b"\n")  # the file's last line, with no newline after it
            lines = block.decode("utf-8", "replace").split("\n")
            if lines and lines[-1] == "":
                lines.pop()
            row = buf.row
            last = len(lines) - 1 if unterminated else -1

            def bad(i: int, detail: str) -> None:
                # a candump log's last line cut short (as BLF and ASC logs cut short: exit 3), not one garbled line;
                # in a file without a single frame (not a candump log at all) it is one more garbled line
                if i == last and good:
                    self.truncated = f"line {no}: the log ends inside a line that does not parse ({detail}): cut short?"
                else:
                    problems.add("garbled", "line", no, detail)

            for i, line in enumerate(lines):
                no += 1
                parts = line.split()
                n = len(parts)
                if n == 3:
                    ts, _, frame = parts
                    rx = FLAG_RX
                elif n == 4 and parts[3] in ("R", "T", "r", "t"):
                    ts, _, frame, d = parts
                    rx = FLAG_RX if d in ("R", "r") else 0
                elif n == 0:
                    continue
                else:
                    bad(i, f"expected '(time) interface ID#DATA [R|T]', got {line.strip()[:80]!r}")
                    continue
                try:
                    if ts[0] != "(" or ts[-1] != ")":
                        raise ValueError("timestamp not in parentheses")
                    t = float(ts[1:-1])
                    ident, sep, payload = frame.partition("#")
                    if not sep or not ident:
                        raise ValueError("no ID#DATA")
                    if not _CANDUMP_ID.fullmatch(ident):
                        raise ValueError(f"ID {ident[:12]!r} is not 3 (11-bit) or 8 (29-bit) hex digits")
                    can_id = int(ident, 16)
                    flags = rx
                    if len(ident) == 8:
                        flags |= FLAG_EXT
                        if can_id & _CAN_ERR_FLAG:
                            flags |= FLAG_ERR
                    fault = None if flags & FLAG_ERR else id_fault(can_id, bool(flags & FLAG_EXT))
                    if fault is not None:
                        raise ValueError(fault)
                    if payload[:1] == "#":
                        fd = int(payload[1], 16)
                        flags |= FLAG_FD | (FLAG_BRS if fd & 1 else 0) | (FLAG_ESI if fd & 2 else 0)
                        data = bytes.fromhex(payload[2:])
                        if len(data) > 64:
                            raise ValueError("CAN FD payload longer than 64 bytes")
                    elif payload[:1] in ("R", "r"):
                        flags |= FLAG_RTR
                        dlc = int(payload[1:]) if len(payload) > 1 else 0
                        data = b""
                        if not 0 <= dlc <= 8:
                            raise ValueError(f"remote frame length {dlc}")
                    else:
                        data = bytes.fromhex(payload)
                        if len(data) > 8:
                            raise ValueError("classic CAN payload longer than 8 bytes")
                except (ValueError, IndexError) as exc:
                    bad(i, f"{exc}: {line.strip()[:80]!r}")
                    continue
                row(no, t, (0 if flags & FLAG_ERR else can_id & 0x1FFFFFFF), flags, data)
                good += 1
            self.records = no
            buf.flush()
            while len(buf) >= size:
                chunk = buf.take()
                assert chunk is not None
                yield chunk
        chunk = buf.take()
        if chunk is not None:
            yield chunk


# ---- python-can readers (asc, trc, csv, mf4, db) -------------------------------------------


class _CanLogCapture(logging.Handler):
    """Keeps python-can reader warnings (e.g. TRC lines it could not parse) for the line they
    are about; lines without a record are counted through :meth:`PythonCanSource.account`."""

    def __init__(self, source: PythonCanSource) -> None:
        super().__init__(logging.WARNING)
        self.source = source

    def emit(self, record: logging.LogRecord) -> None:
        src = self.source
        if src._lines is not None:
            src._warned[src._lines.line] = f"python-can: {record.getMessage()[:120]}"
        else:
            src.problems.add("garbled", src.unit, None, f"python-can: {record.getMessage()[:120]}")


_ASC_HEADER = re.compile(r"\s*(?:$|//|date\s|base\s|(?:no\s+)?internal\s+events|begin\s+triggerblock|end\s+triggerblock)", re.I)
_ASC_EVENT = re.compile(r"\s*\d+(?:\.\d*)?\s+(?:(?!\d+\s|CANFD\s)\S|(?:\d+|CANFD)\s+(?:Statistic:|Status:|ErrorFrame|SV:|EV:))")
_TRC_EVENT = re.compile(r"\s*\d+\)?\s+\S+(?:\s+\S+){0,3}?\s+(?:ST|EC|ER|EV|Warng|Error|Status)\b|.*\bFFFFFFFF\b")


def _line_kind(suffix: str, text: str) -> str | None:
    """What a line python-can read without making a frame of it is: ``None`` (header,
    comment, blank), ``"ignored"`` (a log event that is not a CAN frame) or ``"garbled"``."""
    if suffix == ".asc":
        if _ASC_HEADER.match(text) or re.match(r"\s*\d+(?:\.\d*)?\s+Start of measurement", text):
            return None
        return "ignored" if _ASC_EVENT.match(text) else "garbled"
    stripped = text.strip()
    if not stripped or stripped.startswith(";"):
        return None
    if suffix == ".trc":
        return "ignored" if _TRC_EVENT.match(text) else "garbled"
    if suffix == ".csv" and stripped.lower().startswith("timestamp,"):
        return None
    return "garbled"


class PythonCanSource(LogSource):
    """python-can's reader for ``suffix``; resumes after a failing line."""

    def __init__(self, path: Path, gz: bool, problems: Problems, suffix: str) -> None:
        super().__init__(path, gz, problems)
        self.suffix = suffix
        self.name = suffix.lstrip(".")
        self.unit = "line" if suffix in (".asc", ".trc", ".csv") else "record"
        self._lines: _LineCounter | None = None
        self._warned: dict[int, str] = {}  # line -> python-can warning about it

    def account(self, upto: int, used: int | None = None) -> None:
        """Count the lines before ``upto`` that gave no frame (``used``: one that was counted
        already, the frame's line or a failed one); the line ``upto`` itself stays pending."""
        lines = self._lines
        if lines is None or not lines.pending:
            return
        keep = [item for item in lines.pending if item[0] >= upto]
        for no, text in lines.pending:
            if no >= upto or no == used:
                continue
            warned = self._warned.pop(no, None)
            kind = "garbled" if warned else _line_kind(self.suffix, text)
            if kind == "garbled":
                self.problems.add("garbled", self.unit, no, warned or f"python-can made no frame of {text.strip()[:80]!r}")
            elif kind == "ignored":
                self.ignored_objects += 1
        lines.pending = keep
        if upto > lines.line:
            self._warned.clear()

    def _reader(self) -> Any:
        import can

        cls = can.io.player.MESSAGE_READERS.get(self.suffix)
        if cls is None:  # pragma: no cover - suffix checked by detect_format
            raise ReadFailure(f"python-can has no reader for {self.suffix}")
        if self.suffix in (".asc", ".trc", ".csv"):
            self._lines = _LineCounter(self._open_binary())
            self._lines.pending, self._lines.spill = [], self.account
            return cls(self._lines)
        if self.gz:
            raise ReadFailure(f"compressed {self.suffix} files are not supported; decompress first")
        try:
            return cls(str(self.path))
        except ImportError as exc:
            raise UserError(f"{self.path}: reading {self.suffix} needs an optional package: {exc}") from None
        except Exception as exc:  # noqa: BLE001
            raise ReadFailure(f"python-can cannot open it: {type(exc).__name__}: {exc}") from None

    def _resume(self, old: Any) -> Any:
        """A fresh reader on the same line stream, header state kept, header not re-read."""
        new = object.__new__(type(old))
        new.__dict__.update(old.__dict__)
        if hasattr(type(old), "_extract_header"):
            new._extract_header = lambda: None  # type: ignore[method-assign]
        elif self.suffix == ".csv" and self._lines is not None:
            self._lines.push("timestamp,arbitration_id,extended,remote,error,dlc,data\n")
        return new

    def _asc_length_fault(self, loc: int) -> str | None:
        """Why classic-CAN ASC line ``loc`` (``... Rx d DLC b0 b1 ...``) is not one frame: more data bytes than its
        DLC (python-can keeps the first DLC of them and drops the rest unsaid; a review), else None."""
        pending = self._lines.pending if self._lines is not None else None
        if not pending or pending[-1][0] != loc:
            return None
        tokens = pending[-1][1].split()
        for i, tok in enumerate(tokens[:-1]):
            if tok in ("d", "D") and tokens[i + 1].isdigit():
                dlc = int(tokens[i + 1])
                n = 0
                for t in tokens[i + 2:]:
                    if len(t) != 2 or not all(c in "0123456789abcdefABCDEF" for c in t):
                        break
                    n += 1
                return f"ASC line has {n} data bytes, its DLC says {dlc}" if n > dlc else None
        return None

    def _csv_flag_fault(self, loc: int) -> str | None:
        """Why the flag columns (extended, remote, error) of CSV line ``loc`` are not each
        exactly ``0`` or ``1`` (python-can reads anything but ``1`` as 0), else None."""
        pending = self._lines.pending if self._lines is not None else None
        if not pending or pending[-1][0] != loc:
            return None
        cols = pending[-1][1].rstrip("\r\n").split(",")
        for name, value in zip(("extended", "remote", "error"), cols[2:5]):
            if value not in ("0", "1"):
                return f"CSV column {name} is {value[:20]!r}, not 0 or 1"
        return None

    def where(self, index: int) -> int:
        return self._lines.line if self._lines is not None else index

    def chunks(self, size: int) -> Iterator[Chunk]:
        reader = self._reader()
        capture = _CanLogCapture(self)
        log = logging.getLogger("can")
        old_propagate = log.propagate
        log.addHandler(capture)
        log.propagate = False
        buf = _RowBuffer()
        index = 0
        last_fail = -1
        try:
            while True:
                try:
                    for msg in reader:
                        index += 1
                        loc = self.where(index)
                        flags = (
                            (FLAG_EXT if msg.is_extended_id else 0)
                            | (FLAG_RTR if msg.is_remote_frame else 0)
                            | (FLAG_ERR if msg.is_error_frame else 0)
                            | (FLAG_FD if msg.is_fd else 0)
                            | (FLAG_RX if msg.is_rx else 0)
                            | (FLAG_BRS if msg.bitrate_switch else 0)
                            | (FLAG_ESI if msg.error_state_indicator else 0)
                        )
                        fault = (self._csv_flag_fault(loc) if self.suffix == ".csv"
                                 else self._asc_length_fault(loc) if self.suffix == ".asc" and not msg.is_fd else None)
                        self.account(loc + 1, used=loc)  # the lines before this frame's gave none
                        data = bytes(msg.data or b"")
                        if len(data) > 64:
                            self.problems.add("garbled", self.unit, loc, f"payload of {len(data)} bytes")
                            continue
                        can_id = int(msg.arbitration_id)
                        if fault is None and not msg.is_error_frame:
                            fault = id_fault(can_id, bool(msg.is_extended_id))
                        if fault is not None:
                            self.problems.add("garbled", self.unit, loc, fault)
                            continue
                        buf.row(loc, float(msg.timestamp), can_id & 0x1FFFFFFF, flags, data)
                        if len(buf) >= size:
                            chunk = buf.take()
                            assert chunk is not None
                            yield chunk
                    break
                except ReadFailure:
                    raise
                except ImportError as exc:
                    raise UserError(f"{self.path}: reading {self.suffix} needs an optional package: {exc}") from None
                except (OSError, EOFError, zlib.error) as exc:
                    chunk = buf.take()
                    if chunk is not None:
                        yield chunk
                    raise _read_error(f"{self.unit} {self.where(index)}", exc) from None
                except Exception as exc:  # noqa: BLE001 - python-can readers raise anything on bad input
                    loc = self.where(index)
                    header_failed = self.suffix == ".trc" and getattr(getattr(reader, "_parse_cols", None), "__name__", "") == "<lambda>"
                    if self._lines is None or loc == last_fail or self._lines.closed or header_failed:
                        chunk = buf.take()
                        if chunk is not None:
                            yield chunk
                        raise ReadFailure(f"{self.unit} {loc}: python-can {self.name} reader failed: {type(exc).__name__}: {exc}") from None
                    last_fail = loc
                    self.account(loc + 1, used=loc)
                    self.problems.add("garbled", self.unit, loc, f"{type(exc).__name__}: {str(exc)[:120]}")
                    reader = self._resume(reader)
            self.records = self.where(index)
            if self._lines is not None:
                self.account(self._lines.line + 1)
            chunk = buf.take()
            if chunk is not None:
                yield chunk
            lines = self._lines
            if lines is not None and lines.blocks_begun > lines.blocks_ended:
                self.truncated = (f"line {lines.line}: the log ends inside a trigger block (no 'End TriggerBlock'): "
                                  "the writer did not close it (killed or crashed?) or the file was cut")
        finally:
            log.removeHandler(capture)
            log.propagate = old_propagate
            try:
                reader.stop()
            except Exception:  # noqa: BLE001, S110
                pass


def open_source(path: Path, fmt: str | None, problems: Problems) -> LogSource:
    """The reader for ``path`` (format by suffix or ``fmt``). Raises UserError for a bad name."""
    suffix, gz = detect_format(path, fmt)
    if not path.exists():
        raise UserError(f"{path}: log file not found")
    if path.is_dir():
        raise UserError(f"{path}: is a directory, not a log file")
    if suffix == ".blf":
        return BlfSource(path, gz, problems)
    if suffix == ".log":
        return CandumpSource(path, gz, problems)
    if suffix == ".mf4":
        try:
            import asammdf  # noqa: F401
        except ImportError:
            raise UserError(f"{path}: reading MF4 needs the optional package asammdf (pip install asammdf)") from None
    return PythonCanSource(path, gz, problems, suffix)
