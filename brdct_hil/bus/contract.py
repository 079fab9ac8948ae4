"""The bus contract the controller and the bench rely on.

:data:`REQUIRED` lists, per frame, the sending node, the signals with their SI unit and
the value tables whose numbers code depends on. :func:`check_database` holds a loaded
DBC against it, so a DBC edited elsewhere fails at start-up with one line naming the
file, the frame and the signal, instead of as a ``KeyError`` at 1 kHz.

The enums below mirror the DBC ``VAL_`` tables; the check makes sure they agree.
"""

from __future__ import annotations

import enum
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
class FrameSpec:
    """What the contract requires of one frame.

    ``signals`` maps signal name -> SI unit as written in the DBC (``""`` for enums,
    flags and counters). ``choices`` maps signal name -> {label: value} that must be
    present in the DBC value table. ``e2e`` frames must carry :data:`COUNTER` (4 bit)
    and :data:`CRC` (8 bit, one whole byte).
    """

    sender: str
    signals: Mapping[str, str]
    choices: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    e2e: bool = True
    cyclic: bool = True


def _spec(sender: str, signals: dict[str, str], choices: dict[str, Mapping[str, int]] | None = None) -> FrameSpec:
    return FrameSpec(
        sender=sender,
        signals=MappingProxyType({**signals, COUNTER: "", CRC: ""}),
        choices=MappingProxyType(choices or {}),
    )


#: frame name -> requirement. Read-only.
REQUIRED: Mapping[str, FrameSpec] = MappingProxyType(
    {
        "CTRL_CMD": _spec(
            CTRL,
            {"PmsmTorqueCmd": "N*m", "Act1ForceCmd": "N", "Act2ForceCmd": "N", "CtrlMode": ""},
            {"CtrlMode": _choices(CtrlMode)},
        ),
        "BENCH_SPEED": _spec(BENCH, {"PsSpeed": "rad/s", "Clutch2Speed": "rad/s", "WheelSpeed": "rad/s"}),
        "BENCH_ACTUATOR": _spec(
            BENCH, {"Act1Angle": "rad", "Act2Angle": "rad", "Act1Force": "N", "Act2Force": "N"}
        ),
        "BENCH_TORQUE": _spec(BENCH, {"PsTorque": "N*m", "DriveTorque": "N*m"}),
        "BENCH_STATUS": _spec(
            BENCH,
            {
                "Clutch1Speed": "rad/s",
                "BenchState": "",
                "CtrlHeartbeatLost": "",
                "Clutch1Temp": "K",
                "Clutch2Temp": "K",
            },
            {"BenchState": _choices(BenchState)},
        ),
        "CTRL_STATUS": _spec(
            CTRL,
            {"ShiftPhase": "", "Armed": "", "FaultBits": "", "CycleCounter": ""},
            {"ShiftPhase": _choices(ShiftPhase)},
        ),
        "SUPERVISOR_REQ": _spec(
            SUPERVISOR,
            {"ShiftRequest": "", "ResetRequest": "", "ModeRequest": ""},
            {"ShiftRequest": _choices(ShiftRequest), "ModeRequest": _choices(ModeRequest)},
        ),
    }
)

#: The 1 ms sensor set of one cycle (lockstep: all carry Counter = k mod 16).
SENSOR_SET: tuple[str, ...] = ("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE")


def _check_frame(message: Message, spec: FrameSpec) -> list[str]:
    problems: list[str] = []
    name = message.name
    if spec.sender not in (message.senders or []):
        problems.append(f"frame {name} is sent by {message.senders or 'no node'}, the contract expects {spec.sender}")
    signals = {s.name: s for s in message.signals}
    for sig_name, unit in spec.signals.items():
        sig = signals.get(sig_name)
        if sig is None:
            problems.append(f"frame {name} lacks signal {sig_name}")
            continue
        if (sig.unit or "") != unit:
            problems.append(f"frame {name} signal {sig_name} has unit {sig.unit or '(none)'!r}, the contract expects {unit or '(none)'!r}")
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
    if spec.cyclic and not message.cycle_time:
        problems.append(f"frame {name} has no GenMsgCycleTime")
    return problems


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
    if problems:
        raise DbcError(f"{path}: does not meet the bus contract: " + "; ".join(problems))
