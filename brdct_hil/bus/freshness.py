"""Receive-side validity per message: E2E counter, leaky bad-frame window, timeouts.

Modelled on opendbc's ``CANParser``: the monitor keeps, per watched message, the last
good values, their timestamp, the counter check and the bad-frame window, and answers
"may I use this message now?". Time is always passed in (monotonic seconds, the same
clock for :meth:`RxMonitor.update` and the queries); nothing here reads a clock, so a
run log replays to the same verdicts.

Rules (one message):

* A frame is *good* when its DLC and CRC are right and its counter check is
  ``INITIAL``, ``OK`` or ``OK_SOME_LOST``. Only good frames update the stored values and
  the timestamp; bad frames (``BAD_DLC``, ``BAD_CRC``, ``REPEATED``, ``WRONG_SEQUENCE``)
  are counted and fill the leaky window (+1 bad, -1 good, see :class:`~.e2e.LeakyWindow`).
* ``valid(name, t)``: at least one good frame, ``t - t_last_good <= timeout_factor *
  cycle time``, and the leaky window valid (it latches invalid at ``bad_counter_limit``
  and recovers only when leaked back to 0).
* A frame arriving after the message timed out restarts the counter sequence
  (``INITIAL``): after a gap any counter is plausible.
* ``timeouts`` counts fresh -> stale transitions (detected at the next update or query),
  and once for a message that never arrived within its timeout after the first call.

Frames that are no data frame of a DBC message (:data:`~brdct_hil.bus.codec.NOT_DATA_FRAME`)
touch no message: an unknown ID (with its format) is counted per ID in ``unknown_ids``; a
remote, CAN FD-mismatched or error frame is counted per reason and ID in ``not_data_frames``.

Lockstep: all frames of a sensor set carry counter ``k mod 16``;
:meth:`RxMonitor.common_counter` returns that ``k mod 16`` once every frame of the set
has been accepted with it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from types import MappingProxyType

from brdct_hil.bus.codec import NOT_DATA_FRAME, BusCodec, DecodedFrame, FrameStatus, key_text
from brdct_hil.bus.e2e import CounterCheck, CounterResult, LeakyWindow, counter_delta
from brdct_hil.errors import DbcError

__all__ = ["MessageStats", "RxMonitor", "RxStats"]

_EMPTY: Mapping[str, float] = MappingProxyType({})


@dataclass(frozen=True)
class MessageStats:
    received: int = 0  # every frame with this ID, good or bad
    ok: int = 0  # accepted (values updated)
    bad_crc: int = 0
    bad_counter: int = 0  # repeated + wrong sequence
    bad_dlc: int = 0
    timeouts: int = 0  # fresh -> stale transitions
    lost: int = 0  # frames skipped inside an accepted counter jump (OK_SOME_LOST)


@dataclass(frozen=True)
class RxStats:
    messages: Mapping[str, MessageStats]
    unknown_ids: Mapping[int, int]  # frame key (:func:`~brdct_hil.bus.codec.frame_key`) -> frames
    not_data_frames: Mapping[str, Mapping[int, int]] = field(default_factory=dict)  # reason -> frame key -> frames

    def as_dict(self) -> dict[str, object]:
        """JSON-ready: ``{"messages": {name: {...}}, "unknown_ids": {"0x123": n, "0x00000123": n},
        "not_data_frames": {"remote_frame": {"0x110": n}}}``."""
        return {
            "messages": {name: asdict(s) for name, s in self.messages.items()},
            "unknown_ids": _by_id_text(self.unknown_ids),
            "not_data_frames": {reason: _by_id_text(ids) for reason, ids in sorted(self.not_data_frames.items())},
        }


def _by_id_text(counts: Mapping[int, int]) -> dict[str, int]:
    return {key_text(key): n for key, n in sorted(counts.items())}


class _RxState:
    __slots__ = (
        "timeout_s", "check", "window", "values", "counter", "last_t", "timed_out",
        "received", "ok", "bad_crc", "bad_counter", "bad_dlc", "timeouts", "lost",
    )

    def __init__(self, timeout_s: float, max_delta_counter: int, window_limit: int) -> None:
        self.timeout_s = timeout_s
        self.check = CounterCheck(max_delta_counter)
        self.window = LeakyWindow(window_limit)
        self.values: Mapping[str, float] = _EMPTY
        self.counter: int | None = None
        self.last_t: float | None = None
        self.timed_out = False
        self.received = self.ok = self.bad_crc = self.bad_counter = self.bad_dlc = 0
        self.timeouts = self.lost = 0


class RxMonitor:
    """Freshness and E2E state for the messages ``names`` of ``codec``.

    ``timeout_factor``: a message is stale when its last good frame is older than this
    many cycle times (DBC ``GenMsgCycleTime``). ``max_delta_counter``: largest counter
    jump still accepted (2 tolerates one lost frame). ``bad_counter_limit``: leaky-window
    level at which the message turns invalid.
    """

    def __init__(
        self,
        codec: BusCodec,
        names: Iterable[str],
        *,
        timeout_factor: float = 3.0,
        max_delta_counter: int = 2,
        bad_counter_limit: int = 5,
        t0_s: float | None = None,
    ) -> None:
        if not (timeout_factor > 0 and math.isfinite(timeout_factor)):
            raise ValueError(f"timeout_factor {timeout_factor} must be a positive number")
        self.codec = codec
        self.timeout_factor = timeout_factor
        self._states: dict[str, _RxState] = {}
        for name in names:
            if name not in codec.names:
                raise DbcError(f"{codec.path}: no frame named {name!r} to monitor")
            self._states[name] = _RxState(
                timeout_factor * codec.cycle_time_s(name), max_delta_counter, bad_counter_limit
            )
        self._unknown: dict[int, int] = {}
        self._not_data: dict[str, dict[int, int]] = {}
        self._t0 = t0_s

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._states)

    # -- feeding -------------------------------------------------------------------------

    def update(self, decoded: DecodedFrame, t_s: float) -> bool:
        """Account one received frame at time ``t_s``; True when its values were accepted."""
        if self._t0 is None:
            self._t0 = t_s
        if decoded.status in NOT_DATA_FRAME:
            key = decoded.key
            if decoded.status is FrameStatus.UNKNOWN_ID:
                self._unknown[key] = self._unknown.get(key, 0) + 1
            else:
                ids = self._not_data.setdefault(decoded.status.value, {})
                ids[key] = ids.get(key, 0) + 1
            return False
        st = self._states.get(decoded.name)  # type: ignore[arg-type]
        if st is None:  # a known frame we do not watch (e.g. our own TX echo)
            return False
        st.received += 1
        self._age_out(st, t_s)
        status = decoded.status
        if status is FrameStatus.BAD_DLC:
            st.bad_dlc += 1
            st.window.bad()
            return False
        if status is FrameStatus.BAD_CRC:
            st.bad_crc += 1
            st.window.bad()
            return False
        counter = decoded.counter
        if counter is not None:
            if st.timed_out:
                st.check.reset()
            previous = st.check.last
            result = st.check.check(counter)
            if not result.good:
                st.bad_counter += 1
                st.window.bad()
                return False
            if result is CounterResult.OK_SOME_LOST and previous is not None:
                st.lost += counter_delta(counter, previous) - 1
        st.window.good()
        st.ok += 1
        st.values = decoded.signals
        st.counter = counter
        st.last_t = t_s
        st.timed_out = False
        return True

    def _age_out(self, st: _RxState, t_s: float) -> bool:
        """Mark (and count once) the fresh -> stale transition; True when stale."""
        if st.timed_out:
            return True
        ref = st.last_t if st.last_t is not None else self._t0
        if ref is None or t_s - ref <= st.timeout_s:
            return False
        st.timed_out = True
        st.timeouts += 1
        return True

    # -- queries -------------------------------------------------------------------------

    def _state(self, name: str) -> _RxState:
        try:
            return self._states[name]
        except KeyError:
            raise KeyError(f"message {name!r} is not monitored (monitored: {', '.join(self._states)})") from None

    def valid(self, name: str, t_s: float) -> bool:
        return self.reason(name, t_s) is None

    def reason(self, name: str, t_s: float) -> str | None:
        """Why ``name`` is not valid at ``t_s`` (one short phrase), None when valid."""
        if self._t0 is None:
            self._t0 = t_s
        st = self._state(name)
        stale = self._age_out(st, t_s)
        if st.last_t is None:
            return "never received"
        if stale:
            return f"timeout (age {1e3 * (t_s - st.last_t):.1f} ms > {1e3 * st.timeout_s:.1f} ms)"
        if not st.window.valid:
            return f"bad-frame window (level {st.window.level}/{st.window.limit})"
        return None

    def all_valid(self, t_s: float) -> bool:
        # evaluate every message so each timeout is counted, no short-circuit
        return all([self.reason(name, t_s) is None for name in self._states])

    def invalid(self, t_s: float) -> dict[str, str]:
        """``{name: reason}`` of every monitored message not valid at ``t_s``."""
        reasons = {name: self.reason(name, t_s) for name in self._states}
        return {name: r for name, r in reasons.items() if r is not None}

    def values(self, name: str) -> Mapping[str, float]:
        """Latest accepted SI values (empty until the first good frame). Do not mutate."""
        return self._state(name).values

    def counter(self, name: str) -> int | None:
        """Counter of the latest accepted frame."""
        return self._state(name).counter

    def age_s(self, name: str, t_s: float) -> float:
        """Age of the latest accepted frame (``inf`` if none)."""
        last = self._state(name).last_t
        return math.inf if last is None else t_s - last

    def common_counter(self, names: Iterable[str]) -> int | None:
        """The counter all ``names`` were last accepted with, None if they differ (lockstep set)."""
        counters = {self._state(name).counter for name in names}
        if len(counters) != 1:
            return None
        return counters.pop()

    def stats(self) -> RxStats:
        messages = {
            name: MessageStats(
                received=st.received, ok=st.ok, bad_crc=st.bad_crc, bad_counter=st.bad_counter,
                bad_dlc=st.bad_dlc, timeouts=st.timeouts, lost=st.lost,
            )
            for name, st in self._states.items()
        }
        not_data = {reason: MappingProxyType(dict(ids)) for reason, ids in self._not_data.items()}
        return RxStats(MappingProxyType(messages), MappingProxyType(dict(self._unknown)), MappingProxyType(not_data))
