"""Where campaign runs execute: a local process pool (default) or a Dask distributed cluster.

Both take the pending :class:`~brdct_hil.campaign.spec.RunInput` list and yield finished rows as
they complete; the caller stores each one at once. Runs share no state. A run that raises is a
row (see :mod:`brdct_hil.campaign.execute`); a worker process that dies is retried once on a new
worker, and a run whose worker dies twice is recorded as an ``error`` row. Ctrl-C in the
campaign process is not seen by the workers (they ignore SIGINT); the caller stops taking rows,
the runs in flight are dropped and run again on ``--resume``.
"""

from __future__ import annotations

import logging
import os
import signal
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from brdct_hil.campaign.execute import execute
from brdct_hil.campaign.spec import RunInput
from brdct_hil.errors import UserError

LOG = logging.getLogger(__name__)

#: How often a run may lose its worker before it is recorded as an error.
MAX_WORKER_DEATHS = 2


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def worker_died_row(run: RunInput, why: str) -> dict[str, Any]:
    """The row of a run whose worker process died under it."""
    return {
        "run_id": run.run_id, "index": run.index, "law": run.law, "status": "error",
        "message": f"worker process died: {why}", "failed_bounds": "", "wall_s": None,
        "code_version": run.code_version, "worker": "",
        **{f"grid.{k}": v for k, v in run.point.items()}, **{f"sample.{k}": v for k, v in run.sample.items()},
    }


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_local(runs: list[RunInput], workers: int) -> Iterator[dict[str, Any]]:
    """Rows of ``runs`` from a local process pool of ``workers`` processes, as they finish."""
    pending = list(reversed(runs))
    deaths: dict[str, int] = {}
    while pending:
        pool = ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)
        in_flight: dict[Future[dict[str, Any]], RunInput] = {}
        broken = False
        try:
            while (pending or in_flight) and not broken:
                while pending and len(in_flight) < 2 * workers:
                    run = pending.pop()
                    in_flight[pool.submit(execute, run)] = run
                done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for fut in done:
                    run = in_flight.pop(fut)
                    try:
                        yield fut.result()
                    except BrokenProcessPool:
                        broken = True
                        deaths[run.run_id] = deaths.get(run.run_id, 0) + 1
                        if deaths[run.run_id] >= MAX_WORKER_DEATHS:
                            yield worker_died_row(run, f"lost {MAX_WORKER_DEATHS} workers")
                        else:
                            pending.append(run)
            if broken:
                LOG.warning("a worker process died; restarting the pool (%d runs left)", len(pending) + len(in_flight))
                for fut, run in in_flight.items():
                    # these were in flight on the broken pool: charge them one death each
                    deaths[run.run_id] = deaths.get(run.run_id, 0) + 1
                    if deaths[run.run_id] >= MAX_WORKER_DEATHS:
                        yield worker_died_row(run, f"lost {MAX_WORKER_DEATHS} workers")
                    else:
                        pending.append(run)
        finally:
            pool.shutdown(wait=not broken and not in_flight, cancel_futures=True)
            if in_flight and not broken:
                _kill_workers(pool)


def _kill_workers(pool: ProcessPoolExecutor) -> None:
    """Stop the pool's processes now (Ctrl-C: the in-flight runs are dropped, resume redoes them)."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        if proc.is_alive():
            proc.terminate()
    for proc in list(getattr(pool, "_processes", {}).values()):
        proc.join(timeout=5)


def connect_dask(address: str, timeout_s: float = 10.0) -> Any:
    """A ``dask.distributed.Client`` for ``address`` (tcp://HOST:PORT); UserError if unreachable."""
    try:
        from distributed import Client
    except ImportError:
        raise UserError("--scheduler needs dask.distributed: pip install 'brdct-hil[cluster]'") from None
    if "://" not in address:
        raise UserError(f"--scheduler {address!r}: expected tcp://HOST:PORT")
    try:
        return Client(address, timeout=timeout_s)
    except (OSError, TimeoutError) as exc:
        raise UserError(f"--scheduler {address}: cannot connect within {timeout_s:g} s ({exc})") from None
    except ValueError as exc:
        raise UserError(f"--scheduler {address!r}: {exc}") from None


def run_dask(runs: list[RunInput], client: Any) -> Iterator[dict[str, Any]]:
    """Rows of ``runs`` from a Dask cluster, as they finish (one task per run, key = run id)."""
    from distributed import as_completed

    futures = {client.submit(execute, run, key=f"brdct-run-{run.run_id}", pure=False, retries=MAX_WORKER_DEATHS - 1): run for run in runs}
    try:
        for fut in as_completed(futures):
            run = futures[fut]
            try:
                yield fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker and friends: the run's row says so
                yield worker_died_row(run, f"{type(exc).__name__}: {exc}")
    finally:
        client.cancel([f for f in futures if not f.done()])
