"""``brdct-hil campaign SPEC``: many offline shifts over operating points and plant uncertainty.

Spec, expansion and validation: :mod:`.spec`; one run: :mod:`.execute`; where runs execute
(process pool or Dask): :mod:`.runners`; the results store: :mod:`.store`; the report:
:mod:`.report`. Exit codes: 0 campaign complete (with ``--check``: and every run ok), 1 with
``--check`` when a run is not ok, 2 bad spec or options (before any run starts), 130 on Ctrl-C
(finished rows kept; ``--resume`` continues).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from brdct_hil.outdir import out_dir_arg

#: A spec with more runs shows a bar while its runs are expanded (and validated).
_EXPAND_BAR_RUNS = 2000

LOG = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "campaign",
        help="run a test campaign (grid x Monte-Carlo x laws) on a process pool or a Dask cluster",
        description="Run every shift of a campaign spec, store one row per run in DIR/runs.parquet, "
        "and write DIR/summary.json and DIR/report.md. Interrupted campaigns continue with --resume.",
    )
    p.add_argument("spec", type=Path, help="campaign spec YAML (e.g. config/campaigns/montecarlo.yaml)")
    p.add_argument("--out", type=out_dir_arg, default=None, help="output folder (default out/campaign/<spec name>)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="Dask scheduler, tcp://HOST:PORT (extra [cluster])")
    p.add_argument("--resume", action="store_true", help="skip runs already in DIR (same run id)")
    p.add_argument("--limit", type=int, default=None, help="run at most this many pending runs (a quick look)")
    p.add_argument("--check", action="store_true", help="exit 1 unless every run is ok")
    p.add_argument("--no-plots", action="store_true", help="skip the report's PNGs")
    p.set_defaults(func=_campaign)


def _campaign(args: argparse.Namespace) -> int:
    from brdct_hil.errors import UserError

    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise UserError(f"--workers {args.workers}: must be in 1..1024")
    if args.limit is not None and args.limit < 0:
        raise UserError(f"--limit {args.limit}: must be >= 0")
    if args.scheduler is not None and args.workers is not None:
        raise UserError("--workers is for the local pool; a Dask cluster has its own workers")
    term = _Sigterm()
    with term.as_interrupt():  # from the start: a SIGTERM while a large spec expands is a 143 with its line too
        try:
            return _run_campaign(args, term)
        except KeyboardInterrupt:
            if not term.received:
                raise
    print("campaign: terminated (SIGTERM) before its runs started; nothing was run", file=sys.stderr)
    return 143


def _run_campaign(args: argparse.Namespace, term: _Sigterm) -> int:
    from brdct_hil.campaign.spec import expand, load_spec
    from brdct_hil.campaign.store import ResultStore

    spec = load_spec(args.spec)
    out: Path = args.out or Path("out/campaign") / spec.name
    known = _folder_spec(out) if args.resume else None
    if known is not None and known != spec.name:  # (before expanding: a spec at the cap takes minutes)
        from brdct_hil.errors import UserError

        raise UserError(f"{out} holds campaign {known!r}; --resume with spec {spec.name!r} ({spec.path}) would mix "
                        "two campaigns in one runs.parquet: choose another --out")
    if spec.n_runs() > _EXPAND_BAR_RUNS:  # (validating every run's configs takes ~3 ms each)
        bar = _progress(spec.n_runs(), "expanding")
        try:
            runs = expand(spec, progress=bar.update)
        finally:
            bar.close()
    else:
        runs = expand(spec)
    client = None
    if args.scheduler is not None:
        from brdct_hil.campaign.runners import connect_dask

        client = connect_dask(args.scheduler)
    store = ResultStore(out, resume=args.resume)  # (refuses a started folder without --resume)
    done = store.done_ids()
    foreign = len(done - {r.run_id for r in runs})
    if foreign:  # (the spec was edited since, or another spec of the same name): kept, never counted
        print(f"campaign {spec.name}: {foreign} row(s) in {out} are not runs of this spec (an edited spec?): kept in "
              f"{out / 'runs.parquet'}, left out of the summary", file=sys.stderr)
    if not foreign:  # a new folder, or one whose every row is this spec's (an older version's folder)
        _write_folder_spec(out, spec)
    pending = [r for r in runs if r.run_id not in done]
    # one run per id (identical inputs are one run)
    seen: set[str] = set()
    pending = [r for r in pending if not (r.run_id in seen or seen.add(r.run_id))]
    n_done = len(runs) - len(pending)
    limited = f" (--limit {args.limit} of {len(pending)})" if args.limit is not None and args.limit < len(pending) else ""
    if args.limit is not None:
        pending = pending[: args.limit]
    print(f"campaign {spec.name}: {len(runs)} runs, {n_done} already done, {len(pending)} to run{limited}"
          + (f" on {args.scheduler}" if client else ""), file=sys.stderr)
    t0 = time.perf_counter()
    new_runs, interrupted = _drive(pending, store, args, client)
    term.writing = True  # from here a SIGTERM is only noted: the results are written
    wall_s = time.perf_counter() - t0
    store.close()
    if client is not None:
        client.close()
    code = _finish(spec, store, runs, out, new_runs=new_runs, wall_s=wall_s, plots=not args.no_plots)
    if interrupted or term.received:
        how = "terminated (SIGTERM)" if term.received else "interrupted"
        print(f"campaign {spec.name}: {how} after {new_runs} new runs; continue with --resume", file=sys.stderr)
        return 143 if term.received else 130
    return code if args.check else 0


_FOLDER_SPEC = "campaign.json"


def _folder_spec(out: Path) -> str | None:
    """The spec name ``DIR/campaign.json`` gives a campaign folder (``--resume`` with another spec's is refused: its
    rows went into the same runs.parquet, two campaigns in one table); None without one (a new folder, an older
    version's) or when it is unreadable (said once; never overwritten then)."""
    import json

    path = out / _FOLDER_SPEC
    if not path.exists() and not path.is_symlink():
        return None
    try:
        name = json.loads(path.read_text(encoding="utf-8")).get("name")
    except (OSError, ValueError, AttributeError, RecursionError, TypeError):
        name = None
    if not isinstance(name, str):
        LOG.warning("%s: unreadable or without a name: the folder's spec is not checked", path)
        return None
    return name


def _write_folder_spec(out: Path, spec: Any) -> None:
    """Write ``DIR/campaign.json`` when there is none (never through a symlink, never over an unreadable one)."""
    import json

    path = out / _FOLDER_SPEC
    if path.exists() or path.is_symlink():
        return
    try:
        with path.open("x", encoding="utf-8") as fh:
            fh.write(json.dumps({"name": spec.name, "spec": str(spec.path)}, indent=2) + "\n")
    except OSError as exc:
        LOG.warning("%s: cannot write (%s): --resume cannot check the spec of this folder", path, exc.strerror or exc)


class _Sigterm:
    """SIGTERM (``kill``, a batch system's time limit) ends the campaign as Ctrl-C does: the runs in flight are
    dropped, the finished rows kept, ``runs.parquet``, ``summary.json`` and the report written (it used to end the
    process at once, the journal alone left). While the runs go on the first SIGTERM interrupts them; once the
    results are being written (``writing``) any SIGTERM is only noted. Exit 143. Main thread only."""

    def __init__(self) -> None:
        self.received = 0
        self.writing = False

    def _handler(self, signum: int, frame: Any) -> None:
        self.received += 1
        if self.received == 1 and not self.writing:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def as_interrupt(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = signal.signal(signal.SIGTERM, self._handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGTERM, previous)


def _drive(pending: list[Any], store: Any, args: argparse.Namespace, client: Any) -> tuple[int, bool]:
    """Run ``pending`` and store each row as it arrives; ``(rows stored, interrupted)``."""
    from brdct_hil.campaign.runners import default_workers, run_dask, run_local

    if not pending:
        return 0, False
    rows = run_dask(pending, client) if client is not None else run_local(pending, args.workers or default_workers())
    bar = _progress(len(pending))
    n = 0
    try:
        for row in rows:
            store.add(row)
            n += 1
            bar.update(1)
            if row.get("status") != "ok":
                bar.write(f"  {row.get('status'):8s} {row['run_id']} law={row.get('law')} #{row.get('index')}: {row.get('message')}", file=sys.stderr)
    except KeyboardInterrupt:
        rows.close()
        return n, True
    finally:
        bar.close()
    return n, False


def _progress(total: int, desc: str | None = None) -> Any:
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return _PlainProgress(total)
    return tqdm(total=total, desc=desc, unit="run", file=sys.stderr, smoothing=0.05, dynamic_ncols=True)


class _PlainProgress:
    """Fallback progress: a line every 10 %."""

    def __init__(self, total: int) -> None:
        self.total, self.n = total, 0

    def update(self, k: int) -> None:
        self.n += k
        if self.total and self.n * 10 // self.total != (self.n - k) * 10 // self.total:
            print(f"  {self.n}/{self.total} runs", file=sys.stderr)

    def write(self, text: str, file: Any = None) -> None:
        print(text, file=file or sys.stderr)

    def close(self) -> None:
        pass


def _finish(spec: Any, store: Any, runs: list[Any], out: Path, *, new_runs: int, wall_s: float, plots: bool) -> int:
    """Summary, report and the one-line result per law; 1 if any run of the spec is not ok."""
    from brdct_hil.campaign.report import summarize, write_report, write_summary
    from brdct_hil.campaign.store import sorted_rows

    ids = {r.run_id for r in runs}
    rows = [r for r in sorted_rows(store.rows.values()) if r["run_id"] in ids]
    summary = summarize(spec, rows, runs, new_runs=new_runs, wall_s=wall_s, out_dir=out)
    write_summary(summary, out)
    if plots:
        write_report(spec, rows, summary, out)
    for law, s in summary["by_law"].items():
        rate = "-" if s["pass_rate"] is None else f"{100 * s['pass_rate']:.1f} %"
        st = s["status"]
        print(f"{law:13s} {s['runs']:6d} runs  pass {rate:>7s}  (ok {st['ok']}, missed {st['missed']}, diverged {st['diverged']}, error {st['error']})")
    print(f"wrote {out / 'runs.parquet'}, {out / 'summary.json'}" + (f", {out / 'report.md'}" if plots else ""))
    complete = summary["complete"]
    if not complete:
        print(f"campaign {spec.name}: partial: {summary['runs']} of {summary['runs_planned']} runs done; the pass rates "
              f"are of those (continue with --resume)", file=sys.stderr)
    return 0 if complete and all(r.get("status") == "ok" for r in rows) else 1
