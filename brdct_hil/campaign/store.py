"""Campaign results that survive anything: a journal written per row, ``runs.parquet`` from it.

Every finished row is appended to ``DIR/runs.journal.jsonl`` and flushed to the disk
(``fsync``) before the next one is taken, so Ctrl-C, a killed worker or a killed campaign loses
no finished row. ``DIR/runs.parquet`` (pyarrow) is rewritten atomically (temporary file +
rename) from all rows, sorted by run index and law, every ``parquet_every_s`` and at the end.
``--resume`` reads both: a run id present in either is done.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from brdct_hil.errors import UserError

LOG = logging.getLogger(__name__)

JOURNAL = "runs.journal.jsonl"
PARQUET = "runs.parquet"


class ResultStore:
    """Rows of one campaign folder, keyed by run id."""

    def __init__(self, out_dir: Path, *, resume: bool, parquet_every_s: float = 30.0) -> None:
        self.out_dir = out_dir
        self.parquet_every_s = parquet_every_s
        self.rows: dict[str, dict[str, Any]] = {}
        self.journal_problems = 0
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"{out_dir}: cannot create the output folder: {exc.strerror or exc}") from None
        if not out_dir.is_dir():
            raise UserError(f"{out_dir}: not a folder")
        self._cut = False  # the journal's last line has no newline (a killed campaign's): set by _load
        if resume:
            self._load()
        else:
            for name in (JOURNAL, PARQUET):
                if (out_dir / name).exists():
                    raise UserError(f"{out_dir / name} exists: pass --resume to continue that campaign, or choose another --out")
        try:
            self._journal = (out_dir / JOURNAL).open("a", encoding="utf-8")
            if self._cut:  # a cut last line gets its newline first: the first new row went onto it and was lost with it
                self._journal.write("\n")
        except OSError as exc:
            raise UserError(f"{out_dir / JOURNAL}: cannot write: {exc.strerror or exc}") from None
        self._last_parquet = time.monotonic()

    # ------------------------------------------------------------------ reading
    def _load(self) -> None:
        pq_path = self.out_dir / PARQUET
        if pq_path.exists():
            bad = 0
            try:
                for row in read_parquet(pq_path):
                    if valid_row(row):
                        self.rows[row["run_id"]] = row
                    else:
                        bad += 1
            except Exception as exc:  # noqa: BLE001 - a damaged parquet is rebuilt from the journal
                LOG.warning("%s: unreadable (%s); rebuilding it from the journal", pq_path, exc)
            if bad:  # (the journal's copy of those rows, if any, still counts)
                self.journal_problems += bad
                LOG.warning("%s: %d malformed row(s) skipped (their runs run again unless the journal has them)", pq_path, bad)
        jpath = self.out_dir / JOURNAL
        if jpath.exists() or jpath.is_symlink():
            try:
                with jpath.open(encoding="utf-8", errors="replace") as fh:
                    for lineno, line in enumerate(fh, 1):
                        self._load_line(jpath, lineno, line)
                        self._cut = not line.endswith("\n")
            except OSError as exc:
                raise UserError(f"{jpath}: cannot read the journal: {exc.strerror or exc}") from None

    def _load_line(self, jpath: Path, lineno: int, line: str) -> None:
        try:
            row = json.loads(line)
        except (ValueError, RecursionError):
            row = None
        if valid_row(row):
            self.rows[row["run_id"]] = row
        else:  # the last line of a killed campaign may be cut off, a hand-edited one wrong: that run re-runs
            self.journal_problems += 1
            LOG.warning("%s:%d: incomplete or malformed row skipped (that run runs again)", jpath, lineno)

    def done_ids(self) -> set[str]:
        return set(self.rows)

    # ------------------------------------------------------------------ writing
    def add(self, row: dict[str, Any]) -> None:
        """Record one finished row (journal first, flushed to the disk)."""
        self.rows[row["run_id"]] = row
        self._journal.write(json.dumps(row, default=str) + "\n")
        self._journal.flush()
        os.fsync(self._journal.fileno())
        if time.monotonic() - self._last_parquet >= self.parquet_every_s:
            try:
                self.write_parquet()
            except OSError as exc:  # the journal has the row; the end of the campaign says it in one line
                self._last_parquet = time.monotonic()
                LOG.warning("%s: cannot write (%s); the rows are in the journal", self.out_dir / PARQUET, exc.strerror or exc)

    def write_parquet(self) -> Path:
        """Rewrite ``runs.parquet`` atomically from every row."""
        path = self.out_dir / PARQUET
        tmp = path.with_suffix(".parquet.tmp")
        write_parquet(sorted_rows(self.rows.values()), tmp)
        os.replace(tmp, path)
        self._last_parquet = time.monotonic()
        return path

    def close(self) -> None:
        self._journal.close()
        try:
            self.write_parquet()
        except OSError as exc:  # (a folder where runs.parquet should be: a traceback at the end of the campaign)
            raise UserError(f"{self.out_dir / PARQUET}: cannot write ({exc.strerror or exc}); every row is in "
                            f"{self.out_dir / JOURNAL}: fix the path and run --resume") from None


def valid_row(row: object) -> bool:
    """A stored row the campaign can use: a mapping with a non-empty ``run_id``, an integer ``index`` and a text
    ``law`` where present (a hand-edited journal row with ``"index": "3"`` stopped the sort and the summary). An
    integral float index (a parquet rewritten by pandas, float64 for a column with a null) is made an int."""
    if not isinstance(row, dict):
        return False
    rid, index, law = row.get("run_id"), row.get("index", 0), row.get("law", "")
    if isinstance(index, float) and index.is_integer() and abs(index) < 2**53:
        index = row["index"] = int(index)
    return (isinstance(rid, str) and bool(rid) and isinstance(index, int) and not isinstance(index, bool)
            and isinstance(law, str))


def sorted_rows(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    return sorted(rows, key=lambda r: (r.get("index", 0), str(r.get("law", "")), r["run_id"]))


def write_parquet(rows: list[dict[str, Any]], path: Path) -> None:
    """Rows -> Parquet; columns are the union of all rows' keys (missing = null)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns: dict[str, None] = {}
    for r in rows:
        for k in r:
            columns.setdefault(k, None)
    table = _table([{k: r.get(k) for k in columns} for r in rows], list(columns)) if rows else pa.table({})
    pq.write_table(table, path)


def _table(data: list[dict[str, Any]], columns: list[str]) -> Any:
    """The rows as a pyarrow table; a column whose values have more than one type (``true`` in one row, ``1`` in
    another: a hand-edited journal, rows of two code versions) is written as JSON text -- kept, never a crash."""
    import pyarrow as pa

    bad_types = (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError, OverflowError)
    try:
        return pa.Table.from_pylist(data)
    except bad_types:
        pass
    mixed = []
    for k in columns:
        try:
            pa.array([d[k] for d in data])
        except bad_types:
            mixed.append(k)
    LOG.warning("runs.parquet: column(s) %s hold values of more than one type; written as JSON text", ", ".join(mixed))
    for d in data:
        for k in mixed:
            if d[k] is not None:
                d[k] = json.dumps(d[k], default=str)
    return pa.Table.from_pylist(data)


def read_parquet(path: Path) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()
