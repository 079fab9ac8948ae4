"""Damaged logs and configs through the CLI: no traceback may escape (a short run of ``benchmarks/fuzz.py``).

Each input kind gets a few dozen cases with a fixed seed, made and run exactly as the
benchmark does (:func:`run_cases`: valid seed files, then bit flips, truncation, splicing,
extreme numbers, type swaps, nesting, aliases, duplicate and unknown keys, wrong suffixes;
``brdct_hil.cli.main`` in-process, output to a temp folder). A case must end in exit 0 or in a
clean error (exit 1/2 with a message); a traceback or a non-zero exit without a message fails.

Kinds that still crash on this seed are marked ``xfail(strict=False)`` with the signatures
seen; the mark accepts only those signatures (:class:`KnownCrash`), so a new crash class fails
even there. Drop an entry of :data:`KNOWN_CRASHES` once its crash is fixed (the case then
reports XPASS). Any case
is re-created with ``python benchmarks/fuzz.py --target T --kind K --case I --seed 20261215``.
"""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("brdct_fuzz_bench", ROOT / "benchmarks" / "fuzz.py")
assert _spec is not None and _spec.loader is not None
fuzz = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fuzz  # dataclasses look their module up
_spec.loader.exec_module(fuzz)

SEED = 20261215
LOG_CASES = 25
CONFIG_CASES = 30
TIME_LIMIT_S = 30.0  # generous: a loaded CI host; a hang is a failure of its own kind, not tested here

#: (target, kind) -> crash signatures (type @ file function, line numbers dropped) seen with SEED on today's
#: code: none (the deep-YAML RecursionError of read_yaml is gone since YAML nesting is capped)
KNOWN_CRASHES: dict[tuple[str, str], tuple[str, ...]] = {}


class KnownCrash(AssertionError):
    """Only crash signatures listed in :data:`KNOWN_CRASHES` were seen (the xfail marks accept only this)."""


def _without_line(signature: str) -> str:
    return re.sub(r":\d+ ", " ", signature)


def _cases() -> list[Any]:
    out = []
    for target, kinds, n in (("logs", fuzz.LOG_KINDS, LOG_CASES), ("configs", fuzz.CONFIG_KINDS, CONFIG_CASES)):
        for kind in kinds:
            known = KNOWN_CRASHES.get((target, kind))
            marks = [pytest.mark.xfail(strict=False, raises=KnownCrash, reason=f"crashes today: {'; '.join(known)}")] if known else []
            out.append(pytest.param(target, kind, n, marks=marks, id=f"{target}-{kind}"))
    return out


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> Any:
    with fuzz.bus_guard():
        return fuzz.build_seeds(tmp_path_factory.mktemp("fuzz_seeds"))


def test_seed_files_are_valid(seeds: Any) -> None:
    """Every mutation starts from inputs that pass: the unmutated seeds give exit 0."""
    assert all(len(raws) == 2 for raws in seeds.logs.values()), "soft-HIL run log and synthetic log per format"
    for suffix, raws in seeds.logs.items():
        path = seeds.work / f"check{suffix}"
        path.write_bytes(raws[0])
        o = fuzz.run_case(["replay", str(path), "--out", str(seeds.work / "check_out"), "--no-plots"], TIME_LIMIT_S)
        assert o.result == "success", (suffix, o)


@pytest.mark.parametrize(("target", "kind", "n"), _cases())
def test_fuzz_cases_end_cleanly(seeds: Any, target: str, kind: str, n: int) -> None:
    counts = fuzz.run_cases(target, [(kind, i) for i in range(n)], SEED, TIME_LIMIT_S, seeds=seeds)[kind]
    assert counts["cases"] == n
    assert counts["success"] + counts["clean_error"] + counts["timeout"] + counts["traceback"] + counts["silent_failure"] == n
    assert counts["silent_failure"] == 0, counts.get("silent_failure_examples")
    known = KNOWN_CRASHES.get((target, kind), ())
    new = {sig: t for sig, t in counts["tracebacks"].items() if _without_line(sig) not in known}
    assert not new, "new crash signature(s): " + json.dumps(new, indent=1)  # a plain failure, even under xfail
    if counts["traceback"]:
        raise KnownCrash(json.dumps(counts["tracebacks"], indent=1))


def test_frames_target_still_clean() -> None:
    doc = fuzz.run_frames(3000, seed=1)
    assert doc["frames"] == 3000 and doc["exceptions"] == 0, doc["exception_examples"]
    assert sum(doc["statuses"].values()) == 3000


# -- crash classes the fuzz run found, as plain regression tests ---------------------------------

_DBC = ROOT / "dbc" / "brdct_bench.dbc"


def _dbc_variant(tmp_path: Path, old: str, new: str) -> Path:
    text = _DBC.read_text()
    assert old in text
    path = tmp_path / "bench.dbc"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(("old", "new"), [
    ('BA_ "GenMsgCycleTime" BO_ 128 100;', 'BA_ "GenMsgCycleTime" BO_ 128 10e999;'),
    ('BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;', 'BA_DEF_ BO_ "GenMsgCycleTime" STRING;'),
    ('BA_ "GenMsgCycleTime" BO_ 128 100;', 'BA_ "GenMsgCycleTime" BO_ 128 -5;'),
], ids=["10e999", "text-attribute", "negative"])
@pytest.mark.parametrize("command", ["busload", "replay"])
def test_issue9_review_dbc_cycle_time_not_a_sane_number_is_one_dbc_error(tmp_path, capsys, old, new, command) -> None:
    from brdct_hil import cli

    dbc = _dbc_variant(tmp_path, old, new)
    log = tmp_path / "x.log"
    log.write_text("(1.000000) vcan0 080#000000\n")
    argv = ["dbc", "busload", "--dbc", str(dbc)] if command == "busload" else ["replay", str(log), "--dbc", str(dbc), "--no-plots", "--out", str(tmp_path / "o")]
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and "GenMsgCycleTime" in err and "SUPERVISOR_REQ" in err


def test_issue9_review_bus_load_bitrate_of_401_digits_is_a_user_error() -> None:
    from brdct_hil.bus.busload import bus_load
    from brdct_hil.errors import UserError

    with pytest.raises(UserError, match="bitrate"):
        bus_load(_DBC, 10**400)
    assert bus_load(_DBC, 500_000).total_load_percent > 0


def _blf_bytes(tmp_path: Path) -> bytes:
    import can

    path = tmp_path / "ok.blf"
    with can.Logger(str(path)) as w:
        for i in range(50):
            w.on_message_received(can.Message(timestamp=1.0 + i * 1e-3, arbitration_id=0x123, data=b"\x01\x02"))
    return path.read_bytes()


@pytest.mark.parametrize("gz", [False, True], ids=["blf", "blf.gz"])
def test_issue9_review_blf_object_size_below_its_header_is_no_traceback(tmp_path, capsys, gz) -> None:
    import gzip
    import struct

    from brdct_hil import cli

    data = bytearray(_blf_bytes(tmp_path))
    struct.pack_into("<L", data, 144 + 8, 4)  # the first object's size: 4 < 16
    path = tmp_path / ("bad.blf.gz" if gz else "bad.blf")
    path.write_bytes(gzip.compress(bytes(data)) if gz else bytes(data))
    code = cli.main(["replay", str(path), "--no-plots", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err and "error:" in err


def test_issue9_review_blf_gz_with_a_huge_header_size_and_a_cut_stream(tmp_path, capsys) -> None:
    import gzip
    import struct

    from brdct_hil import cli

    data = bytearray(_blf_bytes(tmp_path))
    struct.pack_into("<L", data, 4, 1 << 20)  # file header size field: 1 MiB
    path = tmp_path / "cut.blf.gz"
    path.write_bytes(gzip.compress(bytes(data))[:-20])
    code = cli.main(["replay", str(path), "--no-plots", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code in (1, 3) and "Traceback" not in err and "error:" in err


def test_harness_lists_a_bounded_number_of_paths_of_a_shared_document() -> None:
    """A seed with aliases shares nodes: listing its key paths is exponential (9^12 here). The
    harness ran out of memory on one (seed 41); it now lists at most MAX_PATHS and still mutates."""
    import random

    shared: Any = [1, 2]
    for _ in range(12):
        shared = [shared] * 9
    doc = {"x": shared, "y": 1.0}
    assert len(fuzz._paths(doc)) == fuzz.MAX_PATHS
    name, out = fuzz._yaml_struct(random.Random(3), doc)
    assert name.startswith("struct_") and isinstance(out, dict)
