"""Bus errors: SocketCAN error frames, bus health, and a send wrapper that never crashes.

python-can's ``BusState`` says nothing on socketcan; the kernel reports controller state changes
as *error frames* instead (``Message.is_error_frame``, enabled by default in python-can's
socketcan interface). Their layout is ``linux/can/error.h``: the error class bits are in the CAN
ID (python-can gives them in ``arbitration_id``: the class bits all lie below 0x800), details in
``data[0..7]``:

* ``CAN_ERR_TX_TIMEOUT`` 0x001, ``CAN_ERR_LOSTARB`` 0x002 (``data[0]`` bit), ``CAN_ERR_CRTL``
  0x004 (``data[1]``: RX/TX overflow 0x01/0x02, RX/TX warning 0x04/0x08, RX/TX passive
  0x10/0x20, back to error active 0x40), ``CAN_ERR_PROT`` 0x008 (``data[2]`` type, ``data[3]``
  location), ``CAN_ERR_TRX`` 0x010 (``data[4]``), ``CAN_ERR_ACK`` 0x020, ``CAN_ERR_BUSOFF``
  0x040, ``CAN_ERR_BUSERROR`` 0x080, ``CAN_ERR_RESTARTED`` 0x100, ``CAN_ERR_CNT`` 0x200
  (``data[6]``/``data[7]`` TX/RX error counters).

:func:`decode_error_frame` turns one into an :class:`ErrorFrame`; :class:`BusHealth` folds them
into a :class:`BusCondition` (error active / warning / passive / bus-off) and fault bits:
bus-off is ``BUS_OFF``; error passive (with ``fault_on_error_passive``), a leaky level of error
frames at ``error_frame_limit``, or ``send_fail_limit`` consecutive failed sends are
``BUS_ERROR``. :class:`SafeSender` wraps ``bus.send``: ``can.CanError`` (python-can raises
``CanOperationError`` for ENOBUFS and "Transmit buffer full") and ``OSError`` are a comms fault
with at most ``send_retries`` immediate retries of the transient ones, counted, never raised.

A dead receive thread is not detected here: no frame reaches the RX stage, every message goes
stale and :class:`~brdct_hil.safety.rx_checks.RxChecks` faults within its bound.
"""

from __future__ import annotations

import enum
import errno
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from brdct_hil.bus.codec import id_text
from brdct_hil.bus.contract import FaultBit
from brdct_hil.safety.config import BusErrorParams

__all__ = [
    "CAN_ERR_ACK",
    "CAN_ERR_BUSERROR",
    "CAN_ERR_BUSOFF",
    "CAN_ERR_CNT",
    "CAN_ERR_CRTL",
    "CAN_ERR_LOSTARB",
    "CAN_ERR_PROT",
    "CAN_ERR_RESTARTED",
    "CAN_ERR_TRX",
    "CAN_ERR_TX_TIMEOUT",
    "BusCondition",
    "BusHealth",
    "ErrorFrame",
    "SafeSender",
    "SendResult",
    "decode_error_frame",
    "error_frame_of",
]

CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
_CLASS_MASK = 0x3FF

CRTL_RX_OVERFLOW = 0x01
CRTL_TX_OVERFLOW = 0x02
CRTL_RX_WARNING = 0x04
CRTL_TX_WARNING = 0x08
CRTL_RX_PASSIVE = 0x10
CRTL_TX_PASSIVE = 0x20
CRTL_ACTIVE = 0x40

#: errno values of a send that may succeed when retried at once (TX queue full).
TRANSIENT_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR})


class BusCondition(enum.IntEnum):
    """CAN controller fault confinement state (ISO 11898-1), as the error frames report it."""

    ERROR_ACTIVE = 0
    ERROR_WARNING = 1
    ERROR_PASSIVE = 2
    BUS_OFF = 3


@dataclass(frozen=True, slots=True)
class ErrorFrame:
    """One decoded SocketCAN error frame."""

    classes: int  # CAN_ERR_* bits
    controller: int = 0  # data[1] (CAN_ERR_CRTL details)
    protocol_type: int = 0  # data[2]
    protocol_location: int = 0  # data[3]
    transceiver: int = 0  # data[4]
    lost_arbitration_bit: int = 0  # data[0]
    tx_error_count: int | None = None  # data[6] with CAN_ERR_CNT
    rx_error_count: int | None = None  # data[7] with CAN_ERR_CNT

    @property
    def bus_off(self) -> bool:
        return bool(self.classes & CAN_ERR_BUSOFF)

    @property
    def restarted(self) -> bool:
        return bool(self.classes & CAN_ERR_RESTARTED)

    @property
    def error_passive(self) -> bool:
        return bool(self.classes & CAN_ERR_CRTL and self.controller & (CRTL_RX_PASSIVE | CRTL_TX_PASSIVE))

    @property
    def error_warning(self) -> bool:
        return bool(self.classes & CAN_ERR_CRTL and self.controller & (CRTL_RX_WARNING | CRTL_TX_WARNING))

    @property
    def back_to_active(self) -> bool:
        return bool(self.classes & CAN_ERR_CRTL and self.controller & CRTL_ACTIVE)

    @property
    def overflow(self) -> bool:
        return bool(self.classes & CAN_ERR_CRTL and self.controller & (CRTL_RX_OVERFLOW | CRTL_TX_OVERFLOW))

    @property
    def no_ack(self) -> bool:
        return bool(self.classes & CAN_ERR_ACK)

    @property
    def tx_timeout(self) -> bool:
        return bool(self.classes & CAN_ERR_TX_TIMEOUT)

    @property
    def lost_arbitration(self) -> bool:
        return bool(self.classes & CAN_ERR_LOSTARB)

    @property
    def protocol_error(self) -> bool:
        return bool(self.classes & (CAN_ERR_PROT | CAN_ERR_BUSERROR))

    def condition(self) -> BusCondition | None:
        """The controller state this frame reports, None when it reports no state change.

        With error counters (``CAN_ERR_CNT``) the ISO 11898-1 levels decide (>= 256 TX: bus-off,
        >= 128: passive, >= 96: warning).
        """
        if self.bus_off:
            return BusCondition.BUS_OFF
        if self.error_passive:
            return BusCondition.ERROR_PASSIVE
        if self.error_warning:
            return BusCondition.ERROR_WARNING
        if self.back_to_active or self.restarted:
            return BusCondition.ERROR_ACTIVE
        if self.tx_error_count is not None and self.rx_error_count is not None:
            worst = max(self.tx_error_count, self.rx_error_count)
            if worst >= 128:
                return BusCondition.ERROR_PASSIVE
            if worst >= 96:
                return BusCondition.ERROR_WARNING
        return None

    def describe(self) -> str:
        parts = []
        for flag, name in (
            (CAN_ERR_TX_TIMEOUT, "tx_timeout"), (CAN_ERR_LOSTARB, "lost_arbitration"), (CAN_ERR_CRTL, "controller"),
            (CAN_ERR_PROT, "protocol"), (CAN_ERR_TRX, "transceiver"), (CAN_ERR_ACK, "no_ack"), (CAN_ERR_BUSOFF, "bus_off"),
            (CAN_ERR_BUSERROR, "bus_error"), (CAN_ERR_RESTARTED, "restarted"),
        ):  # fmt: skip
            if self.classes & flag:
                parts.append(name)
        if self.classes & CAN_ERR_CRTL:
            for flag, name in (
                (CRTL_RX_OVERFLOW, "rx_overflow"), (CRTL_TX_OVERFLOW, "tx_overflow"), (CRTL_RX_WARNING, "rx_warning"),
                (CRTL_TX_WARNING, "tx_warning"), (CRTL_RX_PASSIVE, "rx_passive"), (CRTL_TX_PASSIVE, "tx_passive"),
                (CRTL_ACTIVE, "active"),
            ):  # fmt: skip
                if self.controller & flag:
                    parts.append(name)
        return ",".join(parts) or "unspecified"


def decode_error_frame(can_id: int, data: bytes | bytearray | memoryview) -> ErrorFrame:
    """Decode an error frame's class bits (``can_id``) and details (``data``); never raises.

    Missing data bytes read as 0 (the kernel always sends 8; a logged or truncated frame may not).
    """
    d = bytes(data[:8]).ljust(8, b"\0")
    classes = int(can_id) & _CLASS_MASK
    cnt = bool(classes & CAN_ERR_CNT)
    return ErrorFrame(
        classes=classes,
        controller=d[1],
        protocol_type=d[2],
        protocol_location=d[3],
        transceiver=d[4],
        lost_arbitration_bit=d[0],
        tx_error_count=d[6] if cnt else None,
        rx_error_count=d[7] if cnt else None,
    )


def error_frame_of(msg: can.Message) -> ErrorFrame | None:
    """The decoded error frame of ``msg``, None for a data/remote frame."""
    if not msg.is_error_frame:
        return None
    return decode_error_frame(msg.arbitration_id, msg.data)


class BusHealth:
    """Bus condition and comms fault bits from error frames and send results (time passed in)."""

    def __init__(self, params: BusErrorParams) -> None:
        self.params = params
        self.condition = BusCondition.ERROR_ACTIVE
        self.error_frames = 0
        self.bus_off_events = 0
        self.restarts = 0
        self.send_ok = 0
        self.send_failed = 0
        self.consecutive_send_failures = 0
        self.last_error: str | None = None
        self._level = 0.0
        self._t: float | None = None
        self._events = 0

    def _leak(self, t_s: float) -> None:
        if self._t is not None and t_s > self._t:
            self._level = max(0.0, self._level - self.params.error_frame_leak_per_s * (t_s - self._t))
        self._t = t_s

    def error_frame(self, frame: ErrorFrame, t_s: float) -> BusCondition:
        """Account one error frame at ``t_s``; returns the resulting condition."""
        self._leak(t_s)
        self.error_frames += 1
        self._level += 1.0
        self._events |= FaultBit.BUS_ERROR
        self.last_error = frame.describe()
        if frame.bus_off:
            self.bus_off_events += 1
        if frame.restarted:
            self.restarts += 1
        new = frame.condition()
        if new is not None:
            self.condition = new
        return self.condition

    def send_result(self, ok: bool, error: str | None = None) -> None:
        if ok:
            self.send_ok += 1
            self.consecutive_send_failures = 0
        else:
            self.send_failed += 1
            self.consecutive_send_failures += 1
            self.last_error = error
            self._events |= FaultBit.BUS_ERROR

    def bits(self, t_s: float) -> tuple[int, int]:
        """``(fault_bits, warn_bits)`` at ``t_s``; warn bits are the events since the last call."""
        self._leak(t_s)
        p = self.params
        fault = 0
        if self.condition is BusCondition.BUS_OFF:
            fault |= FaultBit.BUS_OFF
        if self.condition is BusCondition.ERROR_PASSIVE and p.fault_on_error_passive:
            fault |= FaultBit.BUS_ERROR
        if self._level >= p.error_frame_limit:
            fault |= FaultBit.BUS_ERROR
        if self.consecutive_send_failures >= p.send_fail_limit:
            fault |= FaultBit.BUS_ERROR
        warn = self._events & ~fault
        self._events = 0
        return int(fault), int(warn)

    def stats(self) -> dict[str, Any]:
        return {
            "condition": self.condition.name.lower(),
            "error_frames": self.error_frames,
            "bus_off_events": self.bus_off_events,
            "restarts": self.restarts,
            "send_ok": self.send_ok,
            "send_failed": self.send_failed,
            "last_error": self.last_error,
        }


@dataclass(frozen=True, slots=True)
class SendResult:
    ok: bool
    attempts: int
    error: str | None = None
    refused: bool = False  # not on the TX allow-list: never handed to the bus


def _transient(exc: BaseException) -> bool:
    code = getattr(exc, "error_code", None) if isinstance(exc, can.CanError) else getattr(exc, "errno", None)
    if code is None and isinstance(exc, can.CanError) and isinstance(exc.__cause__, OSError):
        code = exc.__cause__.errno
    if code in TRANSIENT_ERRNOS:
        return True
    return code is None and isinstance(exc, can.CanOperationError) and "buffer full" in str(exc).lower()


class SafeSender:
    """``send`` wrapper: allow-list, bounded retries, failures counted, nothing raised.

    ``send`` is the bus's send (``bus.send``); ``allow`` the TX gate's allow-list
    (:meth:`~brdct_hil.safety.tx_gate.TxGate.allow_id`); ``health`` gets every result.
    """

    def __init__(
        self,
        send: Callable[[can.Message], Any],
        params: BusErrorParams,
        *,
        allow: Callable[[int, bool], bool] | None = None,
        health: BusHealth | None = None,
    ) -> None:
        self._send = send
        self.retries = params.send_retries
        self.allow = allow
        self.health = health
        self.sent = 0
        self.failed = 0
        self.retried = 0
        self.refused = 0
        self.last_error: str | None = None

    def send(self, msg: can.Message) -> SendResult:
        if self.allow is not None and not self.allow(msg.arbitration_id, bool(msg.is_extended_id)):
            self.refused += 1
            self.last_error = f"ID {id_text(msg.arbitration_id, bool(msg.is_extended_id))} is not on the TX allow-list"
            return SendResult(False, 0, self.last_error, refused=True)
        attempts = 0
        while True:
            attempts += 1
            try:
                self._send(msg)
            except (can.CanError, OSError) as exc:
                error = f"{type(exc).__name__}: {exc}"
                if attempts <= self.retries and _transient(exc):
                    self.retried += 1
                    continue
                self.failed += 1
                self.last_error = error
                if self.health is not None:
                    self.health.send_result(False, error)
                return SendResult(False, attempts, error)
            self.sent += 1
            if self.health is not None:
                self.health.send_result(True)
            return SendResult(True, attempts)

    def stats(self) -> dict[str, Any]:
        return {"sent": self.sent, "failed": self.failed, "retried": self.retried, "refused": self.refused, "last_error": self.last_error}
