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
from collections import deque
from collections.abc import Generator, Iterator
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
    """A worker: Ctrl-C is the parent's to handle; SIGTERM kills it as a signal does (the parent's SIGTERM handler,
    inherited by the fork, turned a SIGTERM to one worker into a KeyboardInterrupt that stopped the campaign)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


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
    """Rows of ``runs`` from a local process pool of ``workers`` processes, as they finish.

    When a worker dies the pool breaks and every run in flight is a suspect: each suspect is
    then run alone on a fresh one-process pool, so only the run that kills its worker is
    recorded as an error and the innocent ones give their normal rows.
    """
    pending: deque[RunInput] = deque(runs)
    while pending:
        suspects = yield from _run_pool(pending, workers)
        if suspects:
            LOG.warning("a worker process died; re-running the %d runs in flight one by one", len(suspects))
        for run in suspects:
            yield from _run_alone(run)


def _run_pool(pending: deque[RunInput], workers: int) -> Generator[dict[str, Any], None, list[RunInput]]:
    """Run ``pending`` on one pool; returns the runs in flight if the pool broke, else []."""
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)
    in_flight: dict[Future[dict[str, Any]], RunInput] = {}
    try:
        while pending or in_flight:
            while pending and len(in_flight) < 2 * workers:
                run = pending.popleft()
                in_flight[pool.submit(execute, run)] = run
            done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            for fut in done:
                if isinstance(fut.exception(), BrokenProcessPool):
                    suspects = list(in_flight.values())
                    in_flight.clear()
                    return suspects
                del in_flight[fut]
                yield fut.result()
        return []
    finally:
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=not in_flight, cancel_futures=True)
        if in_flight:
            _kill_workers(procs)


def _run_alone(run: RunInput) -> Iterator[dict[str, Any]]:
    """One run on its own fresh worker process; a second death makes it an error row."""
    with ProcessPoolExecutor(max_workers=1, initializer=_ignore_sigint) as pool:
        try:
            yield pool.submit(execute, run).result()
        except BrokenProcessPool:
            yield worker_died_row(run, f"lost {MAX_WORKER_DEATHS} workers (killed by a signal or out of memory)")


def _kill_workers(procs: list[Any]) -> None:
    """Stop a pool's processes now (Ctrl-C: the in-flight runs are dropped, resume redoes them)."""
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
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
