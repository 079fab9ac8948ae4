"""Run log: every frame on the bus, both directions, plus a decoded CSV of its signals.

The raw log is written by python-can's own writers, so any python-can reader (and CANoe,
``canplayer``, ...) reads it back: ``blf`` -> :class:`can.BLFWriter` (default), ``asc`` ->
:class:`can.ASCWriter`, ``log`` -> :class:`can.CanutilsLogWriter` (``candump -L``). Received
frames are logged with ``is_rx=True`` and the bus's receive timestamp, sent frames with
``is_rx=False`` and the time they were handed to the bus (both ``time.time()`` based, the
clock python-can stamps received frames with).

Nothing is filtered: frames with unknown IDs, a wrong DLC or a bad CRC are logged raw like
any other and counted per direction and status (:attr:`RunLog.counts`).

The decoded CSV has one row per frame: ``time_s, direction, frame, id, dlc, status,
counter``, one column per DBC payload signal (SI, empty when the frame does not carry it)
and the raw ``data`` in hex.

:class:`RunLog` is a context manager: the files are flushed and closed on a normal exit,
on an exception, and (with :func:`brdct_hil.bus.timing.stop_on_signals` ending the loop)
on SIGINT/SIGTERM. :meth:`RunLog.close` is idempotent.
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from types import TracebackType

import can

from brdct_hil.bus.codec import BusCodec, DecodedFrame, FrameStatus
from brdct_hil.errors import UserError
from brdct_hil.outdir import prepare_out_dir

__all__ = ["RUNLOG_SUFFIX", "RunLog", "count_frames", "read_frames"]

RUNLOG_SUFFIX = {"blf": ".blf", "asc": ".asc", "log": ".log"}
_STATUSES = tuple(s.value for s in FrameStatus)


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
    ) -> None:
        if fmt not in RUNLOG_SUFFIX:
            raise UserError(f"run log format {fmt!r}: must be one of {', '.join(RUNLOG_SUFFIX)}")
        out = prepare_out_dir(out_dir, "run log folder")
        self.codec = codec
        self.path = out / f"{name}{RUNLOG_SUFFIX[fmt]}"
        self.csv_path: Path | None = out / f"{name}_decoded.csv" if decoded_csv else None
        self.counts: dict[str, dict[str, int]] = {d: dict.fromkeys(_STATUSES, 0) for d in ("rx", "tx")}
        self._closed = False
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
            decoded = self.codec.decode(msg.arbitration_id, msg.data)
        self.counts[direction][decoded.status.value] += 1
        # one bus per log: BLF/ASC number it 1 (python-can's channel2int would read digits out of
        # a channel *name*), the candump log names it
        msg.channel = self._log_channel
        self._writer.on_message_received(msg)
        if self._csv is not None:
            row: list[object] = [""] * self._width
            row[0] = repr(msg.timestamp)
            row[1] = direction
            row[2] = decoded.name or ""
            row[3] = f"0x{msg.arbitration_id:X}"
            row[4] = msg.dlc
            row[5] = decoded.status.value
            row[6] = "" if decoded.counter is None else decoded.counter
            if decoded.signals:
                cols = self._columns[decoded.name]  # type: ignore[index]
                for sig, value in decoded.signals.items():
                    row[cols[sig]] = repr(value)
            row[-1] = bytes(msg.data).hex()
            self._csv.writerow(row)

    # -- lifecycle -------------------------------------------------------------------------

    def flush(self) -> None:
        if self._closed:
            return
        if self._csv_file is not None:
            self._csv_file.flush()
        flush = getattr(self._writer, "flush", None)
        if flush is not None:
            try:
                flush()
            except Exception:  # pragma: no cover - BLF flushes whole containers only
                pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.stop()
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
        raise UserError(f"{p}: cannot read the log: {' '.join(str(exc).split()) or type(exc).__name__}") from None


def count_frames(path: str | Path) -> dict[str, int]:
    """``{"rx": n, "tx": n, "total": n}`` of a log, from python-can's reader."""
    frames = read_frames(path)
    rx = sum(1 for m in frames if m.is_rx)
    return {"rx": rx, "tx": len(frames) - rx, "total": len(frames)}
