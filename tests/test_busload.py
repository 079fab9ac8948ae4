"""Worst-case classic-CAN bus load and ``brdct-hil dbc busload``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from brdct_hil.bus.busload import bus_load, check_bus_load, frame_bits
from brdct_hil.bus.codec import BusCodec, default_dbc_path
from brdct_hil.cli import main
from brdct_hil.errors import UserError

REPO = Path(__file__).resolve().parents[1]


def test_frame_bits_davis_2007() -> None:
    # Davis et al. 2007: C = (g + 8s + 13 + floor((g + 8s - 1)/4)) bit times, g = 34 / 54.
    # Well-known maxima: 135 bits (8 bytes, 11-bit ID) and 160 bits (8 bytes, 29-bit ID).
    assert frame_bits(8) == (135, 24)
    assert frame_bits(8, extended=True) == (160, 29)
    assert frame_bits(0) == (55, 8)
    for s in range(9):
        total, stuff = frame_bits(s)
        assert total - stuff == 47 + 8 * s and stuff == (34 + 8 * s - 1) // 4
        total, stuff = frame_bits(s, extended=True)
        assert total - stuff == 67 + 8 * s and stuff == (54 + 8 * s - 1) // 4
    with pytest.raises(UserError):
        frame_bits(9)


def test_default_config_within_budget() -> None:
    report = bus_load(BusCodec.default())
    assert report.total_load_percent <= 60.0
    # 3 x 135 + 115 bits at 1 kHz, 2 x 135 at 100 Hz, 85 bits at 100 Hz (event delay 10 ms)
    assert report.total_bits_per_s == pytest.approx(520_000 + 27_000 + 8_500)
    assert report.total_load_percent == pytest.approx(55.55)
    by_name = {f.name: f for f in report.frames}
    assert by_name["BENCH_TORQUE"].bits == 115 and by_name["CTRL_CMD"].frames_per_s == 1000
    assert by_name["SUPERVISOR_REQ"].period_s == pytest.approx(0.010)
    assert check_bus_load(default_dbc_path()).total_load_percent == report.total_load_percent


def test_fast_override_is_refused_with_numbers() -> None:
    with pytest.raises(UserError) as exc:
        check_bus_load(BusCodec.default(), cycle_overrides={"BENCH_STATUS": 0.001})
    assert str(exc.value) == "bus load 67.7 % exceeds limit 60.0 % at 1000000 bit/s"
    with pytest.raises(UserError, match="exceeds limit 60.0 % at 500000 bit/s"):
        check_bus_load(BusCodec.default(), bitrate=500_000)
    with pytest.raises(UserError, match="unknown frame"):
        bus_load(BusCodec.default(), cycle_overrides={"NOPE": 0.01})
    with pytest.raises(UserError, match="must be > 0"):
        bus_load(BusCodec.default(), cycle_overrides={"CTRL_CMD": 0.0})


def test_cli_json_subprocess() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "brdct_hil", "dbc", "busload", "--json"],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["total_load_percent"] == pytest.approx(55.55)
    assert doc["within_limit"] is True and len(doc["frames"]) == 7
    assert {"name", "frame_id", "dlc", "bits", "frames_per_s", "load_percent"} <= set(doc["frames"][0])


def test_cli_table_and_limits(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dbc", "busload"]) == 0
    out = capsys.readouterr().out
    assert "CTRL_CMD" in out and "bus load 55.5 % within limit 60.0 %" in out
    assert main(["dbc", "busload", "--limit-percent", "50"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["brdct-hil dbc: error: bus load 55.5 % exceeds limit 50.0 % at 1000000 bit/s"]
    assert main(["dbc", "busload", "--cycle", "BENCH_STATUS=1", "--json"]) == 2
    captured = capsys.readouterr()
    assert json.loads(captured.out)["within_limit"] is False
    assert "exceeds limit 60.0 %" in captured.err


def test_cli_bad_dbc_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBO_ 12 X: eight A\n')
    assert main(["dbc", "busload", "--dbc", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "invalid DBC" in err[0]
    assert main(["dbc", "busload", "--dbc", str(tmp_path / "missing.dbc")]) == 2
    assert "DBC file not found" in capsys.readouterr().err
    assert main(["dbc", "busload", "--dbc", str(tmp_path)]) == 2  # a folder is said to be one, not "not found"
    assert "a folder, not a DBC file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["dbc", "busload", "--cycle", "CTRL_CMD"])
    assert exc.value.code == 2


@pytest.mark.parametrize(("argv", "expect"), [
    (["--limit-percent", "nan"], "argument --limit-percent: expected a percentage within (0, 100] of the bit rate, got 'nan'"),
    (["--limit-percent", "inf"], "argument --limit-percent: expected a percentage within (0, 100]"),
    (["--limit-percent=-5"], "argument --limit-percent: expected a percentage within (0, 100]"),
    (["--limit-percent", "0"], "argument --limit-percent: expected a percentage within (0, 100]"),
    (["--limit-percent", "1e308"], "argument --limit-percent: expected a percentage within (0, 100]"),
    (["--bitrate", "1"], "argument --bitrate: expected a whole number of bit/s within [10000, 1000000] (classic CAN)"),
    (["--bitrate", "99999999999999999999"], "argument --bitrate: expected a whole number of bit/s within [10000, 1000000]"),
    (["--cycle", "CTRL_CMD=inf"], "argument --cycle: expected FRAME=MS with MS within [0.1, 3.6e+06]"),
    (["--cycle", "CTRL_CMD=1e-300"], "argument --cycle: expected FRAME=MS with MS within [0.1, 3.6e+06]"),
    (["--cycle", "CTRL_CMD=1e300"], "argument --cycle: expected FRAME=MS with MS within [0.1, 3.6e+06]"),
])  # fmt: skip
def test_issue9_14_busload_numbers_are_validated_in_one_line(capsys: pytest.CaptureFixture[str], argv: list[str], expect: str) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["dbc", "busload", *argv])
    captured = capsys.readouterr()
    assert exc.value.code == 2 and captured.out == ""
    assert captured.err.startswith(f"brdct-hil dbc busload: error: {expect}")
    assert captured.err.count("\n") == 1 and "within limit" not in captured.err


def test_library_refuses_non_finite_limits_and_periods() -> None:
    for bad in (float("nan"), float("inf"), -5.0, 0.0):
        with pytest.raises(UserError, match="bus-load limit .* must lie within \\(0, 100\\]"):
            check_bus_load(BusCodec.default(), limit_percent=bad)
    for period in (float("inf"), 1e-300, 1e300):
        with pytest.raises(UserError, match="cycle override for CTRL_CMD: period .* s must lie within"):
            bus_load(BusCodec.default(), cycle_overrides={"CTRL_CMD": period})
    assert check_bus_load(BusCodec.default(), limit_percent=100.0).total_load_percent == pytest.approx(55.55)
