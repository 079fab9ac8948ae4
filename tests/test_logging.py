"""Results on stdout, diagnostics through ``logging`` on stderr, configured once by the CLI
(``-v``, ``-vv``, ``--log-level``)."""

from __future__ import annotations

import logging
from pathlib import Path

import can
import pytest

from brdct_hil import cli
from test_service import _step, rig  # noqa: F401 - the service rig (codec, feedback: conftest.py)

GARBLED = "garbage line\n(1.0) vcan0 123#00\n"  # one unparsable line, one frame of an unknown ID


def _replay(capsys: pytest.CaptureFixture[str], tmp_path: Path, *opts: str) -> tuple[int, str, str]:
    log = tmp_path / "x.log"
    log.write_text(GARBLED)
    code = cli.main([*opts, "replay", str(log), "--no-rerun"])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(autouse=True)
def _restore_root_logger():  # type: ignore[no-untyped-def]
    root = logging.getLogger()
    level, handlers = root.level, list(root.handlers)
    yield
    root.setLevel(level)
    root.handlers[:] = handlers


def test_levels_of_the_options() -> None:
    assert cli.log_level(0, None) == logging.WARNING
    assert cli.log_level(1, None) == logging.INFO
    assert cli.log_level(2, None) == cli.log_level(5, None) == logging.DEBUG
    assert cli.log_level(2, "ERROR") == logging.ERROR  # --log-level wins over -v


def test_warnings_on_stderr_results_on_stdout(capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    code, out, err = _replay(capsys, tmp_path)
    assert code == 0
    assert "2 frames, 0 decoded, rejected: garbled 1, unknown_id 1" in out  # the result line, unchanged
    assert ": warning:" not in out and "garbled at line 1" not in out
    assert "brdct_hil.replay: warning: garbled 1, unknown_id 1" in err and "garbled at line 1" in err
    assert ": info:" not in err  # default level: warnings


def test_verbose_shows_info_and_log_level_silences_warnings(capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, out_v, err_v = _replay(capsys, tmp_path, "-v")
    assert "brdct_hil.replay.engine: info: " in err_v and "read as log" in err_v
    assert ": info:" not in out_v
    code, out_q, err_q = _replay(capsys, tmp_path, "--log-level", "error")
    assert code == 0 and ": warning:" not in err_q and ": info:" not in err_q
    assert out_q == out_v  # the results do not depend on the diagnostics
    _, _, err_l = _replay(capsys, tmp_path, "--log-level", "info")
    assert "read as log" in err_l


def test_bad_log_level_is_one_usage_error(capsys) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(SystemExit) as exc:
        cli.main(["--log-level", "loud", "dbc", "busload"])
    assert exc.value.code == 2 and "--log-level" in capsys.readouterr().err


def test_send_failure_warns_on_stderr_not_stdout(rig, capsys) -> None:  # type: ignore[no-untyped-def]
    svc, bench, _ = rig
    bench.received()
    bench.supervisor()

    def refuse(msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Transmit buffer full")

    svc.bus.send = refuse  # type: ignore[method-assign]
    cli.configure_logging(logging.WARNING)  # as brdct-hil run does
    capsys.readouterr()
    _step(svc, bench, 0)
    out, err = capsys.readouterr()
    assert svc.send_errors >= 1
    assert "send failed" not in out
    assert "brdct_hil.service: warning: send failed on" in err and "Transmit buffer full" in err
