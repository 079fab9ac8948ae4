"""The scenario matrix: every file of ``config/scenarios/`` x every law, offline; JSON and a
markdown table.

Each case is ``brdct-hil simulate --scenario FILE --law LAW`` (default controller and plant
configs, the scenario applied over them, metrics of ``config/metrics.yaml``). A case whose
scenario cannot be applied (a sensor set not registered yet, say) is listed with the reason.

    python benchmarks/scenario_matrix.py [--format both|json|markdown] [--laws L,...] [--jobs N] [FILE ...]

Output on stdout: the JSON document (``{"cases": [{"scenario", "law", "metrics" | "error"}]}``),
then the markdown table (``--format`` picks one). About 1 s of CPU per run.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from brdct_hil.errors import UserError
from brdct_hil.params import CONFIG_DIR, LAWS

SCENARIO_DIR = CONFIG_DIR / "scenarios"
COLUMNS = (
    ("rms_slip_error_rad_s", "slip RMS [rad/s]", "{:.3f}"),
    ("rms_drive_torque_error_nm", "T_d RMS [N m]", "{:.2f}"),
    ("rms_tv_error_nm", "T_v err [N m]", "{:.1f}"),
    ("skill_tv", "T_v skill", "{:.2f}"),
    ("d_error_pct_of_peak", "d err [% peak]", "{:.1f}"),
    ("d_error_mean_n", "d err mean [N]", "{:+.2f}"),
    ("d_error_std_pct_of_peak", "d err std [% peak]", "{:.1f}"),
    ("post_lockup_td_p2p_nm", "T_d p2p after lock-up [N m]", "{:.1f}"),
    ("locked_up", "locked up", "{}"),
    ("diverged", "diverged", "{}"),
)


def scenario_files(paths: list[str]) -> list[Path]:
    return [Path(p) for p in paths] if paths else sorted(SCENARIO_DIR.glob("*.yaml"))


def run_case(job: tuple[str, str]) -> dict[str, Any]:
    """One ``(file, law)``: ``{"scenario", "file", "law", "metrics"}`` or ``{..., "error"}``."""
    from brdct_hil.scenario import run_scenario_offline

    path, law = job
    entry: dict[str, Any] = {"scenario": Path(path).stem, "file": str(path), "law": law}
    try:
        _, m = run_scenario_offline(path, law)
    except UserError as exc:
        entry["error"] = str(exc)
        return entry
    entry["scenario"] = m["scenario"]
    entry["metrics"] = m
    return entry


def _cell(fmt: str, v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return fmt.format(v)


def markdown(cases: list[dict[str, Any]]) -> str:
    head = "| case | law | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for c in cases:
        if "error" in c:
            why = c["error"].split(": ", 1)[-1]  # without the file name
            lines.append(f"| {c['scenario']} | {c['law']} | not run: {why} |" + " |" * (len(COLUMNS) - 1))
            continue
        m = c["metrics"]
        if not m["shift_started"]:
            lines.append(f"| {c['scenario']} | {c['law']} | no shift: {m['no_shift_reason']} |" + " |" * (len(COLUMNS) - 1))
            continue
        lines.append(f"| {c['scenario']} | {c['law']} | " + " | ".join(_cell(fmt, m[key]) for key, _, fmt in COLUMNS) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", help="scenario files (default: every config/scenarios/*.yaml)")
    ap.add_argument("--laws", default=",".join(LAWS), help=f"comma-separated laws (default {','.join(LAWS)})")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--format", choices=("both", "json", "markdown"), default="both")
    args = ap.parse_args(argv)
    laws = [law for law in args.laws.split(",") if law]
    unknown = [law for law in laws if law not in LAWS]
    if unknown:
        print(f"scenario_matrix: unknown law {unknown[0]!r} (known: {', '.join(LAWS)})", file=sys.stderr)
        return 2
    jobs = [(str(f), law) for f in scenario_files(args.files) for law in laws]
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            cases = list(pool.map(run_case, jobs))
    else:
        cases = [run_case(j) for j in jobs]
    if args.format in ("both", "json"):
        print(json.dumps({"laws": laws, "cases": cases}, indent=1, allow_nan=False))
    if args.format in ("both", "markdown"):
        print(markdown(cases))
    return 0


if __name__ == "__main__":
    sys.exit(main())
