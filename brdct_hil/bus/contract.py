"""The bus contract the controller and the bench rely on.

:data:`REQUIRED` lists, per frame, the sending node, the signals with their SI unit and
the value tables whose numbers code depends on. :func:`check_database` holds a loaded
DBC against it, so a DBC edited elsewhere fails at start-up with one line naming the
file, the frame and the signal, instead of as a ``KeyError`` at 1 kHz.

The enums below mirror the DBC ``VAL_`` tables; the check makes sure they agree.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

from brdct_hil.errors import DbcError
from brdct_hil.model.signals import Phase

if TYPE_CHECKING:
    from cantools.database.can import Database, Message, Signal

__all__ = [
    "BENCH",
    "COUNTER",
    "CRC",
    "CTRL",
    "SENSOR_SET",
    "SUPERVISOR",
    "REQUIRED",
    "BenchState",
    "CtrlMode",
    "FaultBit",
    "FrameSpec",
    "SignalLayout",
    "ModeRequest",
    "ShiftPhase",
    "ShiftRequest",
    "check_database",
]

# Nodes.
BENCH = "BENCH"
CTRL = "CTRL"
SUPERVISOR = "SUPERVISOR"

#: E2E signal names, present in every protected frame.
COUNTER = "Counter"
CRC = "Crc"


class CtrlMode(enum.IntEnum):
    """CTRL_CMD.CtrlMode. Unknown values must be treated as SAFE by the bench."""

    SAFE = 0
    ARMED = 1
    LOCKSTEP = 2


class BenchState(enum.IntEnum):
    """BENCH_STATUS.BenchState."""

    NORMAL = 0
    SAFE_STATE = 1
    INIT = 2


#: CTRL_STATUS.ShiftPhase: the controller's own phase enum (one value table for core and bus).
ShiftPhase = Phase


class ShiftRequest(enum.IntEnum):
    """SUPERVISOR_REQ.ShiftRequest."""

    NONE = 0
    UPSHIFT_1_2 = 1


class ModeRequest(enum.IntEnum):
    """SUPERVISOR_REQ.ModeRequest."""

    STOP = 0
    RUN = 1


class FaultBit(enum.IntFlag):
    """CTRL_STATUS.FaultBits reason codes (bit allocation fixed by the DBC comment)."""

    RX_TIMEOUT = 1 << 0
    RX_CRC = 1 << 1
    RX_COUNTER = 1 << 2
    RX_DLC_OR_UNKNOWN = 1 << 3
    CMD_LIMIT = 1 << 4
    RATE_LIMIT = 1 << 5
    TIE_UP = 1 << 6
    DEADLINE_OVERRUN = 1 << 7
    BUS_ERROR = 1 << 8
    BUS_OFF = 1 << 9
    BENCH_HEARTBEAT_LOST = 1 << 10
    BENCH_SAFE_STATE = 1 << 11
    SUPERVISOR_STOP = 1 << 12
    PLAUSIBILITY = 1 << 13
    HOLD_LIMIT = 1 << 14
    INTERNAL = 1 << 15


def _choices(enum_type: type[enum.IntEnum]) -> Mapping[str, int]:
    return MappingProxyType({member.name.lower(): int(member) for member in enum_type})


@dataclass(frozen=True)
class SignalLayout:
    """Where a signal sits in its frame and how raw maps to SI: ``phys = offset + scale * raw``."""

    start: int  # DBC start bit
    length: int  # bits
    little_endian: bool  # DBC @1 (Intel); @0 is Motorola
    signed: bool  # DBC '-'
    scale: float
    offset: float

    @classmethod
    def parse(cls, text: str) -> SignalLayout:
        """From the DBC ``SG_`` notation ``"start|length@order+/- (scale,offset)"``."""
        m = _LAYOUT_RE.fullmatch(text)
        if m is None:
            raise ValueError(f"bad signal layout {text!r}")
        return cls(int(m["start"]), int(m["length"]), m["order"] == "1", m["sign"] == "-", float(m["scale"]), float(m["offset"]))

    def text(self) -> str:
        return f"{self.start}|{self.length}@{1 if self.little_endian else 0}{'-' if self.signed else '+'} ({self.scale:g},{self.offset:g})"


_LAYOUT_RE = re.compile(r"(?P<start>\d+)\|(?P<length>\d+)@(?P<order>[01])(?P<sign>[+-]) \((?P<scale>[^,]+),(?P<offset>[^)]+)\)")


@dataclass(frozen=True)
class FrameSpec:
    """What the contract requires of one frame.

    ``frame_id`` (11-bit unless ``extended``) and ``dlc`` are the frame's identity on the bus.
    ``signals`` maps signal name -> SI unit as written in the DBC (``""`` for enums,
    flags and counters); ``layouts`` maps signal name -> its bit position and scaling, which a
    DBC must match exactly (a wrong factor decodes plausible but wrong values). ``choices`` maps
    signal name -> {label: value} that must be present in the DBC value table. ``e2e`` frames
    must carry :data:`COUNTER` (4 bit) and :data:`CRC` (8 bit, one whole byte), with the E2E data ID
    (DBC attribute ``E2EDataID``) equal to the frame ID: a data ID borrowed from another frame lets
    that frame's payloads pass this one's CRC (a review: BENCH_ACTUATOR bytes on 0x110 decoded as
    speeds). ``cycles`` is the longest ``GenMsgCycleTime`` the frame may have, in CTRL_CMD cycles
    (the controller's sample time; a whole multiple of it): every RX timeout is ``timeout_factor``
    such cycles, so a DBC edit of one cycle time widened a timeout silently (BENCH_STATUS at 10 s: a bench in its safe state went unnoticed
    for 1.25 s, a silent BENCH_STATUS tripped nothing).
    """

    sender: str
    signals: Mapping[str, str]
    choices: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    e2e: bool = True
    cyclic: bool = True
    frame_id: int | None = None
    extended: bool = False
    dlc: int | None = None
    layouts: Mapping[str, SignalLayout] = field(default_factory=dict)
    cycles: int | None = None


def _spec(
    sender: str,
    frame_id: int,
    dlc: int,
    signals: dict[str, tuple[str, str]],
    e2e_at: tuple[int, int],
    choices: dict[str, Mapping[str, int]] | None = None,
    cycles: int = 1,
) -> FrameSpec:
    """``signals``: name -> (DBC layout, unit); ``e2e_at``: start bits of Counter and Crc; ``cycles``: the
    frame's cycle time in CTRL_CMD cycles."""
    layouts = {name: SignalLayout.parse(layout) for name, (layout, _) in signals.items()}
    layouts[COUNTER] = SignalLayout(e2e_at[0], 4, True, False, 1.0, 0.0)
    layouts[CRC] = SignalLayout(e2e_at[1], 8, True, False, 1.0, 0.0)
    return FrameSpec(
        sender=sender,
        signals=MappingProxyType({**{n: unit for n, (_, unit) in signals.items()}, COUNTER: "", CRC: ""}),
        choices=MappingProxyType(choices or {}),
        frame_id=frame_id,
        dlc=dlc,
        layouts=MappingProxyType(layouts),
        cycles=cycles,
    )


#: DBC attribute (BO_) with a frame's E2E data ID, the first two bytes of its CRC8 (the frame ID when absent).
DATA_ID_ATTRIBUTE = "E2EDataID"

#: frame name -> requirement, as in ``dbc/brdct_bench.dbc`` (IDs 11-bit). Read-only.
REQUIRED: Mapping[str, FrameSpec] = MappingProxyType(
    {
        "CTRL_CMD": _spec(CTRL, 0x100, 8, {
            "PmsmTorqueCmd": ("0|16@1- (0.01,0)", "N*m"),
            "Act1ForceCmd": ("16|14@1+ (0.25,-1000)", "N"),
            "Act2ForceCmd": ("30|14@1+ (0.25,-1000)", "N"),
            "CtrlMode": ("44|4@1+ (1,0)", ""),
        }, (52, 56), {"CtrlMode": _choices(CtrlMode)}),
        "BENCH_SPEED": _spec(BENCH, 0x110, 8, {
            "PsSpeed": ("0|16@1+ (0.01,0)", "rad/s"),
            "Clutch2Speed": ("16|16@1+ (0.01,0)", "rad/s"),
            "WheelSpeed": ("32|20@1- (0.001,0)", "rad/s"),
        }, (52, 56)),
        "BENCH_ACTUATOR": _spec(BENCH, 0x111, 8, {
            "Act1Angle": ("0|13@1+ (2e-05,-0.01)", "rad"),  # raw 0 = -0.01 rad: a zero error below the end stop
            "Act2Angle": ("13|13@1+ (2e-05,-0.01)", "rad"),
            "Act1Force": ("26|13@1- (0.5,0)", "N"),
            "Act2Force": ("39|13@1- (0.5,0)", "N"),
        }, (52, 56)),
        "BENCH_TORQUE": _spec(BENCH, 0x112, 6, {
            "PsTorque": ("0|16@1- (0.01,0)", "N*m"),
            "DriveTorque": ("16|16@1- (0.05,0)", "N*m"),
        }, (36, 40)),
        "BENCH_STATUS": _spec(BENCH, 0x180, 8, {
            "Clutch1Speed": ("0|16@1+ (0.01,0)", "rad/s"),
            "BenchState": ("16|4@1+ (1,0)", ""),
            "CtrlHeartbeatLost": ("20|1@1+ (1,0)", ""),
            "Clutch1Temp": ("24|12@1+ (0.1,233.15)", "K"),
            "Clutch2Temp": ("36|12@1+ (0.1,233.15)", "K"),
        }, (52, 56), {"BenchState": _choices(BenchState)}, cycles=10),
        "CTRL_STATUS": _spec(CTRL, 0x190, 8, {
            "ShiftPhase": ("0|4@1+ (1,0)", ""),
            "Armed": ("4|1@1+ (1,0)", ""),
            "FaultBits": ("8|16@1+ (1,0)", ""),
            "CycleCounter": ("24|16@1+ (1,0)", ""),
        }, (52, 56), {"ShiftPhase": _choices(ShiftPhase)}, cycles=10),
        "SUPERVISOR_REQ": _spec(SUPERVISOR, 0x080, 3, {
            "ShiftRequest": ("0|4@1+ (1,0)", ""),
            "ModeRequest": ("4|2@1+ (1,0)", ""),
            "ResetRequest": ("6|1@1+ (1,0)", ""),
        }, (12, 16), {"ShiftRequest": _choices(ShiftRequest), "ModeRequest": _choices(ModeRequest)}, cycles=100),
    }
)  # fmt: skip

#: The 1 ms sensor set of one cycle (lockstep: all carry Counter = k mod 16).
SENSOR_SET: tuple[str, ...] = ("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE")


def _check_frame(message: Message, spec: FrameSpec) -> list[str]:
    problems: list[str] = []
    name = message.name
    if spec.sender not in (message.senders or []):
        problems.append(f"frame {name} is sent by {message.senders or 'no node'}, the contract expects {spec.sender}")
    signals = {s.name: s for s in message.signals}
    problems.extend(_check_identity(message, spec))
    for sig_name, unit in spec.signals.items():
        sig = signals.get(sig_name)
        if sig is None:
            problems.append(f"frame {name} lacks signal {sig_name}")
            continue
        if (sig.unit or "") != unit:
            problems.append(f"frame {name} signal {sig_name} has unit {sig.unit or '(none)'!r}, the contract expects {unit or '(none)'!r}")
        layout = spec.layouts.get(sig_name)
        if layout is not None:
            problems.extend(_check_layout(name, sig, layout))
    for sig_name, labels in spec.choices.items():
        sig = signals.get(sig_name)
        if sig is None:
            continue
        table = {str(v): int(k) for k, v in (sig.choices or {}).items()}
        for label, value in labels.items():
            if table.get(label) != value:
                problems.append(f"frame {name} signal {sig_name} must map {label!r} to {value} in its VAL_ table")
    if spec.e2e:
        problems.extend(_check_e2e_layout(message, signals.get(COUNTER), signals.get(CRC)))
        problems.extend(_check_data_id(message))
    if spec.cyclic and not message.cycle_time:
        problems.append(f"frame {name} has no GenMsgCycleTime")
    return problems


def _check_data_id(message: Message) -> list[str]:
    """The E2E data ID (``E2EDataID``, the frame ID when absent) is the frame's own ID."""
    attr = message.dbc.attributes.get(DATA_ID_ATTRIBUTE) if message.dbc is not None else None
    if attr is None or attr.value == message.frame_id:
        return []
    return [f"frame {message.name} has {DATA_ID_ATTRIBUTE} {attr.value}, the contract expects its frame ID {message.frame_id}"]


def _check_cycles(by_name: Mapping[str, Message], require: Mapping[str, FrameSpec]) -> list[str]:
    """Each cyclic frame's GenMsgCycleTime is a whole multiple of CTRL_CMD's (the sample time), at most its
    ``cycles`` of them (a faster frame only tightens its RX timeout); the sensor set's exactly one (lockstep
    pairs a set with each command)."""
    base_msg = by_name.get("CTRL_CMD")
    base = base_msg.cycle_time if base_msg is not None else None
    if not base:
        return []  # reported as a missing frame or a missing GenMsgCycleTime
    problems = []
    for name, spec in require.items():
        message = by_name.get(name)
        if message is None or spec.cycles is None or not spec.cyclic or not message.cycle_time:
            continue
        most = 1 if name in SENSOR_SET else spec.cycles
        n, rest = divmod(message.cycle_time, base)
        if rest or not 1 <= n <= most:
            want = (f"{most} x CTRL_CMD's {base} ms = {most * base} ms" if most == 1
                    else f"a whole multiple of CTRL_CMD's {base} ms up to {most} x = {most * base} ms")
            problems.append(f"frame {name} has GenMsgCycleTime {message.cycle_time} ms, the contract expects {want}")
    return problems


def _check_identity(message: Message, spec: FrameSpec) -> list[str]:
    """Frame ID, 11/29-bit format and DLC as the contract fixes them."""
    problems: list[str] = []
    name = message.name

    def ident(frame_id: int, extended: bool) -> str:
        return f"0x{frame_id:08X} (29-bit)" if extended else f"0x{frame_id:03X} (11-bit)"

    if spec.frame_id is not None and (message.frame_id, bool(message.is_extended_frame)) != (spec.frame_id, spec.extended):
        problems.append(f"frame {name} has ID {ident(message.frame_id, bool(message.is_extended_frame))}, "
                        f"the contract expects {ident(spec.frame_id, spec.extended)}")
    if spec.dlc is not None and message.length != spec.dlc:
        problems.append(f"frame {name} has DLC {message.length}, the contract expects {spec.dlc}")
    return problems


def _check_layout(frame: str, sig: Signal, want: SignalLayout) -> list[str]:
    """Bit position, byte order, signedness, factor and offset of one signal, each named with both values."""
    got = SignalLayout(int(sig.start), int(sig.length), sig.byte_order == "little_endian", bool(sig.is_signed),
                       float(sig.scale), float(sig.offset))
    problems = []
    for what, a, b in (
        ("start bit", got.start, want.start), ("length", got.length, want.length),
        ("byte order", _order(got.little_endian), _order(want.little_endian)),
        ("signedness", _sign(got.signed), _sign(want.signed)),
        ("factor", got.scale, want.scale), ("offset", got.offset, want.offset),
    ):  # fmt: skip
        same = math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0) if isinstance(a, float) else a == b
        if not same:
            problems.append(f"frame {frame} signal {sig.name} has {what} {a:g}, the contract expects {b:g}" if isinstance(a, float)
                            else f"frame {frame} signal {sig.name} has {what} {a}, the contract expects {b}")
    return problems


def _order(little_endian: bool) -> str:
    return "little-endian (@1)" if little_endian else "big-endian (@0)"


def _sign(signed: bool) -> str:
    return "signed (-)" if signed else "unsigned (+)"


def _check_e2e_layout(message: Message, counter: Signal | None, crc: Signal | None) -> list[str]:
    problems: list[str] = []
    name = message.name
    if counter is not None and (counter.length != 4 or counter.is_signed or counter.scale != 1 or counter.offset != 0):
        problems.append(f"frame {name} signal {COUNTER} must be a raw unsigned 4-bit field")
    if crc is not None and (
        crc.length != 8 or crc.start % 8 != 0 or crc.is_signed or crc.scale != 1 or crc.offset != 0
    ):
        problems.append(f"frame {name} signal {CRC} must be a raw unsigned 8-bit field on a byte boundary")
    return problems


def check_database(db: Database, path: str | Path, require: Mapping[str, FrameSpec] = REQUIRED) -> None:
    """Raise :class:`DbcError` (one line, naming ``path``) when ``db`` breaks ``require``."""
    by_name = {m.name: m for m in db.messages}
    problems: list[str] = []
    for frame_name, spec in require.items():
        message = by_name.get(frame_name)
        if message is None:
            missing = ", ".join(spec.signals)
            problems.append(f"frame {frame_name} is missing (signals {missing})")
            continue
        problems.extend(_check_frame(message, spec))
    problems.extend(_check_cycles(by_name, require))
    if problems:
        raise DbcError(f"{path}: does not meet the bus contract: " + "; ".join(problems))
