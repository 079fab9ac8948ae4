"""Fuzzing: frame decoder, E2E, RX checks, config and DBC loaders -- no exception may escape.

Hypothesis explores structure (IDs, lengths, valid-CRC payloads, mutated YAML/DBC documents);
a plain fast loop pushes 10^5 random frames through decode + RxChecks (the 10^6 run is
``benchmarks/fuzz.py``). Only the documented error types may leave a loader:
:class:`~brdct_hil.errors.ConfigError` for YAML, :class:`~brdct_hil.errors.DbcError` for a DBC.
"""

from __future__ import annotations

import copy
import random
import tempfile
from pathlib import Path
from typing import Any

import can
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from brdct_hil.bus.codec import BusCodec, FrameStatus, default_dbc_path
from brdct_hil.bus.e2e import (
    CounterCheck,
    CounterResult,
    LeakyWindow,
    counter_delta,
    crc8_j1850,
    e2e_crc,
)
from brdct_hil.errors import ConfigError, DbcError
from brdct_hil.params import CONFIG_DIR, ControllerConfig, load_yaml
from brdct_hil.safety.config import SafetyParams, load_safety
from brdct_hil.safety.rx_checks import RxChecks
from sim_ecu.plant_params import PlantConfig

CODEC = BusCodec.default()
KNOWN_IDS = sorted(CODEC.frame_id(n) for n in CODEC.names)
SETTINGS = settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


_PARAMS = load_safety()
_POWERTRAIN = __import__("brdct_hil.params", fromlist=["load_controller"]).load_controller().powertrain


def new_rx() -> RxChecks:
    return RxChecks(CODEC, _PARAMS, _POWERTRAIN, dt_s=1e-3, t0_s=0.0)


RX = new_rx()

ids = st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF), st.integers(0x800, 0x1FFFFFFF))
payloads = st.binary(min_size=0, max_size=64)


# -- decoder ---------------------------------------------------------------------------------------


@SETTINGS
@given(frame_id=ids, data=payloads, t=st.floats(0.0, 1e4, allow_nan=False))
def test_decode_random_frames(frame_id: int, data: bytes, t: float) -> None:
    dec = CODEC.decode(frame_id, data)
    name = CODEC.name_of(frame_id)
    if name is None:
        assert dec.status is FrameStatus.UNKNOWN_ID
    elif len(data) != CODEC.length(name):
        assert dec.status is FrameStatus.BAD_DLC
    else:
        assert dec.status in (FrameStatus.OK, FrameStatus.BAD_CRC)
    if dec.status is FrameStatus.OK:
        assert set(dec.signals) == CODEC.signal_names(name) and 0 <= dec.counter < 16  # type: ignore[arg-type, operator]
    RX.update(dec, t)
    RX.evaluate(t)


def _valid_frame(name: str, raw: int) -> bytes:
    """Any payload bits with a correct CRC (counter and signals arbitrary)."""
    n = CODEC.length(name)
    data = bytearray(raw.to_bytes(16, "little")[:n])
    crc_at = next(s.start // 8 for s in CODEC.message(name).signals if s.name == "Crc")
    data[crc_at] = e2e_crc(CODEC.data_id(name), bytes(data[:crc_at] + data[crc_at + 1:]))
    return bytes(data)


@SETTINGS
@given(
    frames=st.lists(st.tuples(st.sampled_from(sorted(CODEC.names)), st.integers(0, 2**128 - 1), st.floats(0.0, 0.02)), min_size=1, max_size=40),
    expect=st.sampled_from([None, 1, 2]),
    cmd=st.one_of(st.none(), st.floats(-1e4, 1e4)),
)
def test_rx_checks_on_valid_crc_garbage(frames: list[tuple[str, int, float]], expect: int | None, cmd: float | None) -> None:
    """CRC-correct frames with arbitrary payload bits reach every plausibility path; nothing raises."""
    rx = new_rx()
    t = 0.0
    for name, raw, dt in frames:
        data = _valid_frame(name, raw)
        dec = CODEC.decode(CODEC.frame_id(name), data)
        assert dec.status is FrameStatus.OK
        t += dt
        rx.update(dec, t)
        rx.note_command(cmd, cmd)
        r = rx.evaluate(t, expect)
        assert r.ok == (not r.fault_bits and r.measurement is not None)
        assert r.warn_bits & r.fault_bits == 0


def test_1e5_random_frames_fast_loop() -> None:
    """10^5 frames: random IDs/lengths/bytes, plus CRC-valid mutations, a fifth of them as a 29-bit, remote,
    CAN FD or error frame; decode (as received) + RX checks, no exception."""
    rng = random.Random(20240501)
    rx = new_rx()
    names = sorted(CODEC.names)
    statuses: dict[FrameStatus, int] = {}
    t = 0.0
    for i in range(100_000):
        r = rng.random()
        if r < 0.4:
            fid = rng.choice(KNOWN_IDS)
            data = rng.randbytes(rng.choice((CODEC.length(CODEC.name_of(fid)), rng.randint(0, 8))))  # type: ignore[arg-type]
        elif r < 0.7:
            name = rng.choice(names)
            fid, data = CODEC.frame_id(name), _valid_frame(name, rng.getrandbits(128))
        else:
            fid = rng.randint(0, 0x7FF)
            data = rng.randbytes(rng.randint(0, 8))
        flag = rng.choice(("is_extended_id", "is_remote_frame", "is_fd", "is_error_frame")) if rng.random() < 0.2 else None
        msg = can.Message(arbitration_id=fid, data=data, **{"is_extended_id": False, **({flag: True} if flag else {})})
        dec = CODEC.decode_message(msg)
        statuses[dec.status] = statuses.get(dec.status, 0) + 1
        t += rng.random() * 2e-4
        rx.update(dec, t)
        if i % 50 == 0:
            rx.note_command(rng.uniform(-500, 2500), rng.uniform(-500, 2500))
            rx.evaluate(t, rng.choice((None, 1, 2)))
    assert sum(statuses.values()) == 100_000 and all(statuses.get(s, 0) > 1000 for s in FrameStatus)


# -- E2E -------------------------------------------------------------------------------------------


@SETTINGS
@given(data=st.binary(max_size=64), data_id=st.integers(0, 0xFFFF))
def test_crc_functions(data: bytes, data_id: int) -> None:
    c = crc8_j1850(data)
    assert 0 <= c <= 0xFF
    assert e2e_crc(data_id, data) == crc8_j1850(bytes((data_id & 0xFF, data_id >> 8)) + data)


@SETTINGS
@given(data_id=st.one_of(st.integers(max_value=-1), st.integers(min_value=0x10000)))
def test_crc_rejects_bad_data_ids_with_valueerror(data_id: int) -> None:
    with pytest.raises(ValueError):
        e2e_crc(data_id, b"")


@SETTINGS
@given(counters=st.lists(st.integers(0, 15), max_size=200), max_delta=st.integers(1, 14), limit=st.integers(1, 20),
       events=st.lists(st.booleans(), max_size=200))  # fmt: skip
def test_counter_check_and_leaky_window(counters: list[int], max_delta: int, limit: int, events: list[bool]) -> None:
    check = CounterCheck(max_delta)
    prev = None
    for c in counters:
        res = check.check(c)
        if prev is None:
            assert res is CounterResult.INITIAL
        else:
            delta = counter_delta(c, prev)
            assert res is (CounterResult.REPEATED if delta == 0 else CounterResult.OK if delta == 1
                           else CounterResult.OK_SOME_LOST if delta <= max_delta else CounterResult.WRONG_SEQUENCE)  # fmt: skip
        prev = c
    w = LeakyWindow(limit)
    for bad in events:
        was_valid = w.valid
        (w.bad if bad else w.good)()
        assert 0 <= w.level <= limit
        if w.level >= limit:
            assert not w.valid
        if w.level == 0:
            assert w.valid
        if not was_valid and w.level > 0:
            assert not w.valid  # hysteresis: invalid until leaked to 0


# -- config loaders --------------------------------------------------------------------------------

LOADERS = {
    "controller.yaml": ControllerConfig,
    "plant.yaml": PlantConfig,
    "safety.yaml": SafetyParams,
}
DOCS = {name: yaml.safe_load((CONFIG_DIR / name).read_text()) for name in LOADERS}

# integers beyond the float range and magnitudes whose products underflow to 0 are in the search
# too (both were defects of params.py, now ConfigErrors; see the two tests below)
_floats = st.floats()
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(10**400), max_value=10**400), _floats,
    st.text(max_size=12), st.sampled_from(["2.0e5", "1e3", ".nan", "-.inf", "yes", "0x10", "~", ""]),
)  # fmt: skip
keys = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=10)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(keys, inner, max_size=4)), max_leaves=10)


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:  # type: ignore[type-arg]
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def mutated_doc(draw: Any, name: str) -> Any:
    doc = copy.deepcopy(DOCS[name])
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["replace", "delete", "add", "rename"]))
        if not path:
            if op == "replace":
                doc = draw(values)
            continue
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        key = path[-1]
        if op == "replace":
            parent[key] = draw(values)
        elif op == "delete":
            del parent[key]
        elif op == "add" and isinstance(parent, dict):
            parent[draw(keys)] = draw(values)
        elif op == "rename" and isinstance(parent, dict):
            parent[draw(keys) + "_x"] = parent.pop(key)
    return doc


def _load(cls: type, text: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "cfg.yaml"
        path.write_text(text, encoding="utf-8")
        try:
            load_yaml(cls, path)
        except ConfigError as exc:
            msg = str(exc)
            assert msg.startswith(str(path)) and "\n" not in msg.strip()


@pytest.mark.parametrize("name", list(LOADERS))
@settings(max_examples=100, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_config_loaders_only_raise_config_error(name: str, data: st.DataObject) -> None:
    doc = data.draw(mutated_doc(name))
    try:
        text = yaml.safe_dump(doc, allow_unicode=True)
    except (yaml.YAMLError, ValueError):  # pragma: no cover - unrepresentable draw
        return
    _load(LOADERS[name], text)


@pytest.mark.parametrize("name", list(LOADERS))
@settings(max_examples=100, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(text=st.one_of(st.text(max_size=200), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))), cut=st.integers(0, 4000))
def test_config_loaders_on_garbled_text(name: str, text: str, cut: int) -> None:
    original = (CONFIG_DIR / name).read_text()
    _load(LOADERS[name], text)
    _load(LOADERS[name], original[:cut] + text + original[cut:])  # garbage spliced into the real file


def _doc_with(name: str, path: tuple, value: Any) -> str:  # type: ignore[type-arg]
    doc = copy.deepcopy(DOCS[name])
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    parent[path[-1]] = value
    return yaml.safe_dump(doc)


def test_huge_integer_for_a_float_key_is_a_config_error(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text(_doc_with("controller.yaml", ("sample_time_s",), 10**400))
    with pytest.raises(ConfigError, match="sample_time_s: number out of range"):
        load_yaml(ControllerConfig, p)


def test_underflowing_ball_ramp_is_a_config_error(tmp_path: Path) -> None:
    doc = copy.deepcopy(DOCS["controller.yaml"])
    doc["ballramp"].update(ramp_angle_deg=5e-324)  # radians(5e-324) underflows to 0 (r_b_m keeps its physical range)
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="ballramp.r_b_m: R_b tan"):
        load_yaml(ControllerConfig, p)


def test_config_loader_rejects_non_utf8_and_missing_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"rx: \xff\xfe\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_safety(bad)
    with pytest.raises(ConfigError, match="file not found"):
        load_safety(tmp_path / "nope.yaml")


# -- DBC loader ------------------------------------------------------------------------------------

DBC_TEXT = default_dbc_path().read_text(encoding="utf-8")
DBC_LINES = DBC_TEXT.splitlines(keepends=True)


@st.composite
def mutated_dbc(draw: Any) -> str:
    lines = list(DBC_LINES)
    for _ in range(draw(st.integers(1, 3))):
        if not lines:  # truncated to nothing: an empty DBC is a case of its own
            break
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["delete", "duplicate", "char", "truncate", "swap"]))
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "char" and lines[i]:
            j = draw(st.integers(0, len(lines[i]) - 1))
            lines[i] = lines[i][:j] + draw(st.sampled_from(list("|@+-:;\"0x9 ]["))) + lines[i][j + 1:]
        elif op == "truncate":
            lines = lines[:i]
        elif op == "swap" and i + 1 < len(lines):
            lines[i], lines[i + 1] = lines[i + 1], lines[i]
    return "".join(lines)


@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(text=mutated_dbc())
def test_dbc_loader_only_raises_dbc_error(text: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.dbc"
        path.write_text(text, encoding="utf-8")
        try:
            codec = BusCodec(path)
        except DbcError as exc:
            assert str(exc).startswith(str(path)) and "\n" not in str(exc)
            return
        for fid in (codec.frame_id(n) for n in codec.names):  # a DBC that still loads still decodes
            codec.decode(fid, bytes(codec.length(codec.name_of(fid))))  # type: ignore[arg-type]
