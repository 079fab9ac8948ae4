"""``--onto-bus INTERFACE:CHANNEL``: send a log's frames onto a python-can bus with their timing.

Only frames read from the log are sent, byte for byte (ID, extended flag, remote flag,
CAN FD flags, payload); nothing is invented or re-encoded. Error frames cannot be sent
and are skipped (counted). Timing: frame ``i`` leaves at ``(t_i - t_0) / speed`` after
the first one (absolute schedule on ``time.perf_counter``, so no drift accumulates);
``--speed 0`` sends as fast as the bus accepts. python-can's ``MessageSync`` has no speed
factor, hence this small scheduler; like MessageSync it compresses idle periods longer
than ``max_idle_s`` (60 s). A non-finite timestamp or a step back in time is no wait
(the frame goes right after the one before; the engine's
:class:`~brdct_hil.replay.reader.Timeline` has counted and repaired them already).

Safety: ``CTRL_CMD`` frames (the controller's commands: PMSM torque and clutch actuator
forces) are **withheld** unless ``allow_commands`` (``--allow-commands``) is given:
replaying commands onto a real bench moves hardware. A CTRL_CMD frame is its data frame
with the ID *and* ID format the DBC gives it (:func:`~brdct_hil.bus.codec.frame_key`),
whatever its payload (a bad CRC is still a command frame). Frames with the same ID number in
another form -- the other ID format (a 29-bit 0x00000100 for the 11-bit 0x100), a remote
frame, a CAN FD frame -- are no commands by the DBC, but a bench that filters on the ID
number alone would take them for one: unless the DBC defines them as another message, they
are withheld as well, counted apart (``command_aliases_withheld``). The counts of withheld frames are reported. Naming
``CTRL_CMD`` in ``--filter`` without ``--allow-commands`` is an error.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from brdct_hil.bus.codec import EXTENDED_KEY_BIT
from brdct_hil.errors import BusConfigError
from brdct_hil.replay.decode import BAD_CRC, BAD_DLC, OK, DecodedChunk, chunk_keys
from brdct_hil.replay.reader import (
    FLAG_BRS,
    FLAG_ERR,
    FLAG_ESI,
    FLAG_EXT,
    FLAG_FD,
    FLAG_RTR,
)

#: Statuses of a DBC frame's data frames (decodable or not): the rows a frame key names.
_DATA_FRAME = np.array([OK, BAD_DLC, BAD_CRC], dtype=np.uint8)

__all__ = ["BusReplayer", "open_bus", "parse_bus_spec"]


def parse_bus_spec(spec: str) -> tuple[str, str]:
    """``"virtual:vcan0"`` -> ``("virtual", "vcan0")`` (the channel may contain ':')."""
    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise BusConfigError(f"--onto-bus {spec!r}: expected INTERFACE:CHANNEL, e.g. socketcan:can0 or virtual:replay")
    return interface, channel


def open_bus(spec: str, **kwargs: Any) -> Any:
    from brdct_hil.bus.interfaces import make_bus

    interface, channel = parse_bus_spec(spec)
    try:
        return make_bus(interface, channel, **kwargs)
    except Exception as exc:  # noqa: BLE001 - python-can raises many types for a bad interface/channel
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise BusConfigError(f"--onto-bus {spec}: cannot open interface {interface!r} channel {channel!r}: {text}") from None


class BusReplayer:
    def __init__(self, bus: Any, *, speed: float = 1.0, allowed: np.ndarray | None = None,
                 command_key: int | None = None, allow_commands: bool = False,
                 max_idle_s: float = 60.0, max_send_errors: int = 100) -> None:
        self.bus = bus
        self.speed = speed
        self.allowed = allowed  # sorted keys (id | ext << 32) to send, None = all
        self.command_key = command_key  # frame key of CTRL_CMD
        self.allow_commands = allow_commands
        self.max_idle_s = max_idle_s
        self.max_send_errors = max_send_errors
        self.sent = self.filtered = self.commands_withheld = self.error_frames = self.send_errors = 0
        self.command_aliases_withheld = 0
        self.first_send_error: str | None = None
        self._t0: float | None = None
        self._last_ts = 0.0  # log time of the last frame sent (a step back or a nan is no wait)
        self._wall0 = 0.0
        self._skipped = 0.0
        self._consecutive_errors = 0

    def send_chunk(self, dec: DecodedChunk) -> None:
        import can

        chunk = dec.chunk
        n = len(chunk)
        if not n:
            return
        flags = chunk.flags
        key = chunk_keys(chunk)
        send = (flags & FLAG_ERR) == 0
        self.error_frames += int(n - send.sum())
        if self.allowed is not None:
            keep = np.isin(key, self.allowed)
            self.filtered += int((send & ~keep).sum())
            send &= keep
        if self.command_key is not None and not self.allow_commands:
            data = np.isin(dec.status, _DATA_FRAME)  # data frames of a DBC message (another one: not an alias)
            cmd = (key == np.uint64(self.command_key)) & data
            alias = (chunk.can_id == self.command_key & ~EXTENDED_KEY_BIT) & ~data
            self.commands_withheld += int((send & cmd).sum())
            self.command_aliases_withheld += int((send & alias).sum())
            send &= ~(cmd | alias)
        rows = np.flatnonzero(send).tolist()
        t = chunk.t
        clock = time.perf_counter
        for r in rows:
            ts = float(t[r])
            if not math.isfinite(ts) or (self._t0 is not None and ts < self._last_ts):  # no wait
                ts = self._last_ts
            elif self._t0 is None:
                self._t0 = ts
                self._wall0 = clock()
            self._last_ts = ts
            if self.speed > 0 and self._t0 is not None:
                due = self._wall0 + self._skipped + (ts - self._t0) / self.speed
                wait = due - clock()
                if wait > self.max_idle_s:
                    self._skipped -= wait - self.max_idle_s
                    due -= wait - self.max_idle_s
                    wait = self.max_idle_s
                if wait > 2e-4:
                    time.sleep(wait - 1e-4)
                while clock() < due:
                    pass
            f = int(flags[r])
            msg = can.Message(
                timestamp=ts,
                arbitration_id=int(chunk.can_id[r]),
                is_extended_id=bool(f & FLAG_EXT),
                is_remote_frame=bool(f & FLAG_RTR),
                is_fd=bool(f & FLAG_FD),
                bitrate_switch=bool(f & FLAG_BRS),
                error_state_indicator=bool(f & FLAG_ESI),
                dlc=int(chunk.length[r]),
                data=None if f & FLAG_RTR else chunk.payload(r),
            )
            try:
                self.bus.send(msg, timeout=0.1)
            except Exception as exc:  # noqa: BLE001 - can.CanError, OSError (ENOBUFS), ...
                self.send_errors += 1
                self._consecutive_errors += 1
                if self.first_send_error is None:
                    self.first_send_error = f"record {int(chunk.rec[r])}: {type(exc).__name__}: {exc}"
                if self._consecutive_errors >= self.max_send_errors:
                    raise BusConfigError(
                        f"--onto-bus: {self._consecutive_errors} sends failed in a row, giving up "
                        f"(first: {self.first_send_error})"
                    ) from None
                continue
            self._consecutive_errors = 0
            self.sent += 1

    def summary(self) -> dict[str, Any]:
        return {
            "sent": self.sent,
            "speed": self.speed,
            "not_in_filter": self.filtered,
            "commands_withheld": self.commands_withheld,
            "command_aliases_withheld": self.command_aliases_withheld,
            "error_frames_skipped": self.error_frames,
            "send_errors": self.send_errors,
            "first_send_error": self.first_send_error,
        }

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001, S110
            pass
