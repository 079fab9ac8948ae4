"""Fault injection for the virtual bench ECU: a pure object between the ECU and its bus.

A fault is written as one SPEC string (the same on the command line, ``--inject SPEC``, and in
a config file's ``inject:`` list)::

    KIND:TARGET[:key=val,key=val]@START+DURATION

``START`` and ``DURATION`` are seconds of run time (the ECU's ``t_k``), with an optional ``s``
or ``ms`` unit; the fault is active for ``START <= t < START + DURATION``. Examples::

    drop:BENCH_SPEED:rate=1.0@1.2s+0.3s          drop 100 % of BENCH_SPEED
    delay:BENCH_TORQUE:delay_s=5ms@1.0s+0.2s     send BENCH_TORQUE 5 ms late
    corrupt_crc:BENCH_TORQUE@1.1s+0.2s           wrong CRC byte
    freeze_counter:BENCH_ACTUATOR@1.0s+0.2s      counter frozen (valid CRC: a repeated frame)
    stuck:BENCH_ACTUATOR.Act2Force:value=50@1.0s+0.5s   signal stuck (default: its value at START)
    noise:BENCH_SPEED.PsSpeed:sigma=2.0@1.0s+0.2s       Gaussian noise burst (SI units)
    out_of_range:BENCH_ACTUATOR.Act1Angle@1.0s+0.2s     signal at its DBC maximum (side=min, value=V)
    babble:0x001:rate_hz=5000@1.0s+0.2s          flood of a high-priority ID (extra_frames)
    silence:*@1.2s+0.3s                          the bench sends nothing (or silence:FRAME)
    heartbeat_loss:CTRL_STATUS@1.3s+0.5s         the bench does not see CTRL_STATUS (receive side)

Kinds and keys (anything else is an error):

=================  ===================  ===================================================
kind               target               keys (default)
=================  ===================  ===================================================
drop               FRAME or ``*``       ``rate`` (1.0), ``seed`` (0)
delay              FRAME or ``*``       ``delay_s`` (0.01)
corrupt_crc        FRAME or ``*``       ``rate`` (1.0), ``seed`` (0)
freeze_counter     FRAME or ``*``       --
stuck              FRAME.Signal         ``value`` (the value at START)
noise              FRAME.Signal         ``sigma`` (required, > 0), ``seed`` (0)
out_of_range       FRAME.Signal         ``value`` (the DBC limit), ``side`` (max | min)
babble             ID or FRAME          ``rate_hz`` (5000), ``dlc`` (8), ``data`` (hex, zeros)
silence            ``*`` or FRAME       --
heartbeat_loss     FRAME (bench RX)     ``rate`` (1.0), ``seed`` (0)
=================  ===================  ===================================================

:class:`Injector` is pure (no bus, no clock; random draws from per-spec seeded generators, so
a run is reproducible): the ECU hands it every frame it is about to send
(:meth:`Injector.apply_tx` returns the frames to send instead: none, the same, or modified,
each with a send delay), asks it about every frame it received (:meth:`Injector.apply_rx`:
True = drop it, the bench never saw it), and once per cycle sends :meth:`Injector.extra_frames`
(the babble). In lockstep a delayed frame is due at the first cycle with ``t >= t_sent + delay``.
A bad SPEC is one :class:`InjectSpecError` line naming the spec and the problem; so is one
that would change nothing: a frame fault on a frame the bench does not send (its sender in
the DBC is not ``BENCH``; e.g. ``drop:CTRL_CMD``), or ``heartbeat_loss`` on one it sends.
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from brdct_hil.bus import contract
from brdct_hil.bus.codec import BusCodec
from brdct_hil.errors import UserError, shown

__all__ = [
    "FAULT_KINDS",
    "FaultSpec",
    "InjectSpecError",
    "Injector",
    "load_specs",
    "parse_spec",
    "parse_specs",
    "specs_from_config",
]

_FRAME_KINDS = ("drop", "delay", "corrupt_crc", "freeze_counter")
_SIGNAL_KINDS = ("stuck", "noise", "out_of_range")
FAULT_KINDS: tuple[str, ...] = (*_FRAME_KINDS, *_SIGNAL_KINDS, "babble", "silence", "heartbeat_loss")

_NUM = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_TIME_RE = re.compile(rf"^(?P<start>{_NUM})(?P<su>ms|s)?\+(?P<dur>{_NUM}|inf)(?P<du>ms|s)?$")
_VALUE_RE = re.compile(rf"^(?P<num>[-+]?{_NUM})(?P<unit>ms|s|kHz|Hz|N\*m|Nm|N|rad/s|rad)?$")
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_ID_RE = re.compile(r"^(?:0[xX][0-9a-fA-F]+|\d+)$")


class InjectSpecError(UserError):
    """A fault SPEC (command line or config) is malformed or names an unknown frame/signal."""


def _err(text: str, problem: str) -> InjectSpecError:
    return InjectSpecError(f"fault spec {shown(text)}: {problem}")


# -- parameters -----------------------------------------------------------------------------------


def _number(text: str, key: str, raw: str) -> float:
    m = _VALUE_RE.match(raw)
    if m is None:
        raise _err(text, f"{key}={shown(raw)} is not a number")
    value = float(m["num"])
    unit = m["unit"]
    if unit == "ms":
        value *= 1e-3
    elif unit == "kHz":
        value *= 1e3
    if not math.isfinite(value):
        raise _err(text, f"{key}={shown(raw)} must be finite")
    return value


def _prob(text: str, key: str, raw: str) -> float:
    v = _number(text, key, raw)
    if not 0.0 <= v <= 1.0:
        raise _err(text, f"{key}={raw} must lie within [0, 1]")
    return v


def _positive(text: str, key: str, raw: str) -> float:
    v = _number(text, key, raw)
    if not v > 0.0:
        raise _err(text, f"{key}={raw} must be > 0")
    return v


def _int(text: str, key: str, raw: str) -> int:
    try:
        return int(raw, 0)
    except ValueError:
        raise _err(text, f"{key}={shown(raw)} is not an integer") from None


def _dlc(text: str, key: str, raw: str) -> int:
    v = _int(text, key, raw)
    if not 0 <= v <= 8:
        raise _err(text, f"{key}={raw} must lie within 0..8 (classic CAN)")
    return v


def _hex(text: str, key: str, raw: str) -> bytes:
    digits = raw[2:] if raw.lower().startswith("0x") else raw
    try:
        data = bytes.fromhex(digits)
    except ValueError:
        raise _err(text, f"{key}={shown(raw)} is not hex bytes (e.g. data=0102ff)") from None
    if len(data) > 8:
        raise _err(text, f"{key}= has {len(data)} bytes, at most 8")
    return data


def _side(text: str, key: str, raw: str) -> str:
    if raw not in ("max", "min"):
        raise _err(text, f"{key}={shown(raw)} must be max or min")
    return raw


_SEED = ("seed", _int, 0)
_RATE = ("rate", _prob, 1.0)

#: kind -> ((key, parser, default or None = required or ... = optional without default), ...)
_SCHEMA: Mapping[str, tuple[tuple[str, Any, Any], ...]] = MappingProxyType({
    "drop": (_RATE, _SEED),
    "delay": (("delay_s", _positive, 0.01),),
    "corrupt_crc": (_RATE, _SEED),
    "freeze_counter": (),
    "stuck": (("value", _number, ...),),
    "noise": (("sigma", _positive, None), _SEED),
    "out_of_range": (("value", _number, ...), ("side", _side, "max")),
    "babble": (("rate_hz", _positive, 5000.0), ("dlc", _dlc, 8), ("data", _hex, ...)),
    "silence": (),
    "heartbeat_loss": (_RATE, _SEED),
})  # fmt: skip


@dataclass(frozen=True)
class FaultSpec:
    """One parsed fault."""

    text: str
    kind: str
    target: str  # FRAME, FRAME.Signal, *, or a babble ID / frame
    start_s: float
    duration_s: float
    params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def frame(self) -> str | None:
        """Target frame name (None for ``*`` and a numeric babble ID)."""
        if self.target == "*" or _ID_RE.match(self.target):
            return None
        return self.target.partition(".")[0]

    @property
    def signal(self) -> str | None:
        return self.target.partition(".")[2] or None

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


def _parse_params(text: str, kind: str, raw: str | None) -> dict[str, Any]:
    schema = {key: (parser, default) for key, parser, default in _SCHEMA[kind]}
    given: dict[str, str] = {}
    if raw is not None:
        if not raw.strip():
            raise _err(text, "empty parameter list after ':' (write key=val,key=val or leave it out)")
        for item in raw.split(","):
            key, eq, val = item.partition("=")
            key, val = key.strip(), val.strip()
            if not eq or not key or not val:
                raise _err(text, f"parameter {shown(item.strip())} is not key=value")
            if key not in schema:
                allowed = ", ".join(schema) or "none"
                raise _err(text, f"unknown key {shown(key)} for {kind} (allowed: {allowed})")
            if key in given:
                raise _err(text, f"key {shown(key)} given twice")
            given[key] = val
    out: dict[str, Any] = {}
    for key, (parser, default) in schema.items():
        if key in given:
            out[key] = parser(text, key, given[key])
        elif default is None:
            raise _err(text, f"{kind} needs {key}=...")
        elif default is not ...:
            out[key] = default
    return out


def _check_target(text: str, kind: str, target: str) -> None:
    if not target:
        raise _err(text, "missing TARGET (KIND:TARGET[:key=val,...]@START+DURATION)")
    frame, dot, signal = target.partition(".")
    if kind in _SIGNAL_KINDS:
        if not dot or not _NAME_RE.match(frame) or not _NAME_RE.match(signal):
            raise _err(text, f"{kind} needs a FRAME.Signal target, got {shown(target)}")
    elif kind == "babble":
        if not (_ID_RE.match(target) or _NAME_RE.match(target)):
            raise _err(text, f"babble needs an ID (0x001) or a frame name, got {shown(target)}")
    elif kind == "heartbeat_loss":
        if not _NAME_RE.match(target):
            raise _err(text, f"heartbeat_loss needs the frame the bench receives (CTRL_STATUS), got {shown(target)}")
    elif target != "*" and not _NAME_RE.match(target):
        raise _err(text, f"{kind} needs a frame name or '*', got {shown(target)}")


def parse_spec(text: str) -> FaultSpec:
    """Parse one SPEC (syntax only; :class:`Injector` checks names against the DBC)."""
    if not isinstance(text, str):
        raise InjectSpecError(f"fault spec {shown(text)}: must be a string KIND:TARGET[:key=val,...]@START+DURATION")
    spec = text.strip()
    head, at, timing = spec.rpartition("@")
    if not at:
        raise _err(spec, "missing @START+DURATION (e.g. @1.2s+0.3s)")
    m = _TIME_RE.match(timing.strip())
    if m is None:
        raise _err(spec, f"bad timing {shown(timing)}: expected START+DURATION in s or ms, e.g. 1.2s+0.3s")
    start = float(m["start"]) * (1e-3 if m["su"] == "ms" else 1.0)
    duration = math.inf if m["dur"] == "inf" else float(m["dur"]) * (1e-3 if m["du"] == "ms" else 1.0)
    if not math.isfinite(start):
        raise _err(spec, "START must be finite")
    if not duration > 0.0:
        raise _err(spec, "DURATION must be > 0")
    kind, _, rest = head.partition(":")
    kind = kind.strip()
    if kind not in _SCHEMA:
        raise _err(spec, f"unknown kind {shown(kind)} (one of {', '.join(FAULT_KINDS)})")
    target, colon, raw = rest.partition(":")
    target = target.strip()
    _check_target(spec, kind, target)
    params = _parse_params(spec, kind, raw if colon else None)
    return FaultSpec(spec, kind, target, start, duration, MappingProxyType(params))


def parse_specs(texts: Iterable[str]) -> list[FaultSpec]:
    return [parse_spec(t) for t in texts]


def specs_from_config(data: Any, source: str) -> list[FaultSpec]:
    """The ``inject:`` list of a config (strings in SPEC grammar); errors name ``source``."""
    if data is None:
        return []
    if not isinstance(data, list):
        raise InjectSpecError(f"{source}: inject: expected a list of fault specs, got {type(data).__name__}")
    out = []
    for i, item in enumerate(data):
        try:
            out.append(parse_spec(item))
        except InjectSpecError as exc:
            raise InjectSpecError(f"{source}: inject[{i}]: {exc}") from None
    return out


def load_specs(path: str | Path) -> list[FaultSpec]:
    """Fault specs from a YAML file with a top-level ``inject:`` list."""
    from brdct_hil.params import read_yaml

    data = read_yaml(path)
    if not isinstance(data, Mapping) or "inject" not in data:
        raise InjectSpecError(f"{path}: inject: missing key (a list of fault specs)")
    return specs_from_config(data["inject"], str(path))


# -- the injector ----------------------------------------------------------------------------------


class _Active:
    """Run-time state of one spec."""

    __slots__ = ("spec", "rng", "affected", "first_s", "last_s", "value", "counter", "emitted", "frame_id", "data")

    def __init__(self, spec: FaultSpec, index: int) -> None:
        self.spec = spec
        self.rng = random.Random(f"{spec.params.get('seed', 0)}:{index}:{spec.text}")
        self.affected = 0
        self.first_s: float | None = None
        self.last_s: float | None = None
        self.value: float | None = spec.params.get("value")  # stuck/out_of_range value
        self.counter: int | None = None  # freeze_counter: the frozen value
        self.emitted = 0  # babble frames so far
        self.frame_id = 0
        self.data = b""

    def hit(self, t_s: float, n: int = 1) -> None:
        self.affected += n
        if self.first_s is None:
            self.first_s = t_s
        self.last_s = t_s


Frame = tuple[int, bytes, float]


class Injector:
    """Applies ``specs`` to the frames of ``codec`` (see the module docstring)."""

    def __init__(self, specs: Sequence[FaultSpec | str], codec: BusCodec, *, max_burst: int = 1000) -> None:
        self.codec = codec
        self.max_burst = max_burst
        parsed = [s if isinstance(s, FaultSpec) else parse_spec(s) for s in specs]
        self._all = [_Active(s, i) for i, s in enumerate(parsed)]
        names = set(codec.names)
        self.sent = frozenset(n for n in names if contract.BENCH in (codec.message(n).senders or ()))
        for a in self._all:
            self._validate(a, names)
        self._tx = [a for a in self._all if a.spec.kind not in ("babble", "heartbeat_loss")]
        self._rx = [a for a in self._all if a.spec.kind == "heartbeat_loss"]
        self._babble = [a for a in self._all if a.spec.kind == "babble"]
        self._crc_index = {n: self._crc_byte(n) for n in names}

    def _validate(self, a: _Active, names: set[str]) -> None:
        spec, codec = a.spec, self.codec
        frame = spec.frame
        if spec.kind == "babble":
            if frame is not None:
                if frame not in names:
                    raise _err(spec.text, f"no frame {shown(frame)} in {codec.path}")
                a.frame_id = codec.frame_id(frame)
            else:
                a.frame_id = int(spec.target, 0)
                if not 0 <= a.frame_id <= 0x7FF:
                    raise _err(spec.text, f"ID {spec.target} is not an 11-bit CAN ID (0..0x7FF)")
            dlc = spec.params["dlc"]
            data = spec.params.get("data", bytes(dlc))
            if len(data) != dlc and "data" in spec.params:
                raise _err(spec.text, f"data has {len(data)} bytes but dlc={dlc}")
            a.data = bytes(data)
            return
        if frame is None:
            return  # '*'
        if frame not in names:
            raise _err(spec.text, f"no frame {shown(frame)} in {codec.path} (frames: {', '.join(sorted(names))})")
        self._check_side(spec, frame, names)
        signal = spec.signal
        if spec.kind in _SIGNAL_KINDS:
            if signal not in codec.signal_names(frame):
                raise _err(spec.text, f"frame {frame} has no signal {shown(signal)} (signals: {', '.join(sorted(codec.signal_names(frame)))})")
            lo, hi = codec.signal_range(frame, signal)  # type: ignore[arg-type]
            if spec.kind == "out_of_range" and a.value is None:
                a.value = hi if spec.params["side"] == "max" else lo
            if a.value is not None and not lo <= a.value <= hi:
                raise _err(spec.text, f"value {a.value:g} outside the DBC range [{lo:g}, {hi:g}] of {frame}.{signal} (it could not be sent)")
        elif signal is not None:
            raise _err(spec.text, f"{spec.kind} targets a whole frame, not a signal")

    def _check_side(self, spec: FaultSpec, frame: str, names: set[str]) -> None:
        """A fault must act on a frame the bench handles: ``heartbeat_loss`` on one it receives,
        every other kind (but babble) on one it sends; else it would change nothing."""
        sent, received = sorted(self.sent), sorted(names - self.sent)
        if spec.kind == "heartbeat_loss":
            if frame in self.sent:
                raise _err(spec.text, f"the bench sends {frame}, it does not receive it; heartbeat_loss "
                                      f"can hide what it receives: {', '.join(received)}")
        elif frame not in self.sent:
            hint = f"; to keep the bench from seeing {frame}, use heartbeat_loss:{frame}" if frame in received else ""
            raise _err(spec.text, f"the bench does not send {frame}, so {spec.kind} would change nothing; "
                                  f"it can be injected into the frames the bench sends: {', '.join(sent)}{hint}")

    def _crc_byte(self, name: str) -> int:
        msg = self.codec.message(name)
        for sig in msg.signals:
            if sig.name == "Crc":
                return sig.start // 8
        return msg.length - 1

    # -- queries ------------------------------------------------------------------------------

    @property
    def specs(self) -> tuple[FaultSpec, ...]:
        return tuple(a.spec for a in self._all)

    def check_run(self, duration_s: float, plays_supervisor: bool) -> None:
        """UserError for a spec this run cannot act on (a review: ``drop:BENCH_SPEED@100s+1s`` in a 2.6 s run and
        ``heartbeat_loss:SUPERVISOR_REQ`` with the bench playing the supervisor: 0 frames affected, exit 0)."""
        for spec in self.specs:
            if spec.start_s >= duration_s:
                raise _err(spec.text, f"it starts at {spec.start_s:g} s, after the run's {duration_s:g} s: it would change nothing")
            if plays_supervisor and spec.kind == "heartbeat_loss" and spec.frame == "SUPERVISOR_REQ":
                raise _err(spec.text, "the bench plays the supervisor (ecu.supervisor: true): it sends SUPERVISOR_REQ "
                                      "itself and never receives it, so heartbeat_loss would change nothing")

    def breaks_lockstep(self) -> list[str]:
        """Specs that can leave a lockstep sensor set incomplete (the controller would stall)."""
        sensor = contract.SENSOR_SET
        kinds = ("drop", "delay", "corrupt_crc", "freeze_counter", "silence")
        return [a.spec.text for a in self._all if a.spec.kind in kinds and (a.spec.frame is None or a.spec.frame in sensor)]

    def active(self, t_s: float) -> list[FaultSpec]:
        return [a.spec for a in self._all if a.spec.active(t_s)]

    def stats(self) -> list[dict[str, Any]]:
        return [
            {"spec": a.spec.text, "kind": a.spec.kind, "affected": a.affected, "first_s": a.first_s, "last_s": a.last_s}
            for a in self._all
        ]

    # -- transmit side ----------------------------------------------------------------------

    def apply_tx(self, t_s: float, frame_name: str, signals: Mapping[str, float] | None, encoded: bytes) -> list[Frame]:
        """The frames to send instead of ``encoded`` (``frame_name`` with payload ``signals``)."""
        frame_id = self.codec.frame_id(frame_name)
        active = [a for a in self._tx if a.spec.active(t_s) and (a.spec.frame is None or a.spec.frame == frame_name)]
        if not active:
            return [(frame_id, encoded, 0.0)]
        for a in active:
            kind = a.spec.kind
            if kind == "silence" or (kind == "drop" and a.rng.random() < a.spec.params["rate"]):
                a.hit(t_s)
                return []
        data = encoded
        values: dict[str, float] | None = None
        counter: int | None = None
        delay = 0.0
        for a in active:
            kind = a.spec.kind
            if kind in _SIGNAL_KINDS or kind == "freeze_counter":
                if values is None:
                    dec = self.codec.decode(frame_id, data, self.codec.is_extended(frame_name))
                    counter = dec.counter
                    values = dict(signals) if signals is not None else dict(dec.signals)
                    if not values:  # undecodable bytes (another fault already broke them): leave them
                        continue
                if kind == "freeze_counter":
                    if a.counter is None:
                        a.counter = counter
                    counter = a.counter
                else:
                    values[a.spec.signal] = self._value(a, frame_name, values[a.spec.signal])  # type: ignore[index]
                a.hit(t_s)
        if values:
            data = self.codec.encode(frame_name, values, counter or 0)
        for a in active:
            kind = a.spec.kind
            if kind == "corrupt_crc" and a.rng.random() < a.spec.params["rate"]:
                i = self._crc_index[frame_name]
                data = data[:i] + bytes((data[i] ^ 0xFF,)) + data[i + 1:]
                a.hit(t_s)
            elif kind == "delay":
                delay += a.spec.params["delay_s"]
                a.hit(t_s)
        return [(frame_id, data, delay)]

    def _value(self, a: _Active, frame: str, current: float) -> float:
        kind = a.spec.kind
        lo, hi = self.codec.signal_range(frame, a.spec.signal)  # type: ignore[arg-type]
        if kind == "stuck":
            if a.value is None:
                a.value = current  # stuck at the value it had when the fault began
            return a.value
        if kind == "out_of_range":
            return a.value  # type: ignore[return-value]
        v = current + a.rng.gauss(0.0, a.spec.params["sigma"])  # noise
        return lo if v < lo else hi if v > hi else v

    # -- receive side -------------------------------------------------------------------------

    def apply_rx(self, t_s: float, frame_name: str | None) -> bool:
        """True when the bench must not see this received frame (heartbeat loss)."""
        for a in self._rx:
            if a.spec.frame == frame_name and a.spec.active(t_s) and a.rng.random() < a.spec.params["rate"]:
                a.hit(t_s)
                return True
        return False

    # -- babble ------------------------------------------------------------------------------

    def extra_frames(self, t_s: float) -> list[Frame]:
        """Babble frames due up to ``t_s`` (``rate_hz`` from START; at most ``max_burst`` per call)."""
        out: list[Frame] = []
        for a in self._babble:
            spec = a.spec
            if t_s < spec.start_s:
                continue
            t = min(t_s, spec.end_s)
            due = math.floor((t - spec.start_s) * spec.params["rate_hz"] + 1e-9) + (1 if t_s < spec.end_s else 0)
            n = min(due - a.emitted, self.max_burst)
            if n > 0:
                a.emitted += n
                a.hit(t_s, n)
                out.extend([(a.frame_id, a.data, 0.0)] * n)
        return out
