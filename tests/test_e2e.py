"""CRC8 SAE J1850, rolling counter and leaky window (brdct_hil.bus.e2e)."""

from __future__ import annotations

import random

import pytest

from brdct_hil.bus.e2e import (
    CRC8_TABLE,
    CounterCheck,
    CounterResult,
    LeakyWindow,
    counter_of,
    crc8_j1850,
    e2e_crc,
    next_counter,
)


def _crc8_bitwise(data: bytes, crc: int = 0xFF) -> int:
    """Reference: bit-by-bit CRC8, poly 0x1D, init 0xFF, xorout 0xFF."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B


def test_known_vectors() -> None:
    # AUTOSAR SWS CRC Library, CRC8 SAE J1850 examples
    assert crc8_j1850(bytes([0x00, 0x00, 0x00, 0x00])) == 0x59
    assert crc8_j1850(bytes([0xF2, 0x01, 0x83])) == 0x37
    assert crc8_j1850(bytes([0x0F, 0xAA, 0x00, 0x55])) == 0x79
    assert crc8_j1850(bytes([0x00, 0xFF, 0x55, 0x11])) == 0xB8
    assert crc8_j1850(bytes.fromhex("332255AABBCCDDEEFF")) == 0xCB
    assert crc8_j1850(bytes([0x92, 0x6B, 0x55])) == 0x8C
    assert crc8_j1850(bytes([0xFF, 0xFF, 0xFF, 0xFF])) == 0x74


def test_table_matches_bitwise_reference() -> None:
    assert len(CRC8_TABLE) == 256
    rng = random.Random(1)
    for n in range(0, 12):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert crc8_j1850(data) == _crc8_bitwise(data)


def test_e2e_crc_is_data_id_low_high_then_payload() -> None:
    payload = bytes(range(7))
    assert e2e_crc(0x0110, payload) == crc8_j1850(bytes([0x10, 0x01]) + payload)
    assert e2e_crc(0x0110, payload) != e2e_crc(0x0111, payload)
    with pytest.raises(ValueError):
        e2e_crc(0x10000, payload)


def test_counter_wraps_15_to_0() -> None:
    assert next_counter(14) == 15
    assert next_counter(15) == 0
    check = CounterCheck()
    results = [check.check(counter_of(c)) for c in range(10, 40)]
    assert results[0] is CounterResult.INITIAL
    assert all(r is CounterResult.OK for r in results[1:])


def test_counter_repeated_jump_lost_and_resync() -> None:
    check = CounterCheck(max_delta_counter=2)
    assert check.check(3) is CounterResult.INITIAL
    assert check.check(3) is CounterResult.REPEATED
    assert check.check(4) is CounterResult.OK
    assert check.check(6) is CounterResult.OK_SOME_LOST
    assert check.check(10) is CounterResult.WRONG_SEQUENCE
    assert check.check(11) is CounterResult.OK  # resynchronised on the jumped-to value
    assert check.check(0) is CounterResult.WRONG_SEQUENCE  # 11 -> 0 is a jump of 5
    check.reset()
    assert check.check(7) is CounterResult.INITIAL


def test_counter_strict_delta_one() -> None:
    check = CounterCheck(max_delta_counter=1)
    check.check(15)
    assert check.check(1) is CounterResult.WRONG_SEQUENCE  # 15 -> 1 lost one frame
    assert CounterResult.OK_SOME_LOST.good and not CounterResult.REPEATED.good


@pytest.mark.parametrize("bad", [0, 15])
def test_counter_rejects_bad_max_delta(bad: int) -> None:
    with pytest.raises(ValueError):
        CounterCheck(bad)


def test_leaky_window_latches_until_empty() -> None:
    w = LeakyWindow(limit=3)
    assert w.bad() and w.bad()  # level 2 < 3: still valid
    assert w.good()  # level 1
    assert w.bad()  # level 2
    assert not w.bad()  # level 3: invalid
    assert not w.bad() and w.level == 3  # saturates
    assert not w.good() and not w.good()  # level 2, 1: still invalid (hysteresis)
    assert w.good() and w.level == 0  # leaked back to 0: valid again
    assert w.good() and w.level == 0


def test_leaky_window_limit_validation() -> None:
    with pytest.raises(ValueError):
        LeakyWindow(0)
    w = LeakyWindow(1)
    assert not w.bad()
    assert w.good()
