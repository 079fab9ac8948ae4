"""One streaming pass over a log: read -> decode -> statistics, signals, re-run, bus replay.

Every consumer works chunk by chunk (``chunk_size`` frames, 65536 by default), so memory
is bounded whatever the log size: statistics are running sums and a fixed histogram, the
signal files are appended per chunk, the plots keep decimated series of bounded length,
the re-run keeps only the latest frame of each kind.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from brdct_hil.bus.codec import BusCodec, default_dbc_path, frame_key
from brdct_hil.errors import UserError, shown
from brdct_hil.outdir import prepare_out_dir
from brdct_hil.replay.decode import VectorDecoder
from brdct_hil.bus.measure import COMMAND_FRAME
from brdct_hil.replay.reader import Problems, ReadFailure, Timeline, open_source
from brdct_hil.replay.stats import StatsCollector

LOG = logging.getLogger(__name__)

__all__ = ["EXIT_INCOMPLETE", "EXIT_OK", "EXIT_RERUN_FAILED", "EXIT_TRUNCATED", "ReplayOptions", "run_replay"]

EXIT_OK = 0
EXIT_INCOMPLETE = 1  # the log could not be read to its end (summary still written)
EXIT_TRUNCATED = 3  # the log ends early: cut, or its writer never closed it (crash); all before was read
EXIT_RERUN_FAILED = 4  # the controller re-run raised: counted as divergence (rerun.controller_error says where)
SUMMARY_NAME = "replay_summary.json"


@dataclass
class ReplayOptions:
    log: Path
    dbc: Path | None = None
    config: Path | None = None
    safety: Path | None = None
    out: Path | None = None
    filters: list[str] = field(default_factory=list)
    fmt: str | None = None
    law: str | None = None
    rerun: bool = True
    time_base: str = "cycle"
    onto_bus: str | None = None
    speed: float = 1.0
    allow_commands: bool = False
    parquet: bool = True
    plots: bool = True
    chunk_size: int = 65536
    progress: bool | None = None  # None: only when stderr is a terminal


class _Progress:
    """A one-line progress bar on stderr (only on a terminal)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total = max(total, 1)
        self.enabled = enabled
        self.t0 = time.monotonic()
        self.last = 0.0

    def update(self, pos: int, frames: int, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self.last < 0.2:
            return
        self.last = now
        frac = min(1.0, pos / self.total)
        width = 28
        done = int(frac * width)
        rate = frames / max(now - self.t0, 1e-9)
        sys.stderr.write(f"\rreplay {frac * 100:5.1f}% |{'#' * done}{'.' * (width - done)}| "
                         f"{frames:,} frames {rate / 1e3:,.0f} k/s ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _resolve_filters(names: list[str], decoder: VectorDecoder) -> tuple[set[str] | None, np.ndarray | None]:
    """Frame names (or IDs like 0x110) -> (DBC frame names, sorted keys for the bus filter)."""
    if not names:
        return None, None
    frames: set[str] = set()
    keys: list[int] = []
    by_lower = {n.lower(): n for n in decoder.layouts}
    for raw in names:
        item = raw.strip()
        name = by_lower.get(item.lower())
        if name is not None:
            frames.add(name)
            keys.append(decoder.layouts[name].key)
            continue
        try:
            ident = int(item, 16) if item.lower().startswith("0x") else None
        except ValueError:
            ident = None
        if ident is None:
            raise UserError(f"--filter {raw!r}: no such frame in the DBC (frames: {', '.join(decoder.layouts)}; or give an ID as 0x...)")
        if ident > 0x1FFFFFFF:
            raise UserError(f"--filter {raw!r}: a CAN ID has at most 29 bits (0x1FFFFFFF)")
        keys.extend((frame_key(ident, False), frame_key(ident, True)))  # an ID number: both ID formats
        named = [lay.name for lay in decoder.layouts.values() if lay.frame_id == ident]
        frames.update(named)
        if not named:  # (a review: 0x999 wrote no signal file and said nothing)
            LOG.warning("--filter %s: no DBC frame has ID 0x%X; it selects raw frames (--onto-bus, statistics), no signals "
                        "are decoded for it", raw, ident)
    return frames, np.array(sorted(set(keys)), dtype=np.uint64)


def _clean(obj: Any) -> Any:
    """JSON-safe: inf/nan -> None (strict JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return _clean(float(obj))
    return obj


@dataclass(frozen=True)
class RerunSetup:
    """What the controller re-run needs from the run's configs (as the service loaded them)."""

    ctrl: Any  # ControllerConfig (the law applied)
    safety: Any  # SafetyParams
    e2e: Any  # RxOptions: the node config's rx section
    source: str  # where they came from (for the summary)
    safety_source: str = "config/safety.yaml"

    def describe(self) -> dict[str, Any]:
        """The re-run's configuration, for ``rerun.config`` in the summary."""
        e2e = self.e2e
        return {"source": self.source, "safety": self.safety_source, "law": self.ctrl.law,
                "rx": {"timeout_factor": e2e.timeout_factor, "max_delta_counter": e2e.max_delta_counter,
                       "bad_counter_limit": e2e.bad_counter_limit}}


def _is_node_config(data: Any) -> bool:
    """A node config (``controller:`` names a file) rather than a controller YAML (``powertrain:`` inline)."""
    return isinstance(data, dict) and "controller" in data and "powertrain" not in data


def _config_dbc(path: Path | None) -> Path | None:
    """The DBC a node config names (``dbc:``; None: none named, or ``path`` is a controller YAML or None). A run
    folder's ``softhil_config.yaml`` names the run's own copy: replayed with the shipped DBC instead, a run on an
    edited DBC showed every frame as a bad CRC (a review)."""
    if path is None:
        return None
    from brdct_hil.bus.interfaces import load_node_config
    from brdct_hil.params import read_yaml

    data = read_yaml(path)
    if not _is_node_config(data) or data.get("dbc") is None:
        return None
    named = load_node_config(path).path("dbc")
    return Path(named) if named is not None else None


def load_rerun_config(path: Path | None, law: str | None = None, safety: Path | None = None) -> RerunSetup:
    """Configs of the re-run: a node config (``config/softhil.yaml``, ``config/bench.yaml``,
    ``DIR/softhil_config.yaml`` of a run; default the shipped ``config/softhil.yaml``) gives the
    controller file, the law, the safety file and the E2E/freshness rules (``rx``) exactly as the
    service reads them; a controller YAML gives the controller, with the shipped safety file and
    the default ``rx`` rules. ``law`` and ``safety`` override."""
    from dataclasses import replace

    from brdct_hil.bus.interfaces import RxOptions, load_node_config
    from brdct_hil.params import CONFIG_DIR, LAWS, load_controller, read_yaml
    from brdct_hil.safety.config import load_safety

    if law is not None and law not in LAWS:
        raise UserError(f"--law {law!r}: must be one of {', '.join(LAWS)}")
    node_path = CONFIG_DIR / "softhil.yaml" if path is None else path
    data = read_yaml(node_path)
    if _is_node_config(data):
        node = load_node_config(node_path)
        cfg = load_controller(node.controller)
        chosen, e2e = law or node.law, node.rx
        safety_path = safety or node.path("safety")
    else:
        cfg, chosen, e2e, safety_path = load_controller(node_path), law, RxOptions(), safety
    if chosen is not None:
        if chosen not in LAWS:
            raise UserError(f"law {chosen!r}: must be one of {', '.join(LAWS)}")
        cfg = replace(cfg, law=chosen)
    return RerunSetup(cfg, load_safety(safety_path), e2e, str(node_path),
                      str(safety_path) if safety_path is not None else str(CONFIG_DIR / "safety.yaml"))


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_clean(summary), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _no_frame_reason(source: Any, problems: Problems) -> str:
    """Why a log that was read without a single CAN frame in it is an error."""
    if source.size == 0:
        return "empty file: no CAN frame in it"
    bad = sum(problems.counts.values())
    kind = {"log": "candump -L", "db": "SQLite"}.get(source.name, source.name.upper())
    return (f"no CAN frame in the log ({bad:,} unreadable {source.unit}s, {source.ignored_objects:,} non-frame "
            f"{source.unit}s): is it really in {kind} format? (the format comes from the suffix; see --format)")


def _sinks(opts: ReplayOptions, codec: BusCodec, decoder: VectorDecoder, names: set[str] | None,
           keys: Any, notes: list[str]) -> tuple[Any, Any, Any, Any]:
    """What each chunk feeds: the controller re-run, the signal writer, the plot series, the bus."""
    out = opts.out
    if out is not None:
        prepare_out_dir(out)

    rerun = None
    do_rerun = opts.rerun and not opts.onto_bus
    if opts.rerun and opts.onto_bus:
        notes.append("re-run skipped: --onto-bus replays frames only (run again without --onto-bus to re-run)")
    if do_rerun:
        from brdct_hil.replay.rerun import RerunEngine

        setup = load_rerun_config(opts.config, opts.law, opts.safety)
        rerun = RerunEngine(codec, setup.ctrl, time_base=opts.time_base, csv_path=out / "rerun.csv" if out else None,
                            safety=setup.safety, e2e=setup.e2e)
        rerun.config = setup.describe()

    writer = plots = None
    if out is not None:
        from brdct_hil.replay.outputs import PlotSeries, SignalWriter

        writer = SignalWriter(out / "signals", decoder.layouts, names, parquet=opts.parquet)
        if opts.plots:
            plots = PlotSeries()

    replayer = None
    if opts.onto_bus:
        from brdct_hil.replay.onto_bus import BusReplayer, open_bus

        replayer = BusReplayer(
            open_bus(opts.onto_bus), speed=opts.speed, allowed=keys,
            command_key=decoder.layouts[COMMAND_FRAME].key if COMMAND_FRAME in decoder.layouts else None,
            allow_commands=opts.allow_commands,
        )
    return rerun, writer, plots, replayer


def _close_outputs(opts: ReplayOptions, rerun: Any, writer: Any, plots: Any, notes: list[str]) -> dict[str, Any]:
    """Finish the re-run, close the signal files, draw the plots; the files written (notes appended)."""
    out = opts.out
    files: dict[str, Any] = {}
    if rerun is not None:
        rerun.finish()
        if rerun.controller_error:
            notes.append(f"re-run stopped: controller raised at {rerun.controller_error} (counted as divergence)")
        if rerun.controller_fault:
            notes.append(f"re-run: controller core fault at {rerun.controller_fault}")
        if rerun.realtime_log:
            notes.append("re-run: a realtime log (CtrlMode armed): the service ran on its own clock, so no CTRL_CMD answers a "
                         "sensor set and nothing is compared; the re-run steps the controller on each complete set for its "
                         "internals (rerun.csv), and judges freshness only when a set completes")
        elif rerun.lockstep_log and opts.time_base == "log":
            notes.append("re-run: --time-base log on a lockstep log: the service judged freshness and stepped its core in "
                         "cycle time (k * sample time); use --time-base cycle to reproduce it")
        if rerun.stopped:
            notes.append(f"re-run stopped comparing: {rerun.stopped}")
        if rerun.steps == 0:
            notes.append("re-run: no complete sensor set (BENCH_SPEED + BENCH_ACTUATOR + BENCH_TORQUE with one counter, after a BENCH_STATUS)")
        if out is not None:
            files["rerun_csv"] = str(out / "rerun.csv")
    if writer is not None:
        files["signals"] = writer.close()
        if writer.parquet_note:
            notes.append(writer.parquet_note)
    if plots is not None and out is not None:
        from brdct_hil.replay.outputs import make_plots

        try:
            pfiles, note = make_plots(out, plots, rerun.series if rerun is not None else None, opts.log.name)
        except Exception as exc:  # noqa: BLE001 - a plotting problem must not lose the summary
            pfiles, note = [], f"plots failed: {type(exc).__name__}: {exc}"
        files["plots"] = pfiles
        if note:
            notes.append(note)
    return files


def run_replay(opts: ReplayOptions) -> tuple[dict[str, Any], int]:
    """Replay ``opts.log``; returns (summary, exit code). UserError for bad options/inputs."""
    if opts.chunk_size < 1:
        raise UserError("chunk size must be >= 1")
    if not (opts.speed >= 0 and math.isfinite(opts.speed)):
        raise UserError(f"--speed {opts.speed}: must be a finite number >= 0 (0 = as fast as possible)")
    dbc = opts.dbc if opts.dbc is not None else _config_dbc(opts.config)
    codec = BusCodec(dbc) if dbc is not None else BusCodec(default_dbc_path())
    decoder = VectorDecoder(codec)
    problems = Problems()
    source = open_source(opts.log, opts.fmt, problems)
    LOG.info("%s: read as %s%s, DBC %s", opts.log, source.name, ".gz" if source.gz else "", codec.path)
    names, keys = _resolve_filters(opts.filters, decoder)
    if opts.onto_bus and names and COMMAND_FRAME in names and not opts.allow_commands:
        raise UserError(f"--filter {COMMAND_FRAME} replays controller commands onto the bus; add --allow-commands if that is really wanted")
    notes: list[str] = []
    cycle = {}
    for name in decoder.layouts:
        ms = codec.message(name).cycle_time
        cycle[name] = ms / 1000.0 if ms else None
    stats = StatsCollector(decoder.layouts, cycle, source.unit, problems)
    timeline = Timeline(problems, source.unit)

    out = opts.out
    if out is not None:
        prepare_out_dir(out)  # a file, a path under a file or an unwritable folder: one line, before the read

    rerun, writer, plots, replayer = _sinks(opts, codec, decoder, names, keys, notes)

    progress = _Progress(source.size, sys.stderr.isatty() if opts.progress is None else opts.progress)
    fatal: str | None = None
    truncated = False
    interrupted = False
    t_start = time.perf_counter()
    chunk_size = min(opts.chunk_size, 1024) if replayer is not None else opts.chunk_size
    try:
        for chunk in source.chunks(chunk_size):
            timeline.apply(chunk)  # finite, never backwards; bad timestamps counted
            dec = decoder.decode(chunk)
            stats.update(dec)
            if writer is not None:
                writer.write(dec)
            if plots is not None:
                plots.extend(dec)
            if rerun is not None:
                rerun.feed(dec)
            if replayer is not None:
                replayer.send_chunk(dec)
            progress.update(source.position(), stats.frames)
            del chunk, dec  # not alive while the reader builds the next chunk: memory stays one chunk
    except ReadFailure as exc:
        fatal = str(exc)
        truncated = exc.truncated
    except KeyboardInterrupt:
        interrupted = True
        fatal = "interrupted"
    except OSError as exc:  # writing outputs (disk full, ...) or reading
        fatal = f"I/O error: {exc.strerror or exc}"
    finally:
        progress.update(source.position(), stats.frames, force=True)
        progress.close()
        source.close()
        if replayer is not None:
            replayer.close()
    elapsed = time.perf_counter() - t_start

    notes.extend(source.notes)
    if fatal is None and source.corrupt is not None:
        fatal = f"corrupt: {source.corrupt}"
    elif fatal is None and source.truncated is not None:
        fatal, truncated = f"truncated: {source.truncated}", True
    if stats.frames == 0 and not interrupted and (fatal is None or truncated) and source.truncated is None:
        fatal, truncated = _no_frame_reason(source, problems), False
    files = _close_outputs(opts, rerun, writer, plots, notes)

    garbled = problems.counts.get("garbled", 0)
    rejected = dict(stats.rejected)
    if garbled:
        rejected["garbled"] = garbled
    rr = rerun.summary() if rerun is not None else None
    first = rr["first_divergence"] if rr else None
    summary: dict[str, Any] = {
        "log": str(opts.log),
        "format": source.name + (".gz" if source.gz else ""),
        "record_unit": source.unit,
        "dbc": str(codec.path),
        "complete": fatal is None,
        "truncated": truncated,
        "error": fatal,
        "frames": stats.frames + garbled,
        "decoded": stats.decoded,
        "rejected": rejected,
        "unknown_ids": dict(sorted(stats.unknown_ids.items())),
        "command_rms_diff": rerun.rms() if rerun is not None else None,
        "command_max_abs_diff": rerun.max_abs() if rerun is not None else None,
        "first_divergence_s": first["t_log_s"] if first else None,
        "t_first_s": stats.t_first,
        "t_last_s": stats.t_last,
        "duration_s": (stats.t_last - stats.t_first) if stats.t_first is not None and stats.t_last is not None else None,
        "elapsed_s": elapsed,  # the whole pass (read, decode, stats, outputs, re-run)
        "frames_per_s": stats.frames / elapsed if elapsed > 0 else None,
        "problems": {
            "counts": dict(problems.counts),
            "first": sorted(problems.first, key=lambda p: next((v for k, v in p.items() if k in ("line", "object", "record")), 0)),
            "not_listed": problems.dropped,
        },
        "ignored_objects": source.ignored_objects,
        "messages": stats.messages_dict(),
        "rerun": rr,
        "onto_bus": (replayer.summary() | {"bus": opts.onto_bus}) if replayer is not None else None,
        "filter": sorted(names) if names is not None else None,
        "outputs": files,
        "notes": notes,
    }
    if out is not None:
        try:
            write_summary(out / SUMMARY_NAME, summary)
        except OSError as exc:
            raise UserError(f"--out {out}: cannot write {SUMMARY_NAME}: {exc.strerror or exc}") from None
    if interrupted:
        raise KeyboardInterrupt
    if fatal is None and rerun is not None and rerun.controller_error:
        return summary, EXIT_RERUN_FAILED
    return summary, EXIT_OK if fatal is None else EXIT_TRUNCATED if truncated else EXIT_INCOMPLETE
