"""Vectorised DBC decoding of a :class:`~brdct_hil.replay.reader.Chunk`, per frame ID.

For every frame of the DBC the layout is the one the online codec compiled from cantools'
``Signal`` (:meth:`BusCodec.compiled <brdct_hil.bus.codec.BusCodec.compiled>`: start bit,
length, byte order, sign, scale, offset as a bit shift and mask in the little-endian (Intel)
or big-endian (Motorola) integer view of the payload; the CRC byte and data-ID prefix). A chunk's rows of one ID are then
decoded at once with numpy: the payload as one ``uint64`` per frame, ``(x >> shift) &
mask``, sign extension, ``raw * scale + offset`` (the same float operations as cantools
and the codec, so the values are bit-identical), the E2E CRC through the 256-entry table
one byte column at a time, and the 4-bit counter.

Statuses are those of :class:`~brdct_hil.bus.codec.FrameStatus`, decided as online: rows
are grouped by frame key (ID *and* ID format, :func:`~brdct_hil.bus.codec.frame_key`: a
29-bit 0x00000110 is not the 11-bit BENCH_SPEED 0x110), and within a DBC frame's rows
:meth:`BusCodec.screen <brdct_hil.bus.codec.BusCodec.screen>` says per remote/CAN FD flag
combination which are no data frames of it (``remote_frame``, ``fd_mismatch``: counted,
never decoded); error frames are ``error_frame``. Frames longer than 8 bytes (CAN FD
layouts) fall back to the codec per frame. ``tests/test_replay.py`` proves the result
equal to ``cantools.Message.decode`` and ``BusCodec.decode`` for every frame of a random log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from brdct_hil.bus import contract
from brdct_hil.bus.codec import EXTENDED_KEY_BIT, BusCodec, FrameStatus, frame_key, id_text, key_text
from brdct_hil.bus.e2e import CRC8_TABLE, CRC8_XOROUT
from brdct_hil.replay.reader import FLAG_ERR, FLAG_EXT, FLAG_FD, FLAG_RTR, Chunk

__all__ = [
    "BAD_CRC",
    "BAD_DLC",
    "ERROR_FRAME",
    "FD_MISMATCH",
    "OK",
    "REMOTE_FRAME",
    "STATUS_NAMES",
    "UNKNOWN_ID",
    "DecodedChunk",
    "FrameBlock",
    "FrameLayout",
    "SignalLayout",
    "VectorDecoder",
    "chunk_keys",
]

OK, UNKNOWN_ID, BAD_DLC, BAD_CRC, ERROR_FRAME, REMOTE_FRAME, FD_MISMATCH = range(7)
#: status code -> reason name used in the summary (``rejected``): the FrameStatus values.
STATUS_NAMES = ("ok", "unknown_id", "bad_dlc", "bad_crc", "error_frame", "remote_frame", "fd_mismatch")
_CODE = {FrameStatus(name): code for code, name in enumerate(STATUS_NAMES)}

_TABLE = np.array(CRC8_TABLE, dtype=np.uint8)
_SPECIAL = np.uint64(1 << 40)  # key of error frames (never a DBC frame)


@dataclass(frozen=True)
class SignalLayout:
    name: str
    shift: int
    mask: int
    sign_bit: int
    scale: float
    offset: float
    big_endian: bool
    integer: bool  # raw value with scale 1, offset 0 (printed as an integer)
    decimals: int  # decimals that show every value exactly at the DBC resolution
    unit: str


@dataclass(frozen=True)
class FrameLayout:
    name: str
    frame_id: int
    extended: bool
    length: int
    data_id: int
    crc_index: int | None
    crc_prefix: int
    counter: SignalLayout | None
    signals: tuple[SignalLayout, ...]  # payload signals (Counter and Crc excluded), by start bit

    @property
    def key(self) -> int:
        return frame_key(self.frame_id, self.extended)

    @property
    def id_text(self) -> str:
        return id_text(self.frame_id, self.extended)


def chunk_keys(chunk: Chunk) -> np.ndarray:
    """:func:`~brdct_hil.bus.codec.frame_key` of every row (uint64)."""
    ext = (chunk.flags & FLAG_EXT) != 0
    return chunk.can_id.astype(np.uint64) | np.where(ext, np.uint64(EXTENDED_KEY_BIT), np.uint64(0))


def _decimals(scale: float, offset: float) -> int:
    for d in range(13):
        if round(scale, d) == scale and round(offset, d) == offset:
            return d
    return 12


def _signal_layout(f: Any, unit: str, is_float: bool) -> SignalLayout:
    """The decode view of one of the codec's compiled fields (plus how to print it)."""
    integer = float(f.scale) == 1.0 and float(f.offset) == 0.0 and not is_float
    return SignalLayout(f.name, f.shift, f.mask, f.sign_bit, f.scale, f.offset, f.big_endian, integer,
                        0 if integer else _decimals(f.scale, f.offset), unit)


def _layout(codec: BusCodec, name: str) -> FrameLayout:
    """The layout of frame ``name`` from the codec's one compile (:meth:`BusCodec.compiled`)."""
    frame = codec.compiled(name)
    message = frame.message
    sigs = tuple(
        _signal_layout(frame.fields[sig.name], sig.unit or "", sig.is_float)
        for sig in sorted(message.signals, key=lambda s: s.start)
        if sig.name in frame.fields
    )
    counter = None
    if frame.counter is not None:
        unit = message.get_signal_by_name(contract.COUNTER).unit or ""
        counter = _signal_layout(frame.counter, unit, False)
    return FrameLayout(name, frame.frame_id, frame.extended, frame.length, frame.data_id,
                       frame.crc_index, frame.crc_prefix, counter, sigs)


@dataclass
class FrameBlock:
    """The rows of one DBC frame in a chunk (``rows`` index the chunk, in log order)."""

    layout: FrameLayout
    rows: np.ndarray  # int64 indices into the chunk
    status: np.ndarray  # uint8 per row: OK, BAD_DLC, BAD_CRC, REMOTE_FRAME or FD_MISMATCH
    counter: np.ndarray  # int16, -1 where not OK
    values: dict[str, np.ndarray]  # signal -> float64 (NaN where not OK)

    @property
    def ok(self) -> np.ndarray:
        return self.status == OK


@dataclass
class DecodedChunk:
    chunk: Chunk
    status: np.ndarray  # uint8 per row of the chunk
    blocks: dict[str, FrameBlock]
    unknown: dict[str, int]  # ID text -> count (this chunk)
    unknown_rows: np.ndarray  # rows with an unknown ID


def _from_bytes_u64(d8: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(d8).view("<u8").reshape(-1)


class VectorDecoder:
    """Decode chunks with the layouts of every frame of ``codec``'s DBC."""

    def __init__(self, codec: BusCodec) -> None:
        self.codec = codec
        self.layouts: dict[str, FrameLayout] = {name: _layout(codec, name) for name in codec.names}
        self._by_key = {lay.key: lay for lay in self.layouts.values()}

    def layout(self, name: str) -> FrameLayout:
        return self.layouts[name]

    def decode(self, chunk: Chunk) -> DecodedChunk:
        n = len(chunk)
        status = np.full(n, UNKNOWN_ID, dtype=np.uint8)
        flags = chunk.flags
        key = chunk_keys(chunk)
        err = (flags & FLAG_ERR) != 0
        if err.any():
            key[err] = _SPECIAL
            status[err] = ERROR_FRAME
        order = np.argsort(key, kind="stable")
        sk = key[order]
        bounds = np.flatnonzero(sk[1:] != sk[:-1]) + 1
        starts = np.concatenate(([0], bounds)) if n else np.zeros(0, dtype=np.int64)
        ends = np.concatenate((bounds, [n])) if n else np.zeros(0, dtype=np.int64)
        blocks: dict[str, FrameBlock] = {}
        unknown: dict[str, int] = {}
        unknown_rows: list[np.ndarray] = []
        for s, e in zip(starts.tolist(), ends.tolist()):
            k = int(sk[s])
            if k == int(_SPECIAL):
                continue
            rows = order[s:e]
            lay = self._by_key.get(k)
            if lay is None:
                unknown[key_text(k)] = e - s
                unknown_rows.append(rows)
                continue
            block = self._decode_rows(lay, chunk, rows)
            status[rows] = block.status
            blocks[lay.name] = block
        urows = np.sort(np.concatenate(unknown_rows)) if unknown_rows else np.zeros(0, dtype=np.int64)
        return DecodedChunk(chunk, status, blocks, unknown, urows)

    def _decode_rows(self, lay: FrameLayout, chunk: Chunk, rows: np.ndarray) -> FrameBlock:
        m = rows.size
        length = chunk.length[rows]
        screened = self._screen(lay, chunk.flags[rows])
        not_data = screened != OK
        st = np.where(length == lay.length, OK, BAD_DLC).astype(np.uint8)
        if lay.length > 8 or chunk.data.shape[1] < 8:
            return self._decode_slow(lay, chunk, rows, st, screened)
        d = chunk.data[rows, :8]  # fancy index: a contiguous copy
        i = lay.crc_index
        if i is not None:
            state = np.full(m, lay.crc_prefix, dtype=np.uint8)
            for b in range(lay.length):
                if b != i:
                    state = _TABLE[state ^ d[:, b]]
            bad_crc = (state ^ np.uint8(CRC8_XOROUT)) != d[:, i]
            st[(st == OK) & bad_crc] = BAD_CRC
        st[not_data] = screened[not_data]
        le = _from_bytes_u64(d)
        be = None
        if any(s.big_endian for s in lay.signals) or (lay.counter is not None and lay.counter.big_endian):
            rev = np.zeros((m, 8), dtype=np.uint8)
            rev[:, 8 - lay.length :] = d[:, : lay.length]
            be = _from_bytes_u64(rev[:, ::-1])
        ok = st == OK
        all_ok = bool(ok.all())
        values: dict[str, np.ndarray] = {}
        for s in lay.signals:
            src = be if s.big_endian else le
            raw = (src >> np.uint64(s.shift)) & np.uint64(s.mask)
            if s.sign_bit:
                raw = raw.astype(np.int64)
                raw = np.where(raw & s.sign_bit, raw - (s.sign_bit << 1), raw)
            v = raw.astype(np.float64) * s.scale + s.offset
            if not all_ok:
                v[~ok] = math.nan
            values[s.name] = v
        c = lay.counter
        if c is not None:
            src = be if c.big_endian else le
            counter = ((src >> np.uint64(c.shift)) & np.uint64(c.mask)).astype(np.int16)
            if not all_ok:
                counter[~ok] = -1
        else:
            counter = np.full(m, -1, dtype=np.int16)
        return FrameBlock(lay, rows, st, counter, values)

    def _screen(self, lay: FrameLayout, flags: np.ndarray) -> np.ndarray:
        """Per row of ``lay``'s key: OK for a data frame of it, else the status :meth:`BusCodec.screen` gives."""
        kind = flags & (FLAG_RTR | FLAG_FD)
        out = np.full(kind.size, OK, dtype=np.uint8)
        for k in np.unique(kind).tolist():
            status = self.codec.screen(lay.frame_id, extended=lay.extended, remote=bool(k & FLAG_RTR), fd=bool(k & FLAG_FD))
            if status is not None:
                out[kind == k] = _CODE[status]
        return out

    def _decode_slow(self, lay: FrameLayout, chunk: Chunk, rows: np.ndarray, st: np.ndarray, screened: np.ndarray) -> FrameBlock:
        m = rows.size
        values = {s.name: np.full(m, math.nan) for s in lay.signals}
        counter = np.full(m, -1, dtype=np.int16)
        for j, r in enumerate(rows.tolist()):
            if screened[j] != OK:
                st[j] = screened[j]
                continue
            dec = self.codec.decode(lay.frame_id, chunk.payload(r), lay.extended)
            st[j] = _CODE[dec.status]
            if dec.status is FrameStatus.OK:
                for name, v in dec.signals.items():
                    values[name][j] = v
                if dec.counter is not None:
                    counter[j] = dec.counter
        return FrameBlock(lay, rows, st, counter, values)
