"""Run log: every frame on the bus, both directions, plus a decoded CSV of its signals.

The raw log is written by python-can's own writers, so any python-can reader (and CANoe,
``canplayer``, ...) reads it back: ``blf`` -> :class:`can.BLFWriter` (default), ``asc`` ->
:class:`can.ASCWriter`, ``log`` -> :class:`can.CanutilsLogWriter` (``candump -L``). Received
frames are logged with ``is_rx=True`` and the bus's receive timestamp, sent frames with
``is_rx=False`` and the time they were handed to the bus (both ``time.time()`` based, the
clock python-can stamps received frames with).

Nothing is filtered: frames with unknown IDs, a wrong DLC or a bad CRC are logged raw like
any other and counted per direction and status (:attr:`RunLog.counts`).

With ``decode_at_close`` (the realtime nodes) the decoded CSV is written when the log closes
(normal exit, fault, SIGINT/SIGTERM), from the raw log read back: the loop's writer then only
packs raw frames (a per-frame CSV row of repr'd floats under the interpreter lock had pushed
the controller's wake lateness p99 from ~0.6 ms to 1-4 ms). A killed run keeps the raw log;
``brdct-hil replay`` decodes it.

The decoded CSV has one row per frame: ``time_s, direction, frame, id, dlc, status,
counter``, one column per DBC payload signal (SI, empty when the frame does not carry it)
and the raw ``data`` in hex. Frames are looked up by ID *and* ID format
(:meth:`~brdct_hil.bus.codec.BusCodec.decode_message`): ``id`` prints a 29-bit ID with 8 hex
digits (``0x00000080``), an 11-bit one with 3 (``0x080``), and ``frame`` is empty for every
frame that is no data frame of a DBC message (status ``unknown_id``, ``remote_frame``,
``fd_mismatch``, ``error_frame``).

:class:`RunLog` is a context manager: the files are flushed and closed on a normal exit,
on an exception, and (with :func:`brdct_hil.bus.timing.stop_on_signals` ending the loop)
on SIGINT/SIGTERM. :meth:`RunLog.close` is idempotent.

Loss bound on a crash (SIGKILL, a fault of the interpreter): both files are handed to the
operating system whenever ``flush_interval_s`` (0.1 s, monotonic clock) have passed since
the last flush or ``flush_frames`` (1000) frames were logged since, checked at every
frame; so a killed run loses at most the frames of the last 0.1 s, and at most 1000,
before its last logged frame (the OS keeps what it was handed; a power cut of the machine
itself is not covered, there is no fsync). python-can's ``BLFWriter`` only writes whole log containers of
``max_container_size`` (128 KiB, about 2 700 frames) by itself; the run log closes a
container at every flush instead (a valid BLF with more, smaller containers). A BLF whose
writer never reached :meth:`close` keeps its provisional file header, by which
``brdct-hil replay`` tells it is truncated.
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from types import TracebackType

import can

from brdct_hil.bus.codec import BusCodec, DecodedFrame, FrameStatus, id_text
from brdct_hil.errors import UserError, exc_text
from brdct_hil.outdir import prepare_out_dir

__all__ = ["RUNLOG_SUFFIX", "RunLog", "count_frames", "read_frames"]

RUNLOG_SUFFIX = {"blf": ".blf", "asc": ".asc", "log": ".log"}
#: Counted from the start; the other statuses (remote, CAN FD-mismatched, error frames) once seen.
_STATUSES = tuple(s.value for s in (FrameStatus.OK, FrameStatus.UNKNOWN_ID, FrameStatus.BAD_DLC, FrameStatus.BAD_CRC))


class RunLog:
    """Raw run log (python-can writer) + decoded CSV for one node.

    ``fmt`` is ``blf``, ``asc`` or ``log``; files are ``out_dir/name.<fmt>`` and
    ``out_dir/name_decoded.csv``. ``channel`` names the bus in text logs.
    """

    def __init__(
        self,
        out_dir: str | Path,
        codec: BusCodec,
        *,
        name: str = "runlog",
        fmt: str = "blf",
        decoded_csv: bool = True,
        channel: str = "can0",
        flush_interval_s: float = 0.1,
        flush_frames: int = 1000,
        decode_at_close: bool = False,
    ) -> None:
        if fmt not in RUNLOG_SUFFIX:
            raise UserError(f"run log format {fmt!r}: must be one of {', '.join(RUNLOG_SUFFIX)}")
        out = prepare_out_dir(out_dir, "run log folder")
        self.codec = codec
        self.path = out / f"{name}{RUNLOG_SUFFIX[fmt]}"
        self.csv_path: Path | None = out / f"{name}_decoded.csv" if decoded_csv else None
        self.counts: dict[str, dict[str, int]] = {d: dict.fromkeys(_STATUSES, 0) for d in ("rx", "tx")}
        self._closed = False
        self.decode_at_close = decode_at_close and decoded_csv
        self.flush_interval_s = flush_interval_s
        self.flush_frames = flush_frames
        self._unflushed = 0  # frames logged since the last flush
        self._flushed_at = time.monotonic()
        channel = "".join(channel.split()) or "can0"
        try:
            if fmt == "blf":
                self._writer: can.io.generic.MessageWriter = can.BLFWriter(self.path)
            elif fmt == "asc":
                self._writer = can.ASCWriter(self.path)
            else:
                self._writer = can.CanutilsLogWriter(self.path, channel=channel)
        except OSError as exc:
            raise UserError(f"{self.path}: cannot create the run log: {exc.strerror or exc}") from None
        self._log_channel: str | None = channel if fmt == "log" else None
        self._csv_file: io.TextIOWrapper | None = None
        self._csv = None
        self._columns: dict[str, dict[str, int]] = {}
        if self.csv_path is not None:
            names: list[str] = []
            for frame in codec.names:
                message = codec.message(frame)
                cols: dict[str, int] = {}
                for sig in sorted(codec.signal_names(frame), key=lambda s: message.get_signal_by_name(s).start):
                    cols[sig] = 7 + len(names)
                    names.append(sig if sig not in names else f"{frame}.{sig}")
                self._columns[frame] = cols
            head = ["time_s", "direction", "frame", "id", "dlc", "status", "counter", *names, "data"]
            self._width = len(head)
            self._head = head
            if not self.decode_at_close:
                self._csv_file = open(self.csv_path, "w", newline="", encoding="utf-8")  # noqa: SIM115
                self._csv = csv.writer(self._csv_file)
                self._csv.writerow(head)

    # -- writing ---------------------------------------------------------------------------

    @property
    def frames(self) -> int:
        """Frames logged so far (both directions)."""
        return sum(sum(c.values()) for c in self.counts.values())

    def rx(self, msg: can.Message, decoded: DecodedFrame | None = None) -> None:
        """Log a received frame (``is_rx`` forced True)."""
        msg.is_rx = True
        self._log(msg, "rx", decoded)

    def tx(self, msg: can.Message, decoded: DecodedFrame | None = None) -> None:
        """Log a sent frame (``is_rx`` False; timestamp now unless set)."""
        msg.is_rx = False
        if not msg.timestamp:
            msg.timestamp = time.time()
        self._log(msg, "tx", decoded)

    def _log(self, msg: can.Message, direction: str, decoded: DecodedFrame | None) -> None:
        if self._closed:
            return
        if decoded is None:
            decoded = self.codec.decode_message(msg)
        counts = self.counts[direction]
        counts[decoded.status.value] = counts.get(decoded.status.value, 0) + 1
        # one bus per log: BLF/ASC number it 1 (python-can's channel2int would read digits out of
        # a channel *name*), the candump log names it
        msg.channel = self._log_channel
        self._writer.on_message_received(msg)
        if self._csv is not None:
            self._csv.writerow(self._row(msg, direction, decoded))
        self._unflushed += 1
        if self._unflushed >= self.flush_frames or time.monotonic() - self._flushed_at >= self.flush_interval_s:
            self.flush()

    def _row(self, msg: can.Message, direction: str, decoded: DecodedFrame) -> list[object]:
        row: list[object] = [""] * self._width
        row[0] = repr(msg.timestamp)
        row[1] = direction
        row[2] = decoded.name or ""
        row[3] = id_text(msg.arbitration_id, bool(msg.is_extended_id))
        row[4] = msg.dlc
        row[5] = decoded.status.value
        row[6] = "" if decoded.counter is None else decoded.counter
        if decoded.signals:
            cols = self._columns[decoded.name]  # type: ignore[index]
            for sig, value in decoded.signals.items():
                row[cols[sig]] = repr(value)
        row[-1] = bytes(msg.data).hex()
        return row

    def _decode_raw_log(self) -> None:
        """``decode_at_close``: the decoded CSV from the closed raw log (python-can's reader keeps
        the direction, ``is_rx``, in every format), so that the run itself only writes raw frames."""
        assert self.csv_path is not None
        with open(self.csv_path, "w", newline="", encoding="utf-8") as f:
            out = csv.writer(f)
            out.writerow(self._head)
            decode = self.codec.decode_message
            reader = can.ASCReader(self.path, relative_timestamp=False) if self.path.suffix == ".asc" else can.LogReader(self.path)
            for msg in reader:
                out.writerow(self._row(msg, "rx" if msg.is_rx else "tx", decode(msg)))

    # -- lifecycle -------------------------------------------------------------------------

    def flush(self) -> None:
        """Hand everything logged so far to the OS (a BLF writer closes its current container)."""
        if self._closed:
            return
        self._unflushed = 0
        self._flushed_at = time.monotonic()
        if isinstance(self._writer, can.BLFWriter):
            self._writer._flush()  # noqa: SLF001 - python-can's container write; no public flush
        self._writer.file.flush()
        if self._csv_file is not None:
            self._csv_file.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.stop()
            if self.decode_at_close:
                self._decode_raw_log()
        finally:
            if self._csv_file is not None:
                self._csv_file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def summary(self) -> dict[str, object]:
        return {
            "path": str(self.path),
            "decoded_csv": None if self.csv_path is None else str(self.csv_path),
            "frames": self.frames,
            "rx": dict(self.counts["rx"]),
            "tx": dict(self.counts["tx"]),
        }

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def read_frames(path: str | Path) -> list[can.Message]:
    """Every frame of a log python-can can read (format from the suffix)."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: log file not found")
    try:
        return list(can.LogReader(p))
    except Exception as exc:
        raise UserError(f"{p}: cannot read the log: {exc_text(exc)}") from None


def count_frames(path: str | Path) -> dict[str, int]:
    """``{"rx": n, "tx": n, "total": n}`` of a log, from python-can's reader."""
    frames = read_frames(path)
    rx = sum(1 for m in frames if m.is_rx)
    return {"rx": rx, "tx": len(frames) - rx, "total": len(frames)}
