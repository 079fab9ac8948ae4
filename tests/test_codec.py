"""BusCodec: fast path bit-identical to cantools, E2E fill/check, errors, contract check."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from brdct_hil.bus import contract
from brdct_hil.bus.codec import BusCodec, FrameStatus, load_database
from brdct_hil.bus.e2e import counter_of, e2e_crc
from brdct_hil.errors import DbcError

REPO = Path(__file__).resolve().parents[1]
DBC_TEXT = (REPO / "dbc" / "brdct_bench.dbc").read_text()


def _fix_crc(codec: BusCodec, name: str, data: bytearray) -> bytes:
    """Random payload with a correct E2E CRC in the last byte (layout of the shipped DBC)."""
    data[-1] = e2e_crc(codec.data_id(name), bytes(data[:-1]))
    return bytes(data)


def _raw_bounds(codec: BusCodec, name: str, sig: str) -> tuple[int, int]:
    s = codec.message(name).get_signal_by_name(sig)
    lo, hi = codec.signal_range(name, sig)
    return math.ceil((lo - s.offset) / s.scale - 1e-9), math.floor((hi - s.offset) / s.scale + 1e-9)


# -- bit-identical to cantools ---------------------------------------------------------------


@pytest.mark.parametrize("name", contract.REQUIRED)
def test_decode_bit_identical_to_cantools(codec: BusCodec, name: str) -> None:
    rng = random.Random(f"dec-{name}")
    message = codec.message(name)
    for _ in range(500):
        data = _fix_crc(codec, name, bytearray(rng.randbytes(message.length)))
        frame = codec.decode(message.frame_id, data)
        assert frame.status is FrameStatus.OK
        ref = message.decode(data, decode_choices=False, scaling=True)
        assert frame.counter == ref.pop(contract.COUNTER)
        ref.pop(contract.CRC)
        assert frame.signals == ref
        assert {k: type(v) for k, v in frame.signals.items()} == {k: type(v) for k, v in ref.items()}


@pytest.mark.parametrize("name", contract.REQUIRED)
def test_encode_bit_identical_to_cantools(codec: BusCodec, name: str) -> None:
    rng = random.Random(f"enc-{name}")
    message = codec.message(name)
    for k in range(500):
        values = {}
        for sig in codec.signal_names(name):
            s = message.get_signal_by_name(sig)
            if k % 2:  # raw-aligned values
                lo, hi = _raw_bounds(codec, name, sig)
                values[sig] = s.conversion.raw_to_scaled(rng.randint(lo, hi), decode_choices=False)
            else:  # arbitrary in-range values: both sides must round the same way
                lo, hi = codec.signal_range(name, sig)
                values[sig] = rng.uniform(lo, hi)
        counter = counter_of(k)
        data = codec.encode(name, values, counter)
        ref = message.encode({**values, contract.COUNTER: counter, contract.CRC: data[-1]}, strict=True)
        assert data == ref
        assert data[-1] == e2e_crc(codec.data_id(name), ref[:-1])


MIXED_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 1280 MIXED: 8 A
 SG_ Crc : 7|8@0+ (1,0) [0|255] "" B
 SG_ Motor : 15|12@0- (0.1,-5) [-209.8|199.7] "N" B
 SG_ Intel : 16|4@1+ (0.5,0) [0|7.5] "rad" B
 SG_ Counter : 24|4@1+ (1,0) [0|15] "" B
 SG_ Intel2 : 30|10@1- (0.25,0) [-128|127.75] "N*m" B
 SG_ Wide : 47|24@0+ (0.001,1) [1|16778.215] "rad/s" B
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 1280 5;
"""


def test_big_endian_and_mixed_layout_bit_identical(tmp_path: Path) -> None:
    path = tmp_path / "mixed.dbc"
    path.write_text(MIXED_DBC)
    codec = BusCodec(path, require={})
    message = codec.message("MIXED")
    assert codec.cycle_time_s("MIXED") == 0.005
    rng = random.Random(7)
    for k in range(500):
        data = bytearray(rng.randbytes(8))
        data[3] &= 0xCF  # bits 28, 29 are unused: encode writes them as 0
        data[0] = e2e_crc(1280, bytes(data[1:]))  # Motorola Crc at byte 0
        frame = codec.decode(1280, bytes(data))
        assert frame.status is FrameStatus.OK
        ref = message.decode(bytes(data), decode_choices=False)
        assert frame.counter == ref.pop("Counter")
        ref.pop("Crc")
        assert frame.signals == ref
        again = codec.encode("MIXED", frame.signals, frame.counter)
        assert again == bytes(data)
        assert message.encode({**frame.signals, "Counter": counter_of(k), "Crc": 0}, strict=False)[1:] == codec.encode(
            "MIXED", frame.signals, counter_of(k)
        )[1:]


# -- E2E and status --------------------------------------------------------------------------


def test_every_single_bit_error_is_bad_crc(codec: BusCodec) -> None:
    data = codec.encode("BENCH_SPEED", {"PsSpeed": 123.45, "Clutch2Speed": 99.0, "WheelSpeed": 3.2}, 5)
    fid = codec.frame_id("BENCH_SPEED")
    for bit in range(8 * len(data)):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert codec.decode(fid, bytes(flipped)).status is FrameStatus.BAD_CRC


def test_masquerade_under_other_id_is_bad_crc(codec: BusCodec) -> None:
    data = codec.encode("BENCH_SPEED", {"PsSpeed": 1.0, "Clutch2Speed": 2.0, "WheelSpeed": 3.0}, 0)
    assert codec.decode(codec.frame_id("BENCH_ACTUATOR"), data).status is FrameStatus.BAD_CRC


def test_bad_dlc_unknown_id_never_raise(codec: BusCodec) -> None:
    fid = codec.frame_id("BENCH_TORQUE")
    good = codec.encode("BENCH_TORQUE", {"PsTorque": 17.0, "DriveTorque": -100.0}, 9)
    assert codec.decode(fid, good).status is FrameStatus.OK
    for data in (b"", good[:-1], good + b"\x00", bytes(64)):
        frame = codec.decode(fid, data)
        assert (frame.status, frame.name, frame.signals, frame.counter) == (FrameStatus.BAD_DLC, "BENCH_TORQUE", {}, None)
    frame = codec.decode(0x7FF, good)
    assert (frame.status, frame.name, frame.frame_id) == (FrameStatus.UNKNOWN_ID, None, 0x7FF)
    assert codec.decode(fid, memoryview(bytearray(good))).signals == {"PsTorque": 17.0, "DriveTorque": -100.0}


def test_metadata(codec: BusCodec) -> None:
    assert codec.frame_id("CTRL_CMD") == 0x100
    assert codec.cycle_time_s("CTRL_CMD") == 0.001
    assert codec.cycle_time_s("BENCH_STATUS") == 0.010
    assert codec.name_of(0x111) == "BENCH_ACTUATOR"
    assert codec.signal_names("BENCH_TORQUE") == {"PsTorque", "DriveTorque"}
    assert codec.signal_range("CTRL_CMD", "Act1ForceCmd") == (-1000, 3000)
    with pytest.raises(DbcError, match="NOPE"):
        codec.frame_id("NOPE")


# -- encode refuses instead of clipping ------------------------------------------------------

CMD = {"PmsmTorqueCmd": 17.0, "Act1ForceCmd": 0.0, "Act2ForceCmd": 1500.0, "CtrlMode": int(contract.CtrlMode.ARMED)}


def test_encode_out_of_range_names_signal_value_range(codec: BusCodec) -> None:
    with pytest.raises(ValueError, match=r"CTRL_CMD signal PmsmTorqueCmd: value 300\.5 outside range \[-300, 300\]"):
        codec.encode("CTRL_CMD", {**CMD, "PmsmTorqueCmd": 300.5}, 0)
    with pytest.raises(ValueError, match="Act2ForceCmd: value nan"):
        codec.encode("CTRL_CMD", {**CMD, "Act2ForceCmd": float("nan")}, 0)
    with pytest.raises(ValueError, match="CtrlMode: value 3 outside"):
        codec.encode("CTRL_CMD", {**CMD, "CtrlMode": 3}, 0)
    # the limits themselves are fine
    codec.encode("CTRL_CMD", {**CMD, "PmsmTorqueCmd": -300.0, "Act1ForceCmd": 3000.0}, 15)


def test_encode_signal_set_and_counter_checked(codec: BusCodec) -> None:
    missing = dict(CMD)
    del missing["CtrlMode"]
    with pytest.raises(ValueError, match="missing CtrlMode"):
        codec.encode("CTRL_CMD", missing, 0)
    with pytest.raises(ValueError, match="unknown Typo"):
        codec.encode("CTRL_CMD", {**CMD, "Typo": 1.0}, 0)
    for bad in (16, -1, 1.5):
        with pytest.raises(ValueError, match="counter"):
            codec.encode("CTRL_CMD", CMD, bad)  # type: ignore[arg-type]


# -- DBC and contract errors -----------------------------------------------------------------


def _broken(tmp_path: Path, old: str, new: str) -> Path:
    assert old in DBC_TEXT
    path = tmp_path / "broken.dbc"
    path.write_text(DBC_TEXT.replace(old, new, 1))
    return path


def _one_line(exc: pytest.ExceptionInfo[DbcError]) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


def test_missing_signal_names_file_frame_signal(tmp_path: Path) -> None:
    path = _broken(tmp_path, " SG_ WheelSpeed :", " SG_ WheelSpd :")
    with pytest.raises(DbcError) as exc:
        BusCodec(path)
    text = _one_line(exc)
    assert str(path) in text and "frame BENCH_SPEED lacks signal WheelSpeed" in text


def test_missing_frame_names_file_frame_signals(tmp_path: Path) -> None:
    path = _broken(tmp_path, "BO_ 274 BENCH_TORQUE:", "BO_ 274 BENCH_TRQ:")
    with pytest.raises(DbcError) as exc:
        BusCodec(path)
    text = _one_line(exc)
    assert str(path) in text and "frame BENCH_TORQUE is missing" in text and "DriveTorque" in text


def test_faster_status_and_supervisor_frames_meet_the_contract(tmp_path: Path) -> None:
    """A faster frame only tightens its RX timeout (a second review: SUPERVISOR_REQ at 50 ms ran before)."""
    path = _broken(tmp_path, 'BA_ "GenMsgCycleTime" BO_ 128 100;', 'BA_ "GenMsgCycleTime" BO_ 128 50;')
    path.write_text(path.read_text().replace('BA_ "GenMsgCycleTime" BO_ 384 10;', 'BA_ "GenMsgCycleTime" BO_ 384 5;'))
    codec = BusCodec(path)
    assert codec.cycle_time_s("SUPERVISOR_REQ") == 0.05 and codec.cycle_time_s("BENCH_STATUS") == 0.005


@pytest.mark.parametrize(
    ("old", "new", "expect"),
    [
        ('WheelSpeed : 32|20@1- (0.001,0) [-524.288|524.287] "rad/s"',
         'WheelSpeed : 32|20@1- (0.001,0) [-524.288|524.287] "rpm"', "WheelSpeed has unit 'rpm'"),
        ("BO_ 256 CTRL_CMD: 8 CTRL", "BO_ 256 CTRL_CMD: 8 BENCH", "CTRL_CMD is sent by ['BENCH']"),
        ('5 "aborted"', '5 "abort"', "ShiftPhase must map 'aborted' to 5"),
        (" SG_ Counter : 52|4@1+ (1,0) [0|15] \"\" BENCH\n", " SG_ Counter : 52|3@1+ (1,0) [0|7] \"\" BENCH\n",
         "CTRL_CMD signal Counter must be a raw unsigned 4-bit field"),
        ('BA_ "GenMsgCycleTime" BO_ 272 1;', "", "BENCH_SPEED has no GenMsgCycleTime"),
        # a review: every RX timeout is timeout_factor cycle times -- a DBC edit widened them silently
        ('BA_ "GenMsgCycleTime" BO_ 384 10;', 'BA_ "GenMsgCycleTime" BO_ 384 10000;',
         "frame BENCH_STATUS has GenMsgCycleTime 10000 ms, the contract expects a whole multiple of CTRL_CMD's 1 ms up to 10 x = 10 ms"),
        ('BA_ "GenMsgCycleTime" BO_ 272 1;', 'BA_ "GenMsgCycleTime" BO_ 272 100;',
         "frame BENCH_SPEED has GenMsgCycleTime 100 ms, the contract expects 1 x CTRL_CMD's 1 ms = 1 ms"),
        ('BA_ "GenMsgCycleTime" BO_ 128 100;', 'BA_ "GenMsgCycleTime" BO_ 128 60000;',
         "frame SUPERVISOR_REQ has GenMsgCycleTime 60000 ms, the contract expects a whole multiple of CTRL_CMD's 1 ms up to 100 x = 100 ms"),
        # a data ID borrowed from BENCH_ACTUATOR let its payloads pass BENCH_SPEED's CRC (decoded as speeds)
        ('BA_ "E2EDataID" BO_ 272 272;', 'BA_ "E2EDataID" BO_ 272 273;',
         "frame BENCH_SPEED has E2EDataID 273, the contract expects its frame ID 272"),
    ],
)
def test_contract_violations(tmp_path: Path, old: str, new: str, expect: str) -> None:
    path = _broken(tmp_path, old, new)
    with pytest.raises(DbcError) as exc:
        BusCodec(path)
    assert expect in _one_line(exc)


@pytest.mark.parametrize(
    ("old", "new", "expect"),
    [
        ("PsSpeed : 0|16@1+ (0.01,0) [0|655.35]", "PsSpeed : 0|16@1+ (0.1,0) [0|6553.5]",
         "frame BENCH_SPEED signal PsSpeed has factor 0.1, the contract expects 0.01"),
        ("Clutch1Temp : 24|12@1+ (0.1,233.15)", "Clutch1Temp : 24|12@1+ (0.1,273.15)",
         "frame BENCH_STATUS signal Clutch1Temp has offset 273.15, the contract expects 233.15"),
        ("DriveTorque : 16|16@1- (0.05,0) [-1600|1600]", "DriveTorque : 16|12@1- (0.05,0) [-100|100]",
         "frame BENCH_TORQUE signal DriveTorque has length 12, the contract expects 16"),
        ("CtrlMode : 44|4@1+", "CtrlMode : 48|4@1+",
         "frame CTRL_CMD signal CtrlMode has start bit 48, the contract expects 44"),
        ("CycleCounter : 24|16@1+", "CycleCounter : 24|16@1-",
         "frame CTRL_STATUS signal CycleCounter has signedness signed (-), the contract expects unsigned (+)"),
        ("CtrlHeartbeatLost : 20|1@1+", "CtrlHeartbeatLost : 20|1@0+",
         "signal CtrlHeartbeatLost has byte order big-endian (@0), the contract expects little-endian (@1)"),
        ("BO_ 274 BENCH_TORQUE: 6 BENCH", "BO_ 274 BENCH_TORQUE: 7 BENCH",
         "frame BENCH_TORQUE has DLC 7, the contract expects 6"),
    ],
    ids=["factor", "offset", "length", "start", "signed", "byte_order", "dlc"],
)
def test_issue9_13_dbc_scaling_and_identity_are_held_against_the_contract(tmp_path: Path, old: str, new: str, expect: str) -> None:
    path = _broken(tmp_path, old, new)
    with pytest.raises(DbcError) as exc:
        BusCodec(path)
    text = _one_line(exc)
    assert str(path) in text and expect in text


@pytest.mark.parametrize(
    ("old_id", "new_id", "expect"),
    [
        (400, 401, "frame CTRL_STATUS has ID 0x191 (11-bit), the contract expects 0x190 (11-bit)"),
        (256, 0x80000000 | 0x100, "frame CTRL_CMD has ID 0x00000100 (29-bit), the contract expects 0x100 (11-bit)"),
    ],
    ids=["id", "extended"],
)
def test_issue9_13_frame_id_and_format_are_held_against_the_contract(tmp_path: Path, old_id: int, new_id: int, expect: str) -> None:
    import re

    path = tmp_path / "renumbered.dbc"
    path.write_text(re.sub(rf"(?<=BO_ |AL_ |SG_ ){old_id}(?= )", str(new_id), DBC_TEXT))
    with pytest.raises(DbcError) as exc:
        BusCodec(path)
    text = _one_line(exc)
    assert str(path) in text and expect in text


def test_contract_layouts_cover_every_required_signal() -> None:
    for name, spec in contract.REQUIRED.items():
        assert set(spec.layouts) == set(spec.signals), name
        assert spec.frame_id is not None and spec.dlc is not None and not spec.extended
    assert contract.SignalLayout.parse("16|14@1+ (0.25,-1000)").text() == "16|14@1+ (0.25,-1000)"


def test_custom_contract_subset_and_none(tmp_path: Path) -> None:
    path = _broken(tmp_path, " SG_ WheelSpeed :", " SG_ WheelSpd :")
    sub = {k: v for k, v in contract.REQUIRED.items() if k != "BENCH_SPEED"}
    assert "BENCH_SPEED" in BusCodec(path, require=sub).names


def test_malformed_and_missing_files(tmp_path: Path) -> None:
    bad = tmp_path / "garbage.dbc"
    bad.write_text('VERSION ""\nBO_ 12 X: eight A\n')
    with pytest.raises(DbcError) as exc:
        load_database(bad)
    assert _one_line(exc).startswith(f"{bad}: invalid DBC")
    with pytest.raises(DbcError, match="not found"):
        BusCodec(tmp_path / "nope.dbc")
    with pytest.raises(DbcError, match="a folder, not a DBC file"):
        BusCodec(tmp_path)  # a directory
    overlap = _broken(tmp_path, "SG_ Act2ForceCmd : 30|14@1+", "SG_ Act2ForceCmd : 29|14@1+")
    with pytest.raises(DbcError) as exc:
        BusCodec(overlap)
    assert "invalid DBC" in _one_line(exc)


def test_range_that_does_not_fit_bits_is_refused(tmp_path: Path) -> None:
    path = _broken(tmp_path, "[-300|300]", "[-400|400]")
    with pytest.raises(DbcError) as exc:
        BusCodec(path)
    assert "PmsmTorqueCmd" in _one_line(exc) and "does not fit 16 bits" in str(exc.value)
