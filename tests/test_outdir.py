"""Every command's ``--out`` goes through one helper: a bad folder is one line (exit 2), before any run."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from brdct_hil import cli
from brdct_hil.errors import UserError
from brdct_hil.outdir import prepare_out_dir
from brdct_hil.params import CONFIG_DIR

SOFTHIL = str(CONFIG_DIR / "softhil.yaml")
COMMANDS = {
    "simulate": ["simulate", "--no-plot"],
    "design": ["design"],
    "softhil": ["softhil", "--no-plot"],
    "run": ["run", "--config", SOFTHIL],
    "sim-ecu": ["sim-ecu", "--config", SOFTHIL],
    "replay": ["replay", "{log}", "--no-rerun"],
}


def _bad_outs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    a_file = tmp_path / "a_file"
    a_file.write_text("x", encoding="utf-8")
    return {
        "file": (a_file, "it is a file, not a folder"),
        "under_a_file": (a_file / "sub", "a parent of it is a file, not a folder"),
    }


@pytest.mark.parametrize("kind", ["file", "under_a_file"])
@pytest.mark.parametrize("command", list(COMMANDS))
def test_issue9_5_bad_out_is_one_line_for_every_command(tmp_path, capsys, command, kind) -> None:
    log = tmp_path / "one.log"
    log.write_text("(0.000000) can0 123#00\n", encoding="utf-8")
    out, reason = _bad_outs(tmp_path)[kind]
    argv = [a.replace("{log}", str(log)) for a in COMMANDS[command]] + ["--out", str(out)]
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"--out {out}: cannot write the output folder: {reason}" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_refused(tmp_path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(UserError, match="cannot write the output folder: Permission denied"):
            prepare_out_dir(ro / "x")
    finally:
        ro.chmod(0o700)


def test_unwritable_existing_folder_is_refused_even_for_root() -> None:
    with pytest.raises(UserError, match=r"^--out /proc/self: cannot write the output folder: "):
        prepare_out_dir("/proc/self")


def test_config_out_dir_is_named_when_no_out_is_given(tmp_path, capsys) -> None:
    import yaml

    a_file = tmp_path / "a_file"
    a_file.write_text("x", encoding="utf-8")
    data = yaml.safe_load((CONFIG_DIR / "softhil.yaml").read_text())
    data.update(controller=str(CONFIG_DIR / "controller.yaml"), plant=str(CONFIG_DIR / "plant.yaml"), out_dir=str(a_file))
    cfg = tmp_path / "n.yaml"
    cfg.write_text(yaml.safe_dump(data), encoding="utf-8")
    assert cli.main(["run", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert f"{cfg}: out_dir {a_file}: cannot write the output folder: it is a file" in err


def test_good_folder_is_created_and_left_clean(tmp_path) -> None:
    out = prepare_out_dir(tmp_path / "a" / "b")
    assert out.is_dir() and list(out.iterdir()) == []


@pytest.mark.parametrize("argv", [["simulate", "--out", "", "--no-plot"], ["config", "init", ""], ["softhil", "--out", " "],
                                  ["campaign", "x.yaml", "--out", ""], ["replay", "x.log", "--out", ""]])
def test_an_empty_output_folder_name_is_refused(argv: list[str], capsys) -> None:  # type: ignore[no-untyped-def]
    """A review: Path("") is the current folder; --out "" and config init "" wrote their files there."""
    from brdct_hil import cli

    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "an empty folder name (for the current folder write .)" in err, err
