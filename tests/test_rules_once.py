"""Protocol rules written once: the counter modulo (bus/e2e.py), the phase value table
(model/signals.py), the law names (params.LAWS), the log-format table (replay/reader.py)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from brdct_hil.bus import contract, e2e
from brdct_hil.cli import build_parser
from brdct_hil.control import shift
from brdct_hil.model.signals import Phase
from brdct_hil.params import LAWS
from brdct_hil.replay.reader import FORMATS

REPO = Path(__file__).resolve().parents[1]
_SOURCES = [*sorted((REPO / "brdct_hil").rglob("*.py")), *sorted((REPO / "sim_ecu").rglob("*.py")),
            *sorted((REPO / "benchmarks").rglob("*.py"))]


def _hits(pattern: str, allowed: set[str]) -> list[str]:
    rx = re.compile(pattern)
    out = []
    for path in _SOURCES:
        rel = str(path.relative_to(REPO))
        if rel in allowed:
            continue
        for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if rx.search(line):
                out.append(f"{rel}:{no}: {line.strip()}")
    return out


def test_counter_modulo_only_in_e2e() -> None:
    hits = _hits(r"%\s*16\b|\b16\s*-\s*d\b", {"brdct_hil/bus/e2e.py"})
    assert not hits, "\n".join(hits)


def test_counter_helpers() -> None:
    assert [e2e.counter_of(k) for k in (0, 15, 16, 33)] == [0, 15, 0, 1]
    assert e2e.counter_delta(0, 15) == 1 and e2e.counter_delta(3, 3) == 0 and e2e.counter_delta(2, 5) == 13
    assert e2e.next_counter(15) == 0 and e2e.COUNTER_MODULO == 16


def test_one_phase_enum_for_core_and_bus() -> None:
    assert contract.ShiftPhase is Phase and shift.Phase is Phase
    from brdct_hil.control.controller import Command, Measurement  # the old import path still works
    from brdct_hil.model import signals

    assert Command is signals.Command and Measurement is signals.Measurement


def _choices(argv0: str, option: str) -> tuple[str, ...]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    act = next(a for a in sub.choices[argv0]._actions if option in a.option_strings)
    return tuple(act.choices)


def test_law_names_and_log_formats_from_their_table() -> None:
    for command in ("simulate", "softhil", "replay"):
        assert _choices(command, "--law") == LAWS, command
    assert _choices("replay", "--format") == ("auto", *FORMATS)
    hits = _hits(r"""\(\s*["']proposed["'],\s*["']conventional["'],\s*["']none["']\s*\)""",
                 {"brdct_hil/params.py", "brdct_hil/control/composite.py", "brdct_hil/bus/interfaces.py"})
    assert not hits, "\n".join(hits)


def test_issue10_2_no_counter_modulo_by_name_or_in_the_tests() -> None:
    """``% COUNTER_MODULO`` (freshness, timing, replay stats) and ``% 16`` in the tests were the
    rule written again; they go through ``counter_of`` / ``next_counter`` / ``counter_delta``."""
    tests = sorted((REPO / "tests").rglob("*.py"))
    rx = re.compile(r"%\s*COUNTER_MODULO\b|%\s*16\b")
    hits = [f"{p.relative_to(REPO)}:{no}" for p in [*_SOURCES, *tests] if p.name != "e2e.py"
            for no, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if rx.search(line) and p != Path(__file__).resolve()]
    assert len(tests) > 30 and not hits, hits


def test_issue10_2_replay_decodes_with_the_codecs_one_compile() -> None:
    """The vectorised decoder's layout (bit shifts, masks, signs, CRC byte and data-ID prefix) is
    the one the codec compiled, not a second compile from the DBC."""
    from brdct_hil.bus.codec import BusCodec
    from brdct_hil.replay.decode import VectorDecoder

    codec = BusCodec.default()
    dec = VectorDecoder(codec)
    for name in codec.names:
        frame, lay = codec.compiled(name), dec.layout(name)
        assert (lay.crc_index, lay.crc_prefix, lay.data_id) == (frame.crc_index, frame.crc_prefix, frame.data_id)
        assert {s.name: (s.shift, s.mask, s.sign_bit, s.scale, s.offset, s.big_endian) for s in lay.signals} == {
            f.name: (f.shift, f.mask, f.sign_bit, f.scale, f.offset, f.big_endian) for f in frame.fields.values()}
        assert (lay.counter is None) == (frame.counter is None)
    source = (REPO / "brdct_hil" / "replay" / "decode.py").read_text(encoding="utf-8")
    assert "byte_order" not in source and "CRC8_INIT" not in source
