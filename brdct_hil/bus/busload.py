"""Worst-case bus load of a DBC's cyclic traffic on classic CAN (the ``brdct-hil dbc busload`` front is :mod:`brdct_hil.dbc_cli`).

Frame length with worst-case bit stuffing, classic CAN (Davis, Burns, Bril, Lukkien,
"Controller Area Network (CAN) schedulability analysis: Refuted, revisited and revised",
Real-Time Systems 35(3), 2007, eq. 2, correcting Tindell & Burns 1994):

    C = g + 8 s + 13 + floor((g + 8 s - 1) / 4)   bits

with ``s`` the data bytes and ``g = 34`` for 11-bit identifiers (SOF, ID, RTR, IDE, r0,
DLC, CRC-15 are the 34 stuffable header/trailer bits; 13 = CRC delimiter, ACK slot and
delimiter, 7-bit EOF and the 3-bit interframe space, never stuffed) or ``g = 54`` for
29-bit identifiers. So a standard frame is ``47 + 8 s`` bits plus up to
``floor((34 + 8 s - 1) / 4)`` stuff bits: 135 bits for 8 bytes at worst.

Rate per frame: ``1 / cycle`` from ``GenMsgCycleTime``. A frame that is also sent on
event (``GenMsgSendType`` ``CyclicAndOnEvent``/``OnEvent``) with ``GenMsgDelayTime``
(minimum gap between two sends) is counted at its fastest possible rate,
``1 / min(cycle, delay)``. Frames with neither are reported with rate 0 (not budgeted).
``cycle_overrides`` (frame name -> period in s) replace the DBC period, e.g. to check a
faster configuration before running it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from cantools.database.can import Database, Message

from brdct_hil.bus.codec import BusCodec, load_database
from brdct_hil.errors import UserError, shown

__all__ = [
    "DEFAULT_BITRATE",
    "DEFAULT_LIMIT_PERCENT",
    "BusLoadReport",
    "FrameLoad",
    "bus_load",
    "check_bus_load",
    "check_limit_percent",
    "frame_bits",
]

DEFAULT_BITRATE = 1_000_000
DEFAULT_LIMIT_PERCENT = 60.0
#: Bit rates of classic CAN (ISO 11898-1/-2: 10 kbit/s .. 1 Mbit/s); the load model covers only these.
CLASSIC_BITRATE_RANGE = (10_000, 1_000_000)
#: A cyclic frame period [s]: from 0.1 ms (an 8-byte classic frame takes 0.135 ms at 1 Mbit/s,
#: so a shorter period cannot be met on any bus) to one hour (slower is not a cyclic frame).
PERIOD_RANGE_S = (1e-4, 3600.0)
_EVENT_SEND_TYPES = frozenset({"CyclicAndOnEvent", "OnEvent", "cyclicIfActive", "Event"})


def frame_bits(dlc: int, *, extended: bool = False) -> tuple[int, int]:
    """``(total_bits, stuff_bits)`` of one classic data frame with worst-case stuffing.

    ``total_bits`` includes the 3-bit interframe space and the stuff bits.
    """
    if not 0 <= dlc <= 8:
        raise UserError(f"classic CAN data length {dlc} outside 0..8 bytes")
    g = 54 if extended else 34
    stuff = (g + 8 * dlc - 1) // 4
    return g + 8 * dlc + 13 + stuff, stuff


@dataclass(frozen=True)
class FrameLoad:
    name: str
    frame_id: int
    extended: bool
    dlc: int
    bits: int  # worst case, stuffing and interframe space included
    stuff_bits: int
    period_s: float | None  # None: not budgeted (no cycle time, no event delay)
    frames_per_s: float
    load_percent: float


@dataclass(frozen=True)
class BusLoadReport:
    bitrate: int
    frames: tuple[FrameLoad, ...]
    total_bits_per_s: float
    total_load_percent: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "bitrate": self.bitrate,
            "total_bits_per_s": self.total_bits_per_s,
            "total_load_percent": self.total_load_percent,
            "frames": [asdict(f) for f in self.frames],
        }

    def summary(self, limit_percent: float) -> str:
        verdict = "exceeds" if self.total_load_percent > limit_percent else "within"
        return (
            f"bus load {self.total_load_percent:.1f} % {verdict} limit {limit_percent:.1f} % "
            f"at {self.bitrate} bit/s"
        )

    def table(self) -> str:
        lines = [f"{'frame':<16} {'id':>6} {'dlc':>3} {'bits':>4} {'period ms':>9} {'frames/s':>9} {'load %':>7}"]
        for f in self.frames:
            ident = f"0x{f.frame_id:X}" + ("x" if f.extended else "")
            period = "-" if f.period_s is None else f"{1e3 * f.period_s:g}"
            lines.append(
                f"{f.name:<16} {ident:>6} {f.dlc:>3} {f.bits:>4} {period:>9} "
                f"{f.frames_per_s:>9.1f} {f.load_percent:>7.2f}"
            )
        lines.append(f"{'total':<16} {'':>6} {'':>3} {'':>4} {'':>9} {'':>9} {self.total_load_percent:>7.2f}")
        return "\n".join(lines)


def _attr(message: Message, name: str) -> Any:
    if message.dbc is None:
        return None
    attr = message.dbc.attributes.get(name)
    return None if attr is None else attr.value


def _period_s(message: Message, override: float | None) -> float | None:
    if override is not None:
        return override
    periods = []
    if message.cycle_time:
        periods.append(message.cycle_time / 1000.0)
    delay_ms = _attr(message, "GenMsgDelayTime")
    if message.send_type in _EVENT_SEND_TYPES and delay_ms:
        periods.append(float(delay_ms) / 1000.0)
    return min(periods) if periods else None


def _database(source: Database | BusCodec | str | Path) -> Database:
    if isinstance(source, BusCodec):
        return source.database
    if isinstance(source, Database):
        return source
    return load_database(source)


def bus_load(
    source: Database | BusCodec | str | Path,
    bitrate: int = DEFAULT_BITRATE,
    cycle_overrides: Mapping[str, float] | None = None,
) -> BusLoadReport:
    """Worst-case load of ``source``'s periodic traffic at ``bitrate`` (classic CAN)."""
    lo_bps, hi_bps = CLASSIC_BITRATE_RANGE
    if not (isinstance(bitrate, int) and not isinstance(bitrate, bool) and lo_bps <= bitrate <= hi_bps):
        raise UserError(f"bitrate {shown(bitrate)} must be an integer of bit/s within [{lo_bps}, {hi_bps}] (classic CAN)")
    db = _database(source)
    overrides = dict(cycle_overrides or {})
    known = {m.name for m in db.messages}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise UserError(f"cycle override for unknown frame(s) {', '.join(unknown)}")
    lo, hi = PERIOD_RANGE_S
    for name, period in overrides.items():
        if not period > 0:
            raise UserError(f"cycle override for {name}: period {shown(period)} s must be > 0")
        if not lo <= period <= hi:
            raise UserError(f"cycle override for {name}: period {shown(period)} s must lie within [{lo:g}, {hi:g}] s")
    frames = []
    total = 0.0
    for m in sorted(db.messages, key=lambda m: (m.is_extended_frame, m.frame_id)):
        if m.is_fd:
            raise UserError(f"frame {m.name} is CAN FD; the bus-load model covers classic CAN only")
        bits, stuff = frame_bits(m.length, extended=m.is_extended_frame)
        period = _period_s(m, overrides.get(m.name))
        rate = 0.0 if period is None else 1.0 / period
        bps = bits * rate
        total += bps
        frames.append(FrameLoad(
            m.name, m.frame_id, m.is_extended_frame, m.length, bits, stuff,
            period, rate, 100.0 * bps / bitrate,
        ))
    return BusLoadReport(bitrate, tuple(frames), total, 100.0 * total / bitrate)


def check_limit_percent(limit_percent: float) -> float:
    """``limit_percent`` if it is a budget a bus can have: finite, within (0, 100] % of the bit rate."""
    if not 0.0 < limit_percent <= 100.0:  # also false for nan
        raise UserError(f"bus-load limit {shown(limit_percent)} %: must lie within (0, 100] % of the bit rate")
    return limit_percent


def check_bus_load(
    source: Database | BusCodec | str | Path,
    bitrate: int = DEFAULT_BITRATE,
    cycle_overrides: Mapping[str, float] | None = None,
    limit_percent: float = DEFAULT_LIMIT_PERCENT,
) -> BusLoadReport:
    """:func:`bus_load`, raising :class:`UserError` with the numbers above ``limit_percent``."""
    check_limit_percent(limit_percent)
    report = bus_load(source, bitrate, cycle_overrides)
    if report.total_load_percent > limit_percent:
        raise UserError(report.summary(limit_percent))
    return report
