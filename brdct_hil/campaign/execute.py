"""One campaign run: a pure function of its :class:`~brdct_hil.campaign.spec.RunInput`.

It never raises: an exception inside the run becomes a row with ``status = "error"`` and the
message, so one bad sample cannot stop a campaign. Status, most severe first: ``error`` (the run
raised), ``diverged`` (the metrics say so), ``missed`` (a bound failed, or the run never shifted: failed bound
``shift_started``, as ``simulate`` says "cannot shift"), ``ok``.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import time
import traceback
from typing import Any

from brdct_hil.campaign.spec import RunInput

LOG = logging.getLogger(__name__)

#: Row columns every run has (metrics, grid and sample columns come on top).
BASE_COLUMNS = ("run_id", "index", "law", "status", "message", "failed_bounds", "wall_s", "code_version", "worker")
#: Status values, most severe first.
STATUSES = ("error", "diverged", "missed", "ok")


def classify(metrics: dict[str, Any], bounds: tuple[Any, ...]) -> tuple[str, str, list[str]]:
    """``(status, message, failed bound texts)`` of a finished run."""
    failed = [b.text for b in bounds if not b.passes(metrics)]
    if metrics.get("diverged"):
        return "diverged", "diverged", failed
    if not metrics.get("shift_started"):  # (a review: with no bound on a None metric such a run counted as ok)
        return "missed", f"no shift: {metrics.get('no_shift_reason')}", [*failed, "shift_started"]
    if failed:
        shown = []
        for b in bounds:
            if b.text in failed:
                v = metrics.get(b.metric)
                shown.append(f"{b.metric}={_fmt(v)} (bound {b.op} {b.value})")
        return "missed", "; ".join(shown), failed
    return "ok", "", failed


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else str(v)
    return str(v)


def execute(run: RunInput) -> dict[str, Any]:
    """Run one shift offline and return its row (never raises)."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {
        "run_id": run.run_id,
        "index": run.index,
        "law": run.law,
        "code_version": run.code_version,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }
    row.update({f"grid.{k}": v for k, v in run.point.items()})
    row.update({f"sample.{k}": v for k, v in run.sample.items()})
    try:
        metrics = _simulate(run)
    except Exception as exc:  # noqa: BLE001 - a failed run is a row, never a stopped campaign
        LOG.debug("run %s raised:\n%s", run.run_id, traceback.format_exc())
        first = str(exc).splitlines()[0] if str(exc) else ""
        row.update(status="error", message=f"{type(exc).__name__}: {first}"[:500], failed_bounds="")
    else:
        status, message, failed = classify(metrics, run.bounds)
        row.update(status=status, message=message, failed_bounds="; ".join(failed))
        row.update({k: v for k, v in metrics.items() if k != "law"})
    row.setdefault("scenario", run.scenario)
    row.setdefault("sensor_set", run.sensor_set)
    row["wall_s"] = time.perf_counter() - t0
    return row


def _simulate(run: RunInput) -> dict[str, Any]:
    from brdct_hil.metrics import compute_metrics
    from brdct_hil.params import ControllerConfig, from_mapping
    from brdct_hil.simulate import run_offline
    from sim_ecu.plant_params import PlantConfig

    ctrl = from_mapping(ControllerConfig, run.controller, "controller")
    plant = from_mapping(PlantConfig, run.plant, "plant")
    trace = run_offline(ctrl, plant, law=run.law)
    return compute_metrics(trace.data, ctrl, run.law, scenario=run.scenario, sensor_set=run.sensor_set)
