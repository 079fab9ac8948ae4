"""A non-editable install works from any working directory (configs and DBC ship in the wheel).

Builds the wheel once (from a copy of the tree, so the checkout gets no build/ folder), installs
it into a fresh virtual environment that borrows the already installed dependencies
(``--system-site-packages``, ``--no-deps``), and runs the user-facing commands from an empty
folder with no ``PYTHONPATH``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 300) -> subprocess.CompletedProcess[str]:
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{' '.join(cmd)} -> {res.returncode}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
    return res


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str], Path]:
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "dist", "out", ".git", ".pytest_cache", ".hypothesis")
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(REPO / name, src / name) if src.exists() else (src.mkdir(), shutil.copy(REPO / name, src / name))
    for name in ("brdct_hil", "sim_ecu", "config", "dbc"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(root / "dist"), str(src)], root, env)
    wheel = next((root / "dist").glob("brdct_hil-*.whl"))
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], root, env)
    _run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], root, env)
    work = root / "empty"
    work.mkdir()
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return wheel, env, work


def test_wheel_carries_the_one_dbc_and_every_config(installed: tuple[Path, dict[str, str], Path]) -> None:
    wheel, _, _ = installed
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        assert zf.read("brdct_hil/_defaults/dbc/brdct_bench.dbc") == (REPO / "dbc" / "brdct_bench.dbc").read_bytes()
        for cfg in (REPO / "config").rglob("*.yaml"):
            rel = cfg.relative_to(REPO / "config").as_posix()
            assert zf.read(f"brdct_hil/_defaults/config/{rel}") == cfg.read_bytes(), rel
    assert not any(n.startswith("brdct_hil/bus/data/") for n in names)


def test_commands_work_from_an_empty_folder(installed: tuple[Path, dict[str, str], Path]) -> None:
    _, env, work = installed
    py = str(Path(env["PATH"].split(os.pathsep)[0]) / "python")
    where = _run([py, "-c", "import brdct_hil, sys; print(brdct_hil.__file__)"], work, env).stdout
    assert "site-packages" in where and str(REPO) not in where
    _run(["brdct-hil", "softhil", "--out", "sh"], work, env)
    assert (work / "sh" / "metrics.json").is_file()
    _run(["brdct-hil", "simulate", "--no-plot", "--out", "sim"], work, env)
    assert (work / "sim" / "metrics.json").is_file()
    _run(["brdct-hil", "replay", "sh/runlog.blf", "--out", "rp"], work, env)
    assert (work / "rp" / "replay_summary.json").is_file()
    _run(["brdct-hil", "dbc", "busload"], work, env)
    _run(["brdct-hil", "config", "init", "cfg"], work, env)
    (work / "cfg" / "safety.yaml").write_text((work / "cfg" / "safety.yaml").read_text())
    _run(["brdct-hil", "softhil", "--config", "cfg/softhil.yaml", "--out", "sh2"], work, env)
    assert (work / "sh2" / "trace.csv").read_bytes() == (work / "sh" / "trace.csv").read_bytes()
