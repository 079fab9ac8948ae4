"""The shipped DBC: strict cantools load, dump round trips, the frame contract, SI round trip."""

from __future__ import annotations

import logging
import random
import subprocess
import sys
import warnings
from pathlib import Path

import cantools
import pytest

from brdct_hil.bus import contract
from brdct_hil.bus.codec import BusCodec, default_dbc_path
from brdct_hil.bus.e2e import counter_of

REPO = Path(__file__).resolve().parents[1]
DBC = REPO / "dbc" / "brdct_bench.dbc"

#: name -> (frame ID, DLC, cycle ms, sender); pins the contract the other layers rely on.
FRAMES = {
    "SUPERVISOR_REQ": (0x080, 3, 100, "SUPERVISOR"),
    "CTRL_CMD": (0x100, 8, 1, "CTRL"),
    "BENCH_SPEED": (0x110, 8, 1, "BENCH"),
    "BENCH_ACTUATOR": (0x111, 8, 1, "BENCH"),
    "BENCH_TORQUE": (0x112, 6, 1, "BENCH"),
    "BENCH_STATUS": (0x180, 8, 10, "BENCH"),
    "CTRL_STATUS": (0x190, 8, 10, "CTRL"),
}
SI_UNITS = {"", "rad", "rad/s", "N", "N*m", "K", "1"}


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(DBC, strict=True)


def test_strict_load_without_warnings(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cantools.database.load_file(DBC, database_format="dbc", strict=True)
    assert [r for r in caplog.records if r.levelno >= logging.WARNING] == []


def test_cantools_dump_cli() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(DBC)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    for name in FRAMES:
        assert name in proc.stdout


def _signature(db: cantools.database.can.Database) -> dict:
    out = {}
    for m in db.messages:
        out[m.name] = (
            m.frame_id, m.length, m.cycle_time, m.send_type, tuple(m.senders), m.comment,
            {
                s.name: (
                    s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset,
                    s.minimum, s.maximum, s.unit, s.comment, tuple(sorted(s.receivers)),
                    dict(s.choices or {}),
                )
                for s in m.signals
            },
            m.dbc.attributes["E2EDataID"].value,
        )
    return out


def test_cantools_dump_load_round_trip(db: cantools.database.can.Database) -> None:
    again = cantools.database.load_string(db.as_dbc_string(), database_format="dbc", strict=True)
    assert _signature(again) == _signature(db)
    assert [n.name for n in again.nodes] == [n.name for n in db.nodes]


def test_frame_table(db: cantools.database.can.Database) -> None:
    assert {m.name for m in db.messages} == set(FRAMES)
    for name, (frame_id, dlc, cycle_ms, sender) in FRAMES.items():
        m = db.get_message_by_name(name)
        assert (m.frame_id, m.length, m.cycle_time, m.senders) == (frame_id, dlc, cycle_ms, [sender]), name
        assert not m.is_extended_frame and not m.is_fd
        assert m.dbc.attributes["E2EDataID"].value == frame_id


def test_contract_holds(db: cantools.database.can.Database) -> None:
    contract.check_database(db, DBC)
    assert set(contract.REQUIRED) == set(FRAMES)


def test_e2e_layout_and_comments(db: cantools.database.can.Database) -> None:
    for m in db.messages:
        crc = m.get_signal_by_name(contract.CRC)
        counter = m.get_signal_by_name(contract.COUNTER)
        assert (crc.start, crc.length) == (8 * (m.length - 1), 8), m.name  # last byte
        assert (counter.start, counter.length) == (8 * (m.length - 1) - 4, 4), m.name  # high nibble before
        for s in m.signals:
            assert (s.unit or "") in SI_UNITS, (m.name, s.name, s.unit)
            assert s.comment and "Resolution" in s.comment, (m.name, s.name)
            assert s.byte_order == "little_endian"


def test_value_tables_match_enums(db: cantools.database.can.Database) -> None:
    ctrl = db.get_message_by_name("CTRL_STATUS").get_signal_by_name("ShiftPhase")
    assert {int(k): str(v) for k, v in ctrl.choices.items()} == {
        int(p): p.name.lower() for p in contract.ShiftPhase
    }
    mode = db.get_message_by_name("CTRL_CMD").get_signal_by_name("CtrlMode")
    assert {str(v) for v in mode.choices.values()} == {"safe", "armed", "lockstep"}


def test_checkout_reads_the_top_level_dbc() -> None:
    # one source: the checkout's dbc/ (a wheel carries the same file, tests/test_install.py)
    assert default_dbc_path() == DBC
    assert not (REPO / "brdct_hil" / "bus" / "data").exists()


def _random_physical(rng: random.Random, codec: BusCodec, name: str) -> dict[str, float]:
    values = {}
    for sig in codec.signal_names(name):
        lo, hi = codec.signal_range(name, sig)
        s = codec.message(name).get_signal_by_name(sig)
        if s.scale == 1 and s.offset == 0:
            values[sig] = rng.randint(int(lo), int(hi))
        else:
            values[sig] = rng.choice([lo, hi, rng.uniform(lo, hi)])
    return values


@pytest.mark.parametrize("name", sorted(FRAMES))
def test_si_round_trip_every_frame(codec: BusCodec, name: str) -> None:
    rng = random.Random(name)
    message = codec.message(name)
    for k in range(300):
        values = _random_physical(rng, codec, name)
        data = codec.encode(name, values, counter_of(k))
        assert len(data) == message.length
        frame = codec.decode(codec.frame_id(name), data)
        assert frame.status.value == "ok" and frame.counter == counter_of(k) and frame.name == name
        assert set(frame.signals) == set(values)
        for sig, value in values.items():
            step = message.get_signal_by_name(sig).scale
            assert abs(frame.signals[sig] - value) <= step / 2 * (1 + 1e-9), (sig, value, frame.signals[sig])


def test_missing_defaults_are_one_clear_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from brdct_hil import resources
    from brdct_hil.errors import UserError

    monkeypatch.setattr(resources, "_SOURCE_ROOT", tmp_path)  # neither a checkout nor a wheel
    with pytest.raises(UserError, match="reinstall"):
        default_dbc_path()


def test_a_dbc_parse_error_is_one_bounded_line(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """cantools quotes the offending line whole: a 60 000-character line made a 60 KB error line
    (seen by the fuzz harness in every DBC run). The error is now bounded and says how long it was."""
    from brdct_hil.bus.codec import load_database, default_dbc_path
    from brdct_hil.errors import DbcError

    text = default_dbc_path().read_text(encoding="utf-8").replace("BO_ 256", "BO_ 256 " + "x" * 60000, 1)
    bad = tmp_path / "bad.dbc"
    bad.write_text(text, encoding="utf-8")
    with pytest.raises(DbcError) as err:
        load_database(bad)
    msg = str(err.value)
    assert "\n" not in msg and len(msg) < 500 and "invalid DBC: " in msg and "characters)" in msg
