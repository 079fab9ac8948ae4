"""Layers are held, not only declared: the import-linter contracts of ``pyproject.toml`` and
what the start-up of the CLI imports (no scipy, no matplotlib for ``--help``, ``replay``,
``run`` and ``sim-ecu``)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("scipy", "matplotlib")

_LINT = "import sys; from importlinter.cli import lint_imports; sys.exit(lint_imports(no_cache=True, no_logo=True))"


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([sys.executable, "-c", _LINT], cwd=root, env=env, capture_output=True, text=True, timeout=300)


def test_import_contracts_hold() -> None:
    pytest.importorskip("importlinter")
    res = _lint(REPO)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 broken" in res.stdout, res.stdout


@pytest.mark.parametrize(
    ("module", "line", "contract"),
    [
        ("brdct_hil/bus/measure.py", "from brdct_hil.control.controller import ShiftController", "the bench meets"),
        ("sim_ecu/plant.py", "from brdct_hil.safety import SafetyLayer", "the bench meets"),
        ("brdct_hil/model/ballramp.py", "from brdct_hil.bus import codec", "layers"),
        ("brdct_hil/safety/tx_gate.py", "import scipy.linalg", "without scipy"),
    ],
)
def test_a_forbidden_import_breaks_the_contract(tmp_path: Path, module: str, line: str, contract: str) -> None:
    pytest.importorskip("importlinter")
    for pkg in ("brdct_hil", "sim_ecu"):
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / module
    target.write_text(target.read_text() + f"\n{line}  # deliberately against the layers\n")
    res = _lint(tmp_path)
    assert res.returncode != 0, res.stdout
    broken = [ln for ln in res.stdout.splitlines() if ln.rstrip().endswith("BROKEN")]
    assert any(contract in ln for ln in broken), res.stdout
    assert module.removesuffix(".py").replace("/", ".") in res.stdout, res.stdout


_PROBE = """
import json, sys
from brdct_hil.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))
"""


@pytest.mark.parametrize("argv", [["--help"], ["replay", "--help"], ["run", "--help"], ["sim-ecu", "--help"]])
def test_start_up_imports_no_scipy_or_matplotlib(argv: list[str]) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    res = subprocess.run(
        [sys.executable, "-c", _PROBE, *argv], cwd=REPO, env=env, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr
    loaded = set(json.loads(res.stdout.splitlines()[-1]))
    assert "brdct_hil" in loaded and "argparse" in loaded  # the probe saw the start-up
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_sim_ecu_bench_imports_no_controller() -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    code = "import json, sys, sim_ecu.ecu, sim_ecu.cli; print(json.dumps(sorted(sys.modules)))"
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    loaded = set(json.loads(res.stdout))
    assert "sim_ecu.ecu" in loaded
    bad = sorted(m for m in loaded if m.split(".")[0] in HEAVY or m.startswith(("brdct_hil.control", "brdct_hil.safety")))
    assert not bad, bad


def _front_of(argv: list[str]) -> str:
    """The module whose ``register`` defined the command ``argv`` (its ``func``)."""
    from brdct_hil import cli

    return cli.build_parser().parse_args(argv).func.__module__


@pytest.mark.parametrize(
    ("argv", "front"),
    [
        (["run", "--config", "x.yaml"], "brdct_hil.run_cli"),
        (["dbc", "busload"], "brdct_hil.dbc_cli"),
        (["softhil"], "brdct_hil.softhil"),
        (["simulate"], "brdct_hil.offline_cli"),
    ],
)
def test_issue10_3_each_command_is_defined_by_its_front_module(argv: list[str], front: str) -> None:
    """``run`` sat in ``softhil.py`` and ``dbc busload`` in the bus layer's ``busload.py``."""
    assert _front_of(argv) == front


def test_issue10_3_fronts_sit_above_the_core_and_the_observer_in_control() -> None:
    from brdct_hil import cli

    inner = ("brdct_hil.bus", "brdct_hil.model", "brdct_hil.control", "brdct_hil.safety", "brdct_hil.nodes")
    assert not [m for m in cli.SUBCOMMAND_MODULES if m.startswith(inner)]
    assert (REPO / "brdct_hil" / "control" / "observer.py").is_file()
    assert not (REPO / "brdct_hil" / "observer.py").exists()  # no second import path for the EH-DOB
