"""DBC codec: SI values <-> frame bytes, with the E2E counter and CRC filled and checked.

cantools parses the DBC and owns the scaling definitions. At load time each frame is
precompiled into a :class:`_FrameCodec`: per signal a bit shift, a mask, a sign bit and
cantools' own scale/offset (decode) and ``numeric_scaled_to_raw`` (encode). One frame
costs about 2 us either way, E2E included: decode about what cantools' ``Message.decode``
takes without the CRC check, encode about 4x faster than ``Message.encode``. The fast path
is proven bit-identical to ``cantools.Message.decode/encode`` over random payloads for
every frame in ``tests/test_codec.py``.

* ``encode`` never clips: a value outside the DBC ``[min|max]`` raises ``ValueError``
  naming frame, signal, value and range (the safety gate limits commands before this).
* ``decode`` never raises for bus data: it returns a :class:`DecodedFrame` with status
  ``UNKNOWN_ID``, ``BAD_DLC``, ``BAD_CRC`` or ``OK``. Counter plausibility and freshness
  are the receiver's job (:mod:`brdct_hil.bus.freshness`).
* A frame is identified by its ID *and* its ID format (:func:`frame_key`): the 11-bit frame
  0x100 and the 29-bit frame 0x00000100 are two frames, and only the one the DBC defines
  (``is_extended_frame``) is that message. :meth:`BusCodec.screen` is the one rule that says
  whether a received frame is a data frame of a DBC message at all: an error frame, an ID
  (with its format) not in the DBC, a remote frame, or a frame whose CAN FD flag differs from
  the DBC frame's (``is_fd``) is not, and is never decoded (status ``ERROR_FRAME``,
  ``UNKNOWN_ID``, ``REMOTE_FRAME``, ``FD_MISMATCH``). :meth:`BusCodec.decode_message` applies
  it to a received ``can.Message``; every receiver decodes through it.

The shipped DBC is ``dbc/brdct_bench.dbc``, the one source of truth; an installed wheel
carries it as package data (:mod:`brdct_hil.resources`).
"""

from __future__ import annotations

import enum
import operator
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import cantools
from cantools.database.can import Database, Message, Signal
from cantools.database.conversion import BaseConversion, LinearConversion

from brdct_hil.bus import contract
from brdct_hil.bus.e2e import COUNTER_MODULO, CRC8_INIT, CRC8_TABLE, CRC8_XOROUT
from brdct_hil import resources
from brdct_hil.errors import DbcError, exc_text, shown

__all__ = [
    "DEFAULT_DBC_NAME",
    "EXTENDED_KEY_BIT",
    "NOT_DATA_FRAME",
    "BusCodec",
    "DecodedFrame",
    "FrameStatus",
    "default_dbc_path",
    "frame_key",
    "id_text",
    "key_text",
    "load_database",
]

DEFAULT_DBC_NAME = resources.DEFAULT_DBC_NAME
#: Attribute holding the 16-bit E2E data ID; absent -> the frame ID's low 16 bits.
DATA_ID_ATTRIBUTE = contract.DATA_ID_ATTRIBUTE


class FrameStatus(enum.Enum):
    OK = "ok"
    UNKNOWN_ID = "unknown_id"  # ID and ID format not in the DBC
    BAD_DLC = "bad_dlc"
    BAD_CRC = "bad_crc"
    REMOTE_FRAME = "remote_frame"  # a DBC frame's ID, but a remote (RTR) frame: no data
    FD_MISMATCH = "fd_mismatch"  # a DBC frame's ID, but CAN FD where the DBC says classic (or back)
    ERROR_FRAME = "error_frame"  # a controller error frame (its ID field holds error classes)


#: Statuses of frames that are not data frames of any DBC message (never decoded, no name).
NOT_DATA_FRAME = frozenset(
    {FrameStatus.UNKNOWN_ID, FrameStatus.REMOTE_FRAME, FrameStatus.FD_MISMATCH, FrameStatus.ERROR_FRAME}
)

#: Added to a 29-bit ID in a frame's lookup key (above every 29-bit ID).
EXTENDED_KEY_BIT = 1 << 32


def frame_key(frame_id: int, extended: bool) -> int:
    """The lookup key of a frame: its ID, plus :data:`EXTENDED_KEY_BIT` for a 29-bit ID."""
    return frame_id | EXTENDED_KEY_BIT if extended else frame_id


def id_text(frame_id: int, extended: bool) -> str:
    """A frame ID as printed everywhere: 29-bit as 8 hex digits (``0x00000110``), 11-bit as 3 (``0x110``)."""
    return f"0x{frame_id:08X}" if extended else f"0x{frame_id:03X}"


def key_text(key: int) -> str:
    """:func:`id_text` of a :func:`frame_key`."""
    return id_text(key & ~EXTENDED_KEY_BIT, bool(key & EXTENDED_KEY_BIT))


class DecodedFrame(NamedTuple):
    """One received frame. ``signals`` (SI) and ``counter`` are filled only when status is OK.

    ``name`` is the DBC message this is a data frame of (None for the statuses in
    :data:`NOT_DATA_FRAME`); ``frame_id`` and ``extended`` are the frame's ID and ID format.
    """

    name: str | None
    frame_id: int
    status: FrameStatus
    signals: dict[str, float]
    counter: int | None
    extended: bool = False

    @property
    def key(self) -> int:
        return frame_key(self.frame_id, self.extended)


# -- DBC loading ---------------------------------------------------------------------------


def default_dbc_path() -> Path:
    """The shipped DBC ``dbc/brdct_bench.dbc`` (the checkout's, or the wheel's package data)."""
    return resources.default_dbc_path()


def load_database(path: str | Path) -> Database:
    """Load a DBC with cantools ``strict=True``; any problem -> one-line :class:`DbcError`."""
    path = Path(path)
    if not path.is_file():
        raise DbcError(f"{path}: {'a folder, not a DBC file' if path.is_dir() else 'DBC file not found'}")
    try:
        db = cantools.database.load_file(path, database_format="dbc", strict=True)
    except OSError as exc:
        raise DbcError(f"{path}: cannot read DBC: {exc.strerror or exc}") from None
    except Exception as exc:  # cantools raises a zoo of parse/validation errors
        raise DbcError(f"{path}: invalid DBC: {exc_text(exc)}") from None
    if not isinstance(db, Database):  # pragma: no cover - database_format="dbc" guarantees it
        raise DbcError(f"{path}: not a CAN database")
    for message in db.messages:
        _check_times_ms(message, path)
    return db


#: frame timing attributes [ms] and their sane range (0 = none; up to one hour)
_TIME_ATTRIBUTES_MS = ("GenMsgCycleTime", "GenMsgDelayTime")
_TIME_RANGE_MS = (0, 3_600_000)


def _check_times_ms(message: Message, path: Path) -> None:
    """The frame's cycle and delay time attributes are numbers of milliseconds in range
    (an attribute declared as text, or 10e999, would fail later in the arithmetic)."""
    attrs = message.dbc.attributes if message.dbc is not None else {}
    lo, hi = _TIME_RANGE_MS
    for name in _TIME_ATTRIBUTES_MS:
        attr = attrs.get(name)
        value = message.cycle_time if name == "GenMsgCycleTime" else (attr.value if attr is not None else None)
        if value is None:
            continue
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and lo <= value <= hi
        if not ok:
            raise DbcError(f"{path}: frame {message.name}: {name} {shown(value)} must be a number of ms within [{lo}, {hi}]")


# -- precompiled per-frame codec -----------------------------------------------------------


class _Field(NamedTuple):
    name: str
    shift: int  # LSB position in the frame integer (little- or big-endian view)
    mask: int
    sign_bit: int  # 0 for unsigned
    scale: float
    offset: float
    minimum: float  # physical range accepted by encode
    maximum: float
    raw_min: int
    raw_max: int
    conversion: BaseConversion
    big_endian: bool  # ``shift`` counts in the big-endian (Motorola) view of the payload


def _field(message: Message, sig: Signal, path: Path) -> _Field:
    where = f"{path}: frame {message.name} signal {sig.name}"
    if sig.is_float:
        raise DbcError(f"{where}: float signals are not supported by the codec")
    if sig.byte_order == "little_endian":
        shift = sig.start
    else:  # Motorola: DBC start bit is the MSB in sawtooth numbering; use the big-endian view
        msb = (message.length - 1 - sig.start // 8) * 8 + sig.start % 8
        shift = msb - sig.length + 1
    length = sig.length
    if sig.is_signed:
        raw_min, raw_max, sign_bit = -(1 << (length - 1)), (1 << (length - 1)) - 1, 1 << (length - 1)
    else:
        raw_min, raw_max, sign_bit = 0, (1 << length) - 1, 0
    conv = sig.conversion
    scale, offset = conv.scale, conv.offset
    lo_phys, hi_phys = sorted((raw_min * scale + offset, raw_max * scale + offset))
    minimum = lo_phys if sig.minimum is None else sig.minimum
    maximum = hi_phys if sig.maximum is None else sig.maximum
    half = abs(scale) / 2
    if minimum < lo_phys - half or maximum > hi_phys + half:
        raise DbcError(
            f"{where}: range [{minimum}|{maximum}] does not fit {length} bits "
            f"(representable {lo_phys:g}..{hi_phys:g})"
        )
    return _Field(
        sig.name, shift, (1 << length) - 1, sign_bit, scale, offset,
        minimum, maximum, raw_min, raw_max, conv, sig.byte_order == "big_endian",
    )


class _FrameCodec:
    """Encode/decode of one frame, precompiled from its cantools ``Message``.

    The hot loops run over plain tuples (unpacking is cheaper than attribute access):
    decode ``(name, shift, mask, sign_bit, scale, offset)``, encode
    ``(name, shift, mask, minimum, maximum, raw_min, raw_max, scale, offset, to_raw)``
    with ``to_raw`` None when the conversion is cantools' ``LinearConversion``, whose
    ``round((value - offset) / scale)`` is inlined.
    """

    __slots__ = (
        "name", "frame_id", "extended", "fd", "length", "data_id", "crc_prefix", "crc_index", "fields",
        "dec_le", "dec_be", "enc_le", "enc_be", "payload_names", "counter", "counter_be", "message",
    )

    def __init__(self, message: Message, path: Path) -> None:
        if message.is_multiplexed() or message.is_container:
            raise DbcError(f"{path}: frame {message.name}: multiplexed/container frames are not supported")
        self.message = message
        self.name = message.name
        self.frame_id = message.frame_id
        self.extended = bool(message.is_extended_frame)
        self.fd = bool(message.is_fd)
        self.length = message.length
        attr = message.dbc.attributes.get(DATA_ID_ATTRIBUTE) if message.dbc is not None else None
        self.data_id = int(attr.value) if attr is not None else message.frame_id & 0xFFFF
        if not 0 <= self.data_id <= 0xFFFF:
            raise DbcError(f"{path}: frame {message.name}: {DATA_ID_ATTRIBUTE} {self.data_id} outside 0..65535")
        state = CRC8_TABLE[CRC8_INIT ^ (self.data_id & 0xFF)]
        self.crc_prefix = CRC8_TABLE[state ^ (self.data_id >> 8)]

        fields = {s.name: _field(message, s, path) for s in message.signals}
        crc = fields.pop(contract.CRC, None)
        counter = fields.pop(contract.COUNTER, None)
        self.crc_index: int | None = None
        if crc is not None:
            if crc.mask != 0xFF or crc.shift % 8 or crc.sign_bit or crc.scale != 1 or crc.offset != 0:
                raise DbcError(f"{path}: frame {message.name} signal {contract.CRC}: must be a raw unsigned 8-bit field on a byte boundary")
            self.crc_index = self.length - 1 - crc.shift // 8 if crc.big_endian else crc.shift // 8
        self.counter: _Field | None = None
        self.counter_be = False
        if counter is not None:
            if counter.mask != COUNTER_MODULO - 1 or counter.sign_bit or counter.scale != 1 or counter.offset != 0:
                raise DbcError(f"{path}: frame {message.name} signal {contract.COUNTER}: must be a raw unsigned 4-bit field")
            self.counter, self.counter_be = counter, counter.big_endian
        self.fields = fields
        le = [f for f in fields.values() if not f.big_endian]
        be = [f for f in fields.values() if f.big_endian]
        self.dec_le = tuple(_dec(f) for f in le)
        self.dec_be = tuple(_dec(f) for f in be)
        self.enc_le = tuple(_enc(f) for f in le)
        self.enc_be = tuple(_enc(f) for f in be)
        self.payload_names = frozenset(fields)

    def _crc(self, data: bytes | bytearray | memoryview, i: int) -> int:
        """E2E CRC8 over the data ID prefix and every payload byte except the CRC byte ``i``."""
        table = CRC8_TABLE
        state = self.crc_prefix
        for byte in data[:i]:
            state = table[state ^ byte]
        for byte in data[i + 1:]:
            state = table[state ^ byte]
        return state ^ CRC8_XOROUT

    def _crc_ok(self, data: bytes | bytearray | memoryview, i: int) -> bool:
        return self._crc(data, i) == data[i]

    # -- decode --------------------------------------------------------------------------

    def decode(self, data: bytes | bytearray | memoryview) -> DecodedFrame:
        if len(data) != self.length:
            return DecodedFrame(self.name, self.frame_id, FrameStatus.BAD_DLC, {}, None, self.extended)
        i = self.crc_index
        if i is not None and not self._crc_ok(data, i):
            return DecodedFrame(self.name, self.frame_id, FrameStatus.BAD_CRC, {}, None, self.extended)
        out: dict[str, float] = {}
        le = int.from_bytes(data, "little")
        for name, shift, mask, sign_bit, scale, offset in self.dec_le:
            raw = (le >> shift) & mask
            if raw & sign_bit:
                raw -= sign_bit << 1
            out[name] = raw * scale + offset
        be = 0
        if self.dec_be or self.counter_be:
            be = int.from_bytes(data, "big")
            for name, shift, mask, sign_bit, scale, offset in self.dec_be:
                raw = (be >> shift) & mask
                if raw & sign_bit:
                    raw -= sign_bit << 1
                out[name] = raw * scale + offset
        c = self.counter
        counter = None if c is None else ((be if self.counter_be else le) >> c.shift) & c.mask
        return DecodedFrame(self.name, self.frame_id, FrameStatus.OK, out, counter, self.extended)

    # -- encode --------------------------------------------------------------------------

    def encode(self, signals: Mapping[str, float], counter: int) -> bytes:
        if len(signals) != len(self.payload_names) or not self.payload_names.issuperset(signals):
            self._bad_keys(signals)
        le = self._pack(self.enc_le, signals)
        c = self.counter
        if c is not None:
            if type(counter) is not int:
                counter = self._integer_counter(counter)
            if not 0 <= counter < COUNTER_MODULO:
                raise ValueError(f"frame {self.name}: counter {counter!r} outside 0..{COUNTER_MODULO - 1}")
            if not self.counter_be:
                le |= counter << c.shift
        if self.enc_be or self.counter_be:
            be = self._pack(self.enc_be, signals)
            if c is not None and self.counter_be:
                be |= counter << c.shift
            le |= int.from_bytes(be.to_bytes(self.length, "big"), "little")
        data = le.to_bytes(self.length, "little")
        i = self.crc_index
        if i is None:
            return data
        return data[:i] + bytes((self._crc(data, i),)) + data[i + 1:]

    def _pack(self, fields: tuple[tuple, ...], signals: Mapping[str, float]) -> int:  # type: ignore[type-arg]
        acc = 0
        for name, shift, mask, minimum, maximum, raw_min, raw_max, scale, offset, to_raw in fields:
            value = signals[name]
            if not minimum <= value <= maximum:  # False for NaN too
                raise ValueError(
                    f"frame {self.name} signal {name}: value {value!r} outside range [{minimum:g}, {maximum:g}]"
                )
            raw = round((value - offset) / scale) if to_raw is None else int(to_raw(value))
            if not raw_min <= raw <= raw_max:
                raise ValueError(
                    f"frame {self.name} signal {name}: value {value!r} rounds to raw {raw}, "
                    f"outside {raw_min}..{raw_max}"
                )
            acc |= (raw & mask) << shift
        return acc

    def _integer_counter(self, counter: object) -> int:
        try:
            return operator.index(counter)  # type: ignore[arg-type]  # int, numpy ints
        except TypeError:
            raise ValueError(f"frame {self.name}: counter {counter!r} is not an integer 0..{COUNTER_MODULO - 1}") from None

    def _bad_keys(self, signals: Mapping[str, float]) -> None:
        missing = sorted(self.payload_names.difference(signals))
        extra = sorted(set(signals).difference(self.payload_names))
        parts = []
        if missing:
            parts.append("missing " + ", ".join(missing))
        if extra:
            parts.append("unknown " + ", ".join(extra))
        raise ValueError(f"frame {self.name}: signals {'; '.join(parts)}")


def _dec(f: _Field) -> tuple[str, int, int, int, float, float]:
    return (f.name, f.shift, f.mask, f.sign_bit, f.scale, f.offset)


def _enc(f: _Field) -> tuple:  # type: ignore[type-arg]
    inline = type(f.conversion) is LinearConversion and not f.conversion.is_float
    return (
        f.name, f.shift, f.mask, f.minimum, f.maximum, f.raw_min, f.raw_max,
        f.scale, f.offset, None if inline else f.conversion.numeric_scaled_to_raw,
    )


# -- public codec --------------------------------------------------------------------------


class BusCodec:
    """Encode/decode every frame of one DBC that meets the bus contract ``require`` (default :data:`contract.REQUIRED`)."""

    def __init__(
        self,
        dbc_path: str | Path,
        *,
        require: Mapping[str, contract.FrameSpec] | None = None,
    ) -> None:
        self.path = Path(dbc_path)
        self.database: Database = load_database(self.path)
        contract.check_database(self.database, self.path, contract.REQUIRED if require is None else require)
        self._by_name: dict[str, _FrameCodec] = {}
        self._by_key: dict[int, _FrameCodec] = {}
        for message in self.database.messages:
            frame = _FrameCodec(message, self.path)
            key = frame_key(frame.frame_id, frame.extended)
            if key in self._by_key:
                other = self._by_key[key].name
                raise DbcError(f"{self.path}: frames {other} and {frame.name} share ID {key_text(key)}")
            self._by_name[frame.name] = frame
            self._by_key[key] = frame

    @classmethod
    def default(cls) -> BusCodec:
        """The codec for the DBC shipped with brdct-hil."""
        return cls(default_dbc_path())

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, frames={len(self._by_name)})"

    # -- metadata ------------------------------------------------------------------------

    def _frame(self, name: str) -> _FrameCodec:
        try:
            return self._by_name[name]
        except KeyError:
            raise DbcError(f"{self.path}: no frame named {name!r}") from None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def compiled(self, name: str) -> _FrameCodec:
        """Frame ``name`` as compiled once from the DBC: per payload signal (``fields``) its shift,
        mask, sign bit, scale, offset and byte order; ``counter``; the CRC byte ``crc_index`` and
        the CRC register after the data ID ``crc_prefix``. Read-only; the vectorised replay
        decoder builds its layout from it."""
        return self._frame(name)

    def message(self, name: str) -> Message:
        """The cantools ``Message`` (comments, choices, receivers, ...)."""
        return self._frame(name).message

    def frame_id(self, name: str) -> int:
        return self._frame(name).frame_id

    def is_extended(self, name: str) -> bool:
        """True when the DBC gives frame ``name`` a 29-bit ID."""
        return self._frame(name).extended

    def is_fd(self, name: str) -> bool:
        """True when the DBC defines frame ``name`` as a CAN FD frame."""
        return self._frame(name).fd

    def key(self, name: str) -> int:
        """:func:`frame_key` of frame ``name``."""
        frame = self._frame(name)
        return frame_key(frame.frame_id, frame.extended)

    def name_of(self, frame_id: int, extended: bool = False) -> str | None:
        frame = self._by_key.get(frame_key(frame_id, extended))
        return None if frame is None else frame.name

    def length(self, name: str) -> int:
        return self._frame(name).length

    def data_id(self, name: str) -> int:
        return self._frame(name).data_id

    def signal_names(self, name: str) -> frozenset[str]:
        """Payload signals ``encode`` expects (Counter and Crc excluded)."""
        return self._frame(name).payload_names

    def cycle_time_s(self, name: str) -> float:
        cycle_ms = self._frame(name).message.cycle_time
        if not cycle_ms:
            raise DbcError(f"{self.path}: frame {name} has no GenMsgCycleTime")
        return cycle_ms / 1000.0

    def signal_range(self, name: str, signal: str) -> tuple[float, float]:
        """Physical ``(min, max)`` ``encode`` accepts for ``signal``."""
        frame = self._frame(name)
        f = frame.fields.get(signal)
        if f is not None:
            return f.minimum, f.maximum
        raise DbcError(f"{self.path}: frame {name} has no payload signal {signal!r}")

    # -- hot path ------------------------------------------------------------------------

    def encode(self, name: str, signals: Mapping[str, float], counter: int) -> bytes:
        """Frame bytes for ``signals`` (SI, every payload signal exactly once) and ``counter``.

        Raises ``ValueError`` for a missing/unknown signal, a value outside its DBC range
        (no clipping) or a counter outside 0..15.
        """
        return self._frame(name).encode(signals, counter)

    def screen(
        self, frame_id: int, *, extended: bool, remote: bool = False, fd: bool = False, error: bool = False
    ) -> FrameStatus | None:
        """None when this frame is a data frame of a DBC message (decode it), else why it is not.

        The one rule every receiver applies (the online nodes through :meth:`decode_message`,
        the replay per group of rows): an error frame is ``ERROR_FRAME``; an ID whose format
        (``extended``) the DBC does not define under that ID is ``UNKNOWN_ID``; a remote
        frame is ``REMOTE_FRAME``; a CAN FD flag that differs from the DBC frame's is
        ``FD_MISMATCH``.
        """
        found = self._classify(frame_id, extended, remote, fd, error)
        return found if type(found) is FrameStatus else None

    def _classify(self, frame_id: int, extended: bool, remote: bool, fd: bool, error: bool) -> _FrameCodec | FrameStatus:
        if error:
            return FrameStatus.ERROR_FRAME
        frame = self._by_key.get(frame_key(frame_id, extended))
        if frame is None:
            return FrameStatus.UNKNOWN_ID
        if remote:
            return FrameStatus.REMOTE_FRAME
        if fd != frame.fd:
            return FrameStatus.FD_MISMATCH
        return frame

    def decode_message(self, msg: Any) -> DecodedFrame:
        """Decode a received ``can.Message`` (:meth:`screen` first); never raises for bus content."""
        fid, ext = msg.arbitration_id, msg.is_extended_id
        found = self._classify(fid, ext, msg.is_remote_frame, msg.is_fd, msg.is_error_frame)
        if type(found) is FrameStatus:
            return DecodedFrame(None, fid, found, {}, None, bool(ext))
        return found.decode(msg.data)  # type: ignore[union-attr]

    def decode(self, frame_id: int, data: bytes | bytearray | memoryview, extended: bool = False) -> DecodedFrame:
        """Decode the payload of a data frame with ID ``frame_id`` (29-bit when ``extended``).

        For a received ``can.Message`` use :meth:`decode_message`, which also tells remote,
        CAN FD and error frames apart. Never raises for bus content.
        """
        frame = self._by_key.get(frame_key(frame_id, extended))
        if frame is None:
            return DecodedFrame(None, frame_id, FrameStatus.UNKNOWN_ID, {}, None, extended)
        return frame.decode(data)

