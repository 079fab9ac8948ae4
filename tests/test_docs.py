"""Docstrings: numpydoc sections on the public numerical API, and nothing a reader of the repo
cannot follow (no issue numbers, no sections of a design note that is not in the repo)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from brdct_hil.control import composite, design, loopshaping

REPO = Path(__file__).resolve().parents[1]

NUMERICAL_API = [
    loopshaping.ncfsyn,
    loopshaping.loopshape,
    loopshaping.integral_weight,
    loopshaping.discretize,
    design.design_feedback,
    design.powertrain_plant,
    design.disturbance_sensitivity,
    composite.CompensationGain,
    composite.CompensationGain.evaluate,
    composite.CompensationGain.__call__,
    composite.reference_feedforward,
]


def _sections(doc: str) -> set[str]:
    lines = [ln.strip() for ln in doc.splitlines()]
    return {a for a, b in zip(lines, lines[1:]) if b and set(b) == {"-"} and len(b) == len(a)}


@pytest.mark.parametrize("obj", NUMERICAL_API, ids=lambda o: o.__qualname__)
def test_numerical_api_has_numpydoc_sections(obj) -> None:  # type: ignore[no-untyped-def]
    sections = _sections(obj.__doc__ or "")
    assert "Parameters" in sections, sections
    assert "Raises" in sections or obj is design.powertrain_plant, sections  # the one that cannot fail
    assert "Returns" in sections or isinstance(obj, type), sections
    if "References" in sections:
        refs = (obj.__doc__ or "").split("References", 1)[1]
        assert re.search(r"eq\. \d", refs) or "[SP05]" in refs, refs  # the paper's equation (or the textbook)
    assert "eq. " in (obj.__doc__ or ""), "names the paper's equation"


_REFS = re.compile(r"(?i:\bissue\s+\d)|\bDESIGN\b(\.md)?(\s+section)?\s*\d|DESIGN(\.md)? section|\bDESIGN:")


def _shipped_text_files() -> list[Path]:
    files = [*sorted((REPO / "brdct_hil").rglob("*.py")), *sorted((REPO / "sim_ecu").rglob("*.py"))]
    return files + sorted((REPO / "config").rglob("*.yaml"))


def test_no_issue_numbers_or_design_sections_in_code_and_configs() -> None:
    hits = []
    for path in _shipped_text_files():
        for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if _REFS.search(line):
                hits.append(f"{path.relative_to(REPO)}:{no}: {line.strip()}")
    assert not hits, "\n".join(hits)
