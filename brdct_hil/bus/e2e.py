"""End-to-end protection: CRC8 SAE J1850, 4-bit rolling counter, leaky bad-frame window.

The scheme follows AUTOSAR E2E profile 1 (CRC over data ID + payload, 4-bit counter),
with two deliberate differences, both written into the DBC comment as well:

* **CRC**: CRC8 SAE J1850 in its standard parameterisation (poly 0x1D, init 0xFF,
  xorout 0xFF, no reflection; check value over ASCII ``"123456789"`` is ``0x4B``),
  computed over the 16-bit data ID (low byte first, like P1 ``DATAID_BOTH``) followed by
  every payload byte except the CRC byte itself.
* **Counter**: 0..15, all 16 values valid (P1 uses 0..14 with 15 invalid). A full
  nibble makes the lockstep tag ``k mod 16`` and gives the receiver one more value to
  detect a jump with.

Receiver side, per message:

* :class:`CounterCheck` compares each counter with the previous accepted one and
  returns a :class:`CounterResult` (P1 semantics: delta 1 ``OK``, delta
  2..``max_delta_counter`` ``OK_SOME_LOST``, delta 0 ``REPEATED``, larger jump
  ``WRONG_SEQUENCE``, first frame ``INITIAL``).
* :class:`LeakyWindow` is the panda-style bad-frame bucket with hysteresis: +1 per bad
  frame (CRC, DLC, repeated, wrong sequence), -1 per good one, saturating at ``limit``.
  When it reaches ``limit`` the message is invalid and stays invalid until it has leaked
  all the way back to 0, so an intermittent fault cannot toggle validity every frame.

Everything here is pure and allocation-free per frame; time never enters.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable

__all__ = [
    "COUNTER_MODULO",
    "counter_delta",
    "counter_of",
    "CRC8_INIT",
    "CRC8_POLY",
    "CRC8_TABLE",
    "CRC8_XOROUT",
    "CounterCheck",
    "CounterResult",
    "LeakyWindow",
    "crc8_j1850",
    "e2e_crc",
    "e2e_crc_state",
    "next_counter",
]

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF

#: Rolling counter modulus: the counter runs 0..15 and wraps to 0.
COUNTER_MODULO = 16


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: 256-entry lookup table for poly 0x1D (MSB first).
CRC8_TABLE: tuple[int, ...] = _make_table(CRC8_POLY)


def e2e_crc_state(data: Iterable[int], state: int = CRC8_INIT) -> int:
    """Run the CRC register over ``data`` from ``state``; no final XOR.

    Split out so a codec can precompute the register after the data ID once per frame.
    """
    table = CRC8_TABLE
    for byte in data:
        state = table[state ^ byte]
    return state


def crc8_j1850(data: bytes | bytearray | memoryview | Iterable[int]) -> int:
    """CRC8 SAE J1850 of ``data`` (init 0xFF, xorout 0xFF). ``crc8_j1850(b"123456789") == 0x4B``."""
    return e2e_crc_state(data, CRC8_INIT) ^ CRC8_XOROUT


def e2e_crc(data_id: int, payload: bytes | bytearray | memoryview | Iterable[int]) -> int:
    """E2E CRC of one frame: data ID (low byte, high byte) then ``payload`` (CRC byte excluded)."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"E2E data ID {data_id} outside 0..65535")
    state = CRC8_TABLE[CRC8_TABLE[CRC8_INIT ^ (data_id & 0xFF)] ^ (data_id >> 8)]
    return e2e_crc_state(payload, state) ^ CRC8_XOROUT


def next_counter(counter: int) -> int:
    """The counter value that follows ``counter`` (15 wraps to 0)."""
    return (counter + 1) % COUNTER_MODULO


def counter_of(k: int) -> int:
    """The counter a frame of lockstep cycle ``k`` carries: ``k mod 16`` (the lockstep tag)."""
    return k % COUNTER_MODULO


def counter_delta(counter: int, previous: int) -> int:
    """Steps from ``previous`` to ``counter`` on the wrapping counter, 0..15 (0: the same value)."""
    return (counter - previous) % COUNTER_MODULO


class CounterResult(enum.Enum):
    """Outcome of one receiver-side counter check."""

    INITIAL = "initial"  # first frame (or first after a reset): no reference yet
    OK = "ok"  # delta 1
    OK_SOME_LOST = "ok_some_lost"  # 1 < delta <= max_delta_counter: frames lost, data fine
    REPEATED = "repeated"  # delta 0: same frame again (stuck sender or replay)
    WRONG_SEQUENCE = "wrong_sequence"  # delta > max_delta_counter

    @property
    def good(self) -> bool:
        """True when the frame's data may be used."""
        return self in _GOOD


_GOOD = frozenset({CounterResult.INITIAL, CounterResult.OK, CounterResult.OK_SOME_LOST})


class CounterCheck:
    """Receiver-side rolling-counter check for one message.

    ``max_delta_counter`` is the largest accepted jump (1 = no lost frame tolerated;
    must be 1..14 so that a repeat stays distinguishable from a jump).
    After ``WRONG_SEQUENCE`` the check resynchronises on the new counter (the frame
    itself is rejected, the next in-sequence frame is ``OK``); after ``REPEATED`` the
    reference stays where it was.
    """

    __slots__ = ("max_delta_counter", "last")

    def __init__(self, max_delta_counter: int = 1) -> None:
        if not 1 <= max_delta_counter < COUNTER_MODULO - 1:
            raise ValueError(f"max_delta_counter {max_delta_counter} outside 1..{COUNTER_MODULO - 2}")
        self.max_delta_counter = max_delta_counter
        self.last: int | None = None

    def reset(self) -> None:
        """Forget the reference; the next frame is ``INITIAL``."""
        self.last = None

    def check(self, counter: int) -> CounterResult:
        if not 0 <= counter < COUNTER_MODULO:
            raise ValueError(f"counter {counter} outside 0..{COUNTER_MODULO - 1}")
        last = self.last
        self.last = counter
        if last is None:
            return CounterResult.INITIAL
        delta = (counter - last) % COUNTER_MODULO
        if delta == 1:
            return CounterResult.OK
        if delta == 0:
            return CounterResult.REPEATED
        if delta <= self.max_delta_counter:
            return CounterResult.OK_SOME_LOST
        return CounterResult.WRONG_SEQUENCE


class LeakyWindow:
    """Bad-frame bucket with hysteresis (commaai panda style, plus a latch).

    ``bad()`` adds 1 (saturating at ``limit``), ``good()`` leaks 1 (not below 0).
    ``valid`` turns False when the level reaches ``limit`` and returns to True only
    when the level is back at 0. ``limit=1`` makes a single bad frame invalidate the
    message until one good frame arrives.
    """

    __slots__ = ("limit", "level", "valid")

    def __init__(self, limit: int = 5) -> None:
        if limit < 1:
            raise ValueError(f"leaky window limit {limit} must be >= 1")
        self.limit = limit
        self.level = 0
        self.valid = True

    def bad(self) -> bool:
        if self.level < self.limit:
            self.level += 1
        if self.level >= self.limit:
            self.valid = False
        return self.valid

    def good(self) -> bool:
        if self.level > 0:
            self.level -= 1
        if self.level == 0:
            self.valid = True
        return self.valid
