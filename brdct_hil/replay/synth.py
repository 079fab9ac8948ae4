"""Synthetic bench traffic for tests and benchmarks (no plant, no controller).

:func:`synthetic_messages` yields python-can ``Message`` objects with the bus pattern of
a lockstep run: per 1 ms cycle ``k`` the sensor set (``BENCH_SPEED``, ``BENCH_ACTUATOR``,
``BENCH_TORQUE``, counter ``k mod 16``, rx) and ``CTRL_CMD`` (tx), every 10 ms
``BENCH_STATUS`` and ``CTRL_STATUS``, every 100 ms ``SUPERVISOR_REQ``. Signal values are
random walks inside their DBC ranges, encoded with the codec (valid CRC and counter).
Optional faults: ``bad_crc`` / ``bad_dlc`` / ``unknown`` are per-frame probabilities.
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path

import can

from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.contract import SENSOR_SET
from brdct_hil.bus.e2e import counter_of, next_counter

__all__ = ["synthetic_messages", "write_log"]

_CYCLE = (*SENSOR_SET, "CTRL_CMD")
_TX = {"CTRL_CMD", "CTRL_STATUS"}


def synthetic_messages(
    codec: BusCodec,
    n_frames: int,
    *,
    seed: int = 0,
    t0: float = 1_700_000_000.0,
    dt: float = 0.001,
    bad_crc: float = 0.0,
    bad_dlc: float = 0.0,
    unknown: float = 0.0,
) -> Iterator[can.Message]:
    rng = random.Random(seed)
    state: dict[str, dict[str, float]] = {}
    span: dict[str, dict[str, tuple[float, float, float]]] = {}
    counters = dict.fromkeys(codec.names, 0)
    for name in codec.names:
        state[name], span[name] = {}, {}
        for sig in sorted(codec.signal_names(name)):
            lo, hi = codec.signal_range(name, sig)
            s = codec.message(name).get_signal_by_name(sig)
            step = (hi - lo) / 200.0 if not (s.scale == 1 and s.offset == 0) else 0.0
            span[name][sig] = (lo, hi, step)
            state[name][sig] = lo if step == 0.0 else lo + (hi - lo) * rng.random()
    emitted = 0
    k = 0
    while emitted < n_frames:
        names = list(_CYCLE)
        if k % 10 == 0:
            names[:0] = ["BENCH_STATUS"]
            names.append("CTRL_STATUS")
        if k % 100 == 0:
            names[:0] = ["SUPERVISOR_REQ"]
        for j, name in enumerate(names):
            if emitted >= n_frames:
                return
            vals = state[name]
            for sig, (lo, hi, step) in span[name].items():
                if step:
                    v = vals[sig] + rng.uniform(-step, step)
                    vals[sig] = lo if v < lo else min(v, hi)
                elif rng.random() < 0.01:
                    vals[sig] = float(rng.randint(int(lo), int(hi)))
            counter = counter_of(k) if name in _CYCLE else counters[name]
            counters[name] = next_counter(counters[name])
            data = bytearray(codec.encode(name, vals, counter))
            arb, extended = codec.frame_id(name), codec.is_extended(name)
            r = rng.random()
            if r < bad_crc:
                data[-1] ^= 0x5A
            elif r < bad_crc + bad_dlc:
                data = data[:-1]
            elif r < bad_crc + bad_dlc + unknown:
                arb, extended = 0x7E0 + rng.randint(0, 15), False
            yield can.Message(
                timestamp=t0 + k * dt + j * 20e-6,
                arbitration_id=arb,
                is_extended_id=extended,
                is_rx=name not in _TX,
                dlc=len(data),
                data=bytes(data),
                channel=0,
            )
            emitted += 1
        k += 1


def write_log(path: str | Path, messages: Iterator[can.Message]) -> int:
    """Write ``messages`` with python-can's writer for the suffix of ``path``; return the count."""
    n = 0
    with can.Logger(str(path)) as writer:
        for msg in messages:
            writer.on_message_received(msg)
            n += 1
    return n
