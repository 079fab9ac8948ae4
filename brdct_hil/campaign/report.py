"""Campaign report: ``summary.json`` (numbers) and ``report.md`` with its PNGs (pictures).

``summary.json`` keys: ``runs`` (rows in the store), ``new_runs`` (run by this call),
``errors``, ``wall_s``, ``by_law.<law>.pass_rate``, ``by_law.<law>.status.<status>``,
``by_law.<law>.bounds.<bound>`` (``pass_rate``, ``passed``, ``failed``),
``by_law.<law>.metrics.<key>`` (``n``, ``p5``, ``p50``, ``p95``, ``max``), ``worst`` (per law the
worst runs with the ``brdct-hil simulate`` command that reproduces each; its configs are written
to ``DIR/repro/<run_id>/``).
"""

from __future__ import annotations

import json
import logging
import math
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from brdct_hil.campaign.execute import STATUSES
from brdct_hil.campaign.spec import Bound, CampaignSpec, RunInput

LOG = logging.getLogger(__name__)

#: Metrics drawn as histograms and scatters (the ones a shift is judged by), when present.
PLOT_METRICS = ("rms_slip_error_rad_s", "rms_drive_torque_error_nm", "rms_tv_error_nm", "rms_d_error_n", "ip_duration_s")
#: Worst runs listed per law.
N_WORST = 5


def _numeric(rows: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    vals = [r.get(key) for r in rows]
    out = [float(v) for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))]
    return np.asarray(out, dtype=float)


def metric_stats(rows: Sequence[Mapping[str, Any]], key: str) -> dict[str, float | int | None]:
    x = _numeric(rows, key)
    if x.size == 0:
        return {"n": 0, "p5": None, "p50": None, "p95": None, "max": None}
    p5, p50, p95 = np.percentile(x, [5, 50, 95])
    return {"n": int(x.size), "p5": float(p5), "p50": float(p50), "p95": float(p95), "max": float(x.max())}


def _metric_keys(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    from brdct_hil.metrics import METRIC_KEYS

    keys = [k for k in METRIC_KEYS if k not in ("law", "diverged")]
    return [k for k in keys if any(isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool) for r in rows)]


def severity(row: Mapping[str, Any], bounds: Sequence[Bound]) -> tuple[int, float]:
    """Sort key, worst first: status rank, then the largest relative bound excess."""
    rank = STATUSES.index(row.get("status", "error")) if row.get("status") in STATUSES else 0
    excess = max((b.excess(row) for b in bounds), default=0.0)
    return (rank, -excess)


def reproduce(run: RunInput, out_dir: Path) -> str:
    """Write the run's configs under ``DIR/repro/<run_id>/`` and return the command for it."""
    d = out_dir / "repro" / run.run_id
    d.mkdir(parents=True, exist_ok=True)
    (d / "controller.yaml").write_text(yaml.safe_dump(run.controller, sort_keys=False))
    (d / "plant.yaml").write_text(yaml.safe_dump(run.plant, sort_keys=False))
    q = shlex.quote  # (a campaign name with a space broke the copied command)
    return (f"brdct-hil simulate --law {q(run.law)} --controller-config {q(str(d / 'controller.yaml'))} "
            f"--plant-config {q(str(d / 'plant.yaml'))} --out {q(str(d / 'out'))}")


def summarize(spec: CampaignSpec, rows: Sequence[Mapping[str, Any]], runs: Sequence[RunInput], *, new_runs: int, wall_s: float, out_dir: Path) -> dict[str, Any]:
    """The ``summary.json`` document (also writes the repro configs of the worst runs)."""
    by_id = {r.run_id: r for r in runs}
    keys = _metric_keys(rows)
    by_law: dict[str, Any] = {}
    worst: dict[str, list[dict[str, Any]]] = {}
    for law in spec.laws:
        lrows = [r for r in rows if r.get("law") == law]
        n = len(lrows)
        ok = sum(1 for r in lrows if r.get("status") == "ok")
        bounds = {}
        for b in spec.bounds:
            passed = sum(1 for r in lrows if r.get("status") != "error" and b.passes(r))
            bounds[b.text] = {"pass_rate": passed / n if n else None, "passed": passed, "failed": n - passed}
        by_law[law] = {
            "runs": n,
            "pass_rate": ok / n if n else None,
            "status": {s: sum(1 for r in lrows if r.get("status") == s) for s in STATUSES},
            "bounds": bounds,
            "metrics": {k: metric_stats(lrows, k) for k in keys},
        }
        bad = sorted((r for r in lrows if r.get("status") != "ok"), key=lambda r: severity(r, spec.bounds))[:N_WORST]
        worst[law] = [
            {"run_id": r["run_id"], "status": r.get("status"), "message": r.get("message"),
             "command": reproduce(by_id[r["run_id"]], out_dir) if r["run_id"] in by_id else None}
            for r in bad
        ]
    planned = len({r.run_id for r in runs})
    return {
        "name": spec.name,
        "spec": str(spec.path),
        "runs": len(rows),
        "runs_planned": planned,  # distinct runs of the spec (identical inputs are one run)
        "complete": len(rows) >= planned,  # False: interrupted or --limit; the pass rates are of the runs done
        "new_runs": new_runs,
        "errors": sum(1 for r in rows if r.get("status") == "error"),
        "wall_s": wall_s,
        "laws": list(spec.laws),
        "bounds": [b.text for b in spec.bounds],
        "grid": {k: list(v) for k, v in spec.grid.items()},
        "sampled": spec.sampled_keys,
        "by_law": by_law,
        "worst": worst,
    }


# --------------------------------------------------------------------------- pictures


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_histograms(rows: Sequence[Mapping[str, Any]], laws: Sequence[str], keys: Sequence[str], path: Path) -> Path | None:
    keys = [k for k in keys if _numeric(rows, k).size]
    if not keys:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(keys), 1, figsize=(7, 2.4 * len(keys)), squeeze=False)
    for ax, key in zip(axes[:, 0], keys):
        allv = _numeric(rows, key)
        lo, hi = float(allv.min()), float(allv.max())
        pad = max(0.02 * (hi - lo), 1e-6 * max(1.0, abs(hi)))
        bins = np.linspace(lo - pad, hi + pad, 31)
        for law in laws:
            v = _numeric([r for r in rows if r.get("law") == law], key)
            if v.size:
                ax.hist(v, bins=bins, alpha=0.55, label=f"{law} (n={v.size})")
        ax.set_xlabel(key)
        ax.set_ylabel("runs")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_scatter(rows: Sequence[Mapping[str, Any]], laws: Sequence[str], metric: str, params: Sequence[str], path: Path) -> Path | None:
    params = [p for p in params if _numeric(rows, p).size]
    if not params or not _numeric(rows, metric).size:
        return None
    plt = _plt()
    ncol = min(3, len(params))
    nrow = math.ceil(len(params) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
    for ax, p in zip(axes.flat, params):
        for law in laws:
            lr = [r for r in rows if r.get("law") == law and isinstance(r.get(metric), (int, float)) and isinstance(r.get(p), (int, float))]
            ax.scatter([r[p] for r in lr], [r[metric] for r in lr], s=6, alpha=0.6, label=law)
        ax.set_xlabel(p.removeprefix("sample.").removeprefix("grid."), fontsize=8)
        ax.set_ylabel(metric, fontsize=8)
    for ax in list(axes.flat)[len(params):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_heatmap(rows: Sequence[Mapping[str, Any]], laws: Sequence[str], grid: Mapping[str, Sequence[Any]], path: Path) -> Path | None:
    """Pass rate per grid point and law (first two grid keys; further keys are pooled)."""
    if not grid:
        return None
    plt = _plt()
    keys = list(grid)[:2]
    xs = list(grid[keys[0]])
    ys = list(grid[keys[1]]) if len(keys) > 1 else [None]
    fig, axes = plt.subplots(1, len(laws), figsize=(max(4.0, 1.1 * len(xs) + 2) * len(laws), 0.6 * len(ys) + 2.6), squeeze=False, constrained_layout=True)
    for ax, law in zip(axes[0], laws):
        rate = np.full((len(ys), len(xs)), np.nan)
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                sel = [r for r in rows if r.get("law") == law and r.get(f"grid.{keys[0]}") == xv and (yv is None or r.get(f"grid.{keys[1]}") == yv)]
                if sel:
                    rate[i, j] = sum(r.get("status") == "ok" for r in sel) / len(sel)
        im = ax.imshow(rate, vmin=0, vmax=1, cmap="RdYlGn", aspect="auto")
        for i in range(len(ys)):
            for j in range(len(xs)):
                if math.isfinite(rate[i, j]):
                    ax.text(j, i, f"{100 * rate[i, j]:.0f}%", ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(xs)), [str(x) for x in xs], fontsize=8)
        ax.set_xlabel(keys[0], fontsize=8)
        ax.set_yticks(range(len(ys)), [str(y) for y in ys] if len(keys) > 1 else [""], fontsize=8)
        if len(keys) > 1:
            ax.set_ylabel(keys[1], fontsize=8)
        ax.set_title(f"{law}: pass rate", fontsize=9)
    fig.colorbar(im, ax=list(axes[0]), shrink=0.8)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_report(spec: CampaignSpec, rows: Sequence[Mapping[str, Any]], summary: Mapping[str, Any], out_dir: Path) -> Path:
    """``report.md`` plus its PNGs; returns the report's path."""
    keys = [k for k in PLOT_METRICS if k in _metric_keys(rows)]
    params = [f"sample.{k}" for k in spec.sampled_keys] + [f"grid.{k}" for k in spec.grid]
    pics: list[tuple[str, Path | None]] = [("Metric histograms by law", plot_histograms(rows, spec.laws, keys, out_dir / "histograms.png"))]
    for m in keys[:2]:
        pics.append((f"{m} vs sampled parameters", plot_scatter(rows, spec.laws, m, params, out_dir / f"scatter_{m}.png")))
    pics.append(("Pass rate over the grid", plot_heatmap(rows, spec.laws, spec.grid, out_dir / "heatmap.png")))
    lines = [f"# Campaign `{summary['name']}`", "",
             f"{summary['runs']} runs ({summary['new_runs']} new, {summary['errors']} errors) in {summary['wall_s']:.1f} s; spec `{summary['spec']}`.", "",
             *([] if summary.get("complete", True) else
               [f"**Partial: {summary['runs']} of {summary['runs_planned']} runs done** (interrupted or `--limit`; continue with "
                "`--resume`); the pass rates below are of the runs done.", ""]),
             "## Pass rates", "", "| law | runs | pass | " + " | ".join(f"`{b}`" for b in summary["bounds"]) + " | ok / missed / diverged / error |",
             "|---|---|---|" + "---|" * len(summary["bounds"]) + "---|"]
    for law, s in summary["by_law"].items():
        rate = "-" if s["pass_rate"] is None else f"{100 * s['pass_rate']:.1f} %"
        brates = " | ".join("-" if b["pass_rate"] is None else f"{100 * b['pass_rate']:.1f} %" for b in s["bounds"].values())
        st = s["status"]
        lines.append(f"| {law} | {s['runs']} | {rate} | {brates}{' | ' if brates else ''}{st['ok']} / {st['missed']} / {st['diverged']} / {st['error']} |")
    lines += ["", "## Metrics (p5 / p50 / p95 / max)", "", "| metric | " + " | ".join(summary["by_law"]) + " |", "|---|" + "---|" * len(summary["by_law"])]
    for k in _metric_keys(rows):
        cells = []
        for s in summary["by_law"].values():
            m = s["metrics"].get(k, {})
            cells.append("-" if not m.get("n") else " / ".join(f"{m[q]:.4g}" for q in ("p5", "p50", "p95", "max")))
        lines.append(f"| `{k}` | " + " | ".join(cells) + " |")
    lines += ["", "## Worst runs", ""]
    for law, items in summary["worst"].items():
        for w in items:
            lines.append(f"- **{law}** `{w['run_id']}` {w['status']}: {w['message']}  ")
            if w["command"]:
                lines.append(f"  `{w['command']}`")
    if not any(summary["worst"].values()):
        lines.append("none: every run passed.")
    lines.append("")
    for title, pic in pics:
        if pic is not None:
            lines += [f"## {title}", "", f"![{title}]({pic.name})", ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path


def write_summary(summary: Mapping[str, Any], out_dir: Path) -> Path:
    path = out_dir / "summary.json"
    path.write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return path
