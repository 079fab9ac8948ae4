"""Fuzz benchmark: frames through the decoder, damaged logs and configs through the CLI, as JSON.

    python benchmarks/fuzz.py [--target frames|logs|configs|all] [--cases 100000] [--seed 1]
                              [--frames 1000000] [--jobs 1] [--time-limit 5] [--keep DIR]
    python benchmarks/fuzz.py --target configs --kind plant --case 1234 --seed 1   # one case again

``frames`` (the default target, unchanged): frames: 40 % known IDs with random bytes (right or
random length), 30 % CRC-valid frames with random payload bits (every signal value, counter and
enum the DBC can carry), 30 % random 11-bit IDs and lengths. Each goes through
``BusCodec.decode`` and ``RxChecks.update``; every 50 frames ``RxChecks.evaluate`` runs with a
random lock expectation and command excitation. Any exception is counted (the first few are
listed).

``logs``: every format the replay reads (BLF, ASC, candump ``.log``, TRC, CSV, SQLite ``.db``,
each also ``.gz``; MF4 only when asammdf is importable), starting from valid logs (a soft-HIL
run log and :mod:`brdct_hil.replay.synth` traffic, a few hundred frames), then bit flips,
extreme integers in binary fields, truncation, splicing and concatenation of two logs, random
bytes, huge / NaN / inf / negative numbers and bad hex in text fields, line deletion,
duplication and garbage lines, a broken gzip layer, and a wrong suffix. Each case runs
``brdct-hil replay`` in-process (:func:`brdct_hil.cli.main`, output to a temp folder).

``configs``: ``controller.yaml`` (``replay --config``, ``design``, ``simulate``),
``plant.yaml`` (``simulate``), ``safety.yaml`` (:func:`brdct_hil.safety.config.load_safety`
with the DBC: no CLI option names it), node configs ``softhil.yaml`` / ``bench.yaml`` /
``vcan.yaml`` (``replay --config``, ``sim-ecu``, ``run``), inject specs (``sim-ecu --inject``,
``--inject-file``, ``softhil --inject``) and the DBC (``dbc busload``, ``replay --dbc``).
Mutations: huge numbers / NaN / inf / negative / tiny values, type swaps, deep nesting,
anchors and aliases (small expansion bombs too), duplicate, unknown, missing and renamed keys,
bit flips, truncation, splicing, random bytes, non-UTF-8.

Outcome of a file case: ``success`` (exit 0), ``clean_error`` (exit 1 or 2 with a message on
stderr, or an argparse usage error), ``silent_failure`` (non-zero exit without a message),
``timeout`` (more than ``--time-limit`` CPU seconds or ten times that of wall time; e.g. a config that
runs for ever) and ``traceback``
(any other exception escaping ``main``), grouped by signature: exception type and the deepest
project frame (``file:line function``). A bus other than python-can's ``virtual`` is never
opened (:func:`bus_guard` refuses it: no test traffic leaves the process). The exit code is 1 when
any traceback (or frame exception) was seen.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import gzip
import io
import json
import math
import multiprocessing
import os
import random
import shutil
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
#: where tracebacks are located relative to (the imported package, not necessarily this checkout)
PKG_ROOT = Path(__import__("brdct_hil").__file__).resolve().parents[1]

from brdct_hil.bus.codec import BusCodec, FrameStatus, default_dbc_path  # noqa: E402
from brdct_hil.bus.e2e import e2e_crc  # noqa: E402
from brdct_hil.params import CONFIG_DIR, load_controller  # noqa: E402
from brdct_hil.safety.config import load_safety  # noqa: E402
from brdct_hil.safe_yaml import load_text  # noqa: E402
from brdct_hil.errors import UserError  # noqa: E402
from brdct_hil.safety.rx_checks import RxChecks  # noqa: E402

LOG_SUFFIXES = (".blf", ".asc", ".log", ".trc", ".csv", ".db")
#: file-case kinds per target, with their share of the target's cases
LOG_KINDS = {s.lstrip("."): 1.0 for s in LOG_SUFFIXES}
CONFIG_KINDS = {"controller": 0.15, "plant": 0.07, "safety": 0.18, "node": 0.17, "inject": 0.18, "dbc": 0.25}
_MAX_STDERR = 4000


# -- frames (decoder + RX checks) ------------------------------------------------------------------


def run_frames(frames: int, seed: int) -> dict[str, Any]:
    codec = BusCodec.default()
    rx = RxChecks(codec, load_safety(codec=codec), load_controller().powertrain, dt_s=1e-3, t0_s=0.0)
    rng = random.Random(seed)
    names = sorted(codec.names)
    ids = sorted(codec.frame_id(n) for n in names)
    crc_at = {n: next(s.start // 8 for s in codec.message(n).signals if s.name == "Crc") for n in names}
    statuses = {s.value: 0 for s in FrameStatus}
    exceptions = 0
    examples: list[str] = []
    accepted = 0
    t = 0.0
    t0 = time.perf_counter()
    for i in range(frames):
        try:
            r = rng.random()
            if r < 0.4:
                fid = rng.choice(ids)
                n = codec.length(codec.name_of(fid)) if rng.random() < 0.5 else rng.randint(0, 8)  # type: ignore[arg-type]
                data = rng.randbytes(n)
            elif r < 0.7:
                name = rng.choice(names)
                fid = codec.frame_id(name)
                buf = bytearray(rng.randbytes(codec.length(name)))
                i_crc = crc_at[name]
                buf[i_crc] = e2e_crc(codec.data_id(name), bytes(buf[:i_crc] + buf[i_crc + 1:]))
                data = bytes(buf)
            else:
                fid = rng.randint(0, 0x7FF)
                data = rng.randbytes(rng.randint(0, 8))
            dec = codec.decode(fid, data)
            statuses[dec.status.value] += 1
            t += rng.random() * 2e-4
            accepted += rx.update(dec, t)
            if i % 50 == 0:
                rx.note_command(rng.uniform(-500, 2500), rng.uniform(-500, 2500))
                rx.evaluate(t, rng.choice((None, 1, 2)))
        except Exception as exc:  # noqa: BLE001 - counting is the point
            exceptions += 1
            if len(examples) < 5:
                examples.append(f"frame {i}: {type(exc).__name__}: {exc}")
    seconds = time.perf_counter() - t0
    return {
        "frames": frames,
        "exceptions": exceptions,
        "seconds": round(seconds, 3),
        "frames_per_s": round(frames / seconds) if seconds > 0 else None,
        "statuses": statuses,
        "accepted_plausible": accepted,
        "plausibility_rejects": dict(sorted(rx.plausibility_rejects.items())),
        "seed": seed,
        "exception_examples": examples,
    }


# -- harness guards ----------------------------------------------------------------------------------


class CaseTimeout(BaseException):
    """The case ran longer than the time limit (a BaseException: library ``except Exception`` lets it pass)."""


def _alarm(_signum: int, _frame: Any) -> None:
    raise CaseTimeout()


@contextlib.contextmanager
def bus_guard() -> Any:
    """Only python-can's in-process ``virtual`` bus may be opened inside (``can.Bus`` restored after)."""
    import can

    real = can.Bus

    def bus(*args: Any, **kwargs: Any) -> Any:
        iface = kwargs.get("interface")
        if iface != "virtual":
            raise can.CanInterfaceNotImplementedError(f"fuzz harness: interface {iface!r} refused (virtual only)")
        return real(*args, **kwargs)

    can.Bus = bus  # type: ignore[misc, assignment]
    try:
        yield
    finally:
        can.Bus = real  # type: ignore[misc]


def _replace_everywhere(old: Any, new: Any) -> list[tuple[Any, str]]:
    """Point every module attribute of the project that is ``old`` at ``new``; the undo list."""
    done = []
    for name, mod in list(sys.modules.items()):
        if mod is None or not name.startswith(("brdct_hil", "sim_ecu")):
            continue
        for attr, value in list(vars(mod).items()):
            if value is old:
                setattr(mod, attr, new)
                done.append((mod, attr))
    return done


@contextlib.contextmanager
def memoised_pure_steps(size: int = 8) -> Any:
    """Memoise three pure, deterministic and slow steps on identical inputs (the cases stay the same).

    A log case re-runs the shipped controller on the shipped DBC: without this, most of its time
    is the feedback design (Riccati equations, same config every time), the cantools DBC parse
    and the YAML parse of the unchanged shipped files. Keys are the exact input (the config's
    ``repr``, the file bytes); an input that raises is never cached, so every mutated file still
    goes through the real code. ``--no-memo`` turns it off.
    """
    import importlib

    import cantools

    design_mod = importlib.import_module("brdct_hil.control.design")
    params_mod = importlib.import_module("brdct_hil.params")
    for m in ("brdct_hil.replay.rerun", "brdct_hil.service", "brdct_hil.control.controller", "brdct_hil.bus.interfaces",
              "brdct_hil.bus.busload", "sim_ecu.inject", "sim_ecu.plant_params", "brdct_hil.safety.config"):
        importlib.import_module(m)
    real_design = getattr(design_mod, "design_feedback", None)  # absent after a refactoring: not memoised
    real_read = getattr(params_mod, "read_yaml", None)
    real_load = cantools.database.load_file
    caches: dict[str, dict[Any, Any]] = {"design": {}, "yaml": {}, "dbc": {}}

    def remember(cache: dict[Any, Any], key: Any, make: Callable[[], Any]) -> Any:
        if key in cache:
            return cache[key]
        value = make()
        if len(cache) >= size:
            cache.pop(next(iter(cache)))
        cache[key] = value
        return value

    def design_feedback(cfg: Any) -> Any:
        return remember(caches["design"], repr(cfg), lambda: real_design(cfg))

    def read_yaml(path: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            key = (str(path), Path(path).read_bytes(), repr(args), repr(sorted(kwargs.items())))
        except OSError:
            return real_read(path, *args, **kwargs)
        return copy.deepcopy(remember(caches["yaml"], key, lambda: real_read(path, *args, **kwargs)))

    def load_file(path: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            key = (str(path), Path(path).read_bytes(), repr(args), repr(sorted(kwargs.items())))
        except OSError:
            return real_load(path, *args, **kwargs)
        return remember(caches["dbc"], key, lambda: real_load(path, *args, **kwargs))

    undo = (_replace_everywhere(real_design, design_feedback) if real_design else []) + (
        _replace_everywhere(real_read, read_yaml) if real_read else [])
    cantools.database.load_file = load_file
    try:
        yield caches
    finally:
        cantools.database.load_file = real_load
        for mod, attr in undo:
            setattr(mod, attr, real_design if getattr(mod, attr) is design_feedback else real_read)


# -- seeds (valid inputs) ------------------------------------------------------------------------------


@dataclass
class Seeds:
    """Valid files every mutation starts from, in ``work``."""

    work: Path
    logs: dict[str, list[bytes]] = field(default_factory=dict)  # suffix -> raw (uncompressed) logs
    short_log: Path = Path()
    fast_plant: Path = Path()
    fast_node: Path = Path()
    configs: dict[str, str] = field(default_factory=dict)  # name -> text
    dbc: str = ""
    inject: list[str] = field(default_factory=list)


def _quiet_main(argv: list[str]) -> tuple[Any, str, str]:
    from brdct_hil.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc: Any = main(argv)
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def build_seeds(work: Path) -> Seeds:
    import can
    import yaml

    from brdct_hil.replay.synth import synthetic_messages, write_log

    work.mkdir(parents=True, exist_ok=True)
    s = Seeds(work)
    codec = BusCodec.default()
    s.configs = {n: (CONFIG_DIR / n).read_text(encoding="utf-8") for n in
                 ("controller.yaml", "plant.yaml", "safety.yaml", "softhil.yaml", "bench.yaml", "vcan.yaml")}
    s.dbc = default_dbc_path().read_text(encoding="utf-8")
    # a short plant (0.25 s of first gear) and a node config on it whose start time-out is short
    plant = load_text(s.configs["plant.yaml"], "plant.yaml")
    plant["duration_s"] = 0.25
    s.fast_plant = work / "plant_fast.yaml"
    s.fast_plant.write_text(yaml.safe_dump(plant), encoding="utf-8")
    node = load_text(s.configs["softhil.yaml"], "softhil.yaml")
    node.update(controller=str(CONFIG_DIR / "controller.yaml"), plant=str(s.fast_plant), safety=str(CONFIG_DIR / "safety.yaml"))
    node["timeouts"].update(start_s=0.05, idle_s=0.1, lockstep_reply_s=0.2)
    s.fast_node = work / "node_fast.yaml"
    s.fast_node.write_text(yaml.safe_dump(node), encoding="utf-8")
    # a real soft-HIL run log, cut to its first 250 frames, and synthetic traffic with faults
    rc, _, err = _quiet_main(["softhil", "--config", str(s.fast_node), "--out", str(work / "seed_run"), "--no-plot"])
    run_msgs: list[can.Message] = []
    if rc in (0, 1):  # 1: the 0.25 s run ends before the shift point (the run log is written either way)
        with can.LogReader(str(work / "seed_run" / "runlog.blf")) as reader:
            for msg in reader:
                run_msgs.append(msg)
                if len(run_msgs) >= 250:
                    break
    else:  # pragma: no cover - the soft-HIL itself broken
        print(f"fuzz: soft-HIL seed run failed ({rc}): {err.strip()[-200:]}", file=sys.stderr)
    synth = list(synthetic_messages(codec, 300, seed=7, bad_crc=0.02, bad_dlc=0.02, unknown=0.02))
    for suffix in LOG_SUFFIXES:
        raws = []
        for j, msgs in enumerate((run_msgs, synth)):
            if not msgs:
                continue
            p = work / f"seed{j}{suffix}"
            write_log(p, iter(msgs))
            raws.append(p.read_bytes())
        s.logs[suffix] = raws
    s.short_log = work / "short.log"
    write_log(s.short_log, iter(synth[:120]))
    s.inject = [
        "drop:BENCH_SPEED:rate=1.0@0.1s+0.05s", "delay:BENCH_TORQUE:delay_s=5ms@0.1s+0.05s",
        "corrupt_crc:BENCH_TORQUE@0.1s+0.05s", "freeze_counter:BENCH_ACTUATOR@0.1s+0.05s",
        "stuck:BENCH_ACTUATOR.Act2Force:value=50@0.1s+0.05s", "noise:BENCH_SPEED.PsSpeed:sigma=2.0@0.1s+0.05s",
        "out_of_range:BENCH_ACTUATOR.Act1Angle@0.1s+0.05s", "babble:0x001:rate_hz=5000@0.1s+0.02s",
        "silence:*@0.1s+0.05s", "heartbeat_loss:CTRL_STATUS@0.1s+0.03s", "drop:*:rate=0.5,seed=3@0ms+20ms",
        "out_of_range:BENCH_SPEED.PsSpeed:side=min@0.1s+0.05s", "babble:BENCH_SPEED:dlc=3,data=0102ff@0.1s+0.01s",
    ]
    return s


# -- mutations: bytes ------------------------------------------------------------------------------

EXTREME_INTS = (0, 1, 0x7F, 0x80, 0xFF, 0x7FFF, 0x8000, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF)
EXTREME_TEXT = ("nan", "NaN", "inf", "-inf", "1e308", "1e309", "-1e308", "1e-320", "-0", "-1", "-999999999999",
                "99999999999999999999999999", "0x7FFFFFFF", "", "0.0.0", "1e", "+", "∞", "1_000")


def _bitflip(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    if not data:
        return "bitflip", data
    b = bytearray(data)
    for _ in range(rng.choice((1, 1, 2, 4, 16, 64))):
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    return "bitflip", bytes(b)


def _int_field(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    if len(data) < 4:
        return "int_field", data
    b = bytearray(data)
    for _ in range(rng.choice((1, 2, 4))):
        width = rng.choice((1, 2, 4, 8))
        i = rng.randrange(0, max(1, len(b) - width)) & ~(min(width, 4) - 1)
        v = rng.choice(EXTREME_INTS) & ((1 << (8 * width)) - 1)
        b[i:i + width] = v.to_bytes(width, "little")[: len(b) - i]
    return "int_field", bytes(b)


def _truncate(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    return "truncate", data[: rng.randrange(len(data) + 1)] if data else data


def _cut_range(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    if len(data) < 2:
        return "cut_range", data
    i = rng.randrange(len(data))
    j = min(len(data), i + rng.choice((1, 8, 64, 512, 4096)))
    return "cut_range", data[:i] + data[j:]


def _dup_range(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    if len(data) < 2:
        return "dup_range", data
    i = rng.randrange(len(data))
    j = min(len(data), i + rng.choice((1, 16, 256, 4096)))
    return "dup_range", data[:j] + data[i:j] + data[j:]


def _insert_random(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    i = rng.randrange(len(data) + 1)
    return "insert_random", data[:i] + rng.randbytes(rng.choice((1, 7, 100, 2000))) + data[i:]


def _random_bytes(rng: random.Random, _data: bytes) -> tuple[str, bytes]:
    return "random_bytes", rng.randbytes(rng.choice((0, 1, 16, 144, 1000, 8000)))


BYTE_MUTATIONS: list[Callable[[random.Random, bytes], tuple[str, bytes]]] = [
    _bitflip, _int_field, _truncate, _cut_range, _dup_range, _insert_random,
]


def _text_tokens(rng: random.Random, text: str, *, hex_too: bool) -> tuple[str, str]:
    """Replace random numeric (and hex) tokens of ``text`` with extreme or malformed values."""
    import re

    pat = re.compile(r"[-+]?\d+\.\d+(?:[eE][-+]?\d+)?|[-+]?\d+(?:[eE][-+]?\d+)?" + (r"|\b[0-9A-Fa-f]{2,8}\b" if hex_too else ""))
    spans = [m.span() for m in pat.finditer(text)]
    if not spans:
        return "numbers", text
    out = text
    for a, b in sorted(rng.sample(spans, min(len(spans), rng.choice((1, 1, 3, 10)))), reverse=True):
        tok = out[a:b]
        choice = rng.random()
        if choice < 0.6:
            rep = rng.choice(EXTREME_TEXT)
        elif choice < 0.8:
            rep = "-" + tok
        else:
            rep = tok + rng.choice(("0000000000", "G", "#", " ", "e999"))
        out = out[:a] + rep + out[b:]
    return "numbers", out


def _lines(rng: random.Random, text: str) -> tuple[str, str]:
    lines = text.splitlines(keepends=True)
    if not lines:
        return "lines", text
    for _ in range(rng.choice((1, 2, 5))):
        i = rng.randrange(len(lines))
        op = rng.random()
        if op < 0.25:
            del lines[i]
        elif op < 0.5:
            lines.insert(i, lines[i])
        elif op < 0.7 and i + 1 < len(lines):
            lines[i], lines[i + 1] = lines[i + 1], lines[i]
        elif op < 0.85:
            lines.insert(i, rng.choice(("\n", "garbage line\n", "\t \t\n", "#" * 300 + "\n", "\x00\x01\x02\n",
                                        "Begin Triggerblock\n", "(1.0) can0 7FF#\n", "date\n", "x" * 70000 + "\n")))
        else:
            line = lines[i]
            j = rng.randrange(len(line) + 1)
            lines[i] = line[:j] + rng.choice((" ", "  ", "#", "(", ")", ";", ",", "\t", "0", "R", "e", "x")) + line[j:]
        if not lines:
            break
    return "lines", "".join(lines)


# -- log cases -------------------------------------------------------------------------------------


def make_log_case(seeds: Seeds, kind: str, rng: random.Random, tmp: Path) -> tuple[list[str], str]:
    """``(argv, mutation)`` of one replay case on a damaged ``.kind`` log written into ``tmp``."""
    suffix = "." + kind
    raws = seeds.logs[suffix]
    data = rng.choice(raws)
    text_fmt = suffix in (".asc", ".log", ".trc", ".csv")
    r = rng.random()
    names: list[str] = []
    if r < 0.08:
        name, data = _random_bytes(rng, data)
    elif r < 0.16:  # splice or concatenate two logs (any format)
        other = rng.choice(rng.choice(list(seeds.logs.values())))
        if rng.random() < 0.5:
            name, data = "concat", data + other
        else:
            name, data = "splice", data[: rng.randrange(len(data) + 1)] + other[rng.randrange(len(other) + 1):]
    elif r < 0.22:  # the content of another format under this suffix
        other_suffix = rng.choice([x for x in LOG_SUFFIXES if x != suffix])
        name, data = "wrong_suffix", rng.choice(seeds.logs[other_suffix])
    elif text_fmt and r < 0.6:
        text = data.decode("utf-8", "replace")
        if rng.random() < 0.55:
            name, text = _text_tokens(rng, text, hex_too=True)
        else:
            name, text = _lines(rng, text)
        data = text.encode("utf-8", "surrogateescape")
    else:
        name, data = rng.choice(BYTE_MUTATIONS)(rng, data)
    names.append(name)
    if rng.random() < 0.25:  # and maybe one more
        name2, data = rng.choice(BYTE_MUTATIONS)(rng, data)
        names.append(name2)
    final_suffix = suffix
    if rng.random() < 0.25:
        data = gzip.compress(data, compresslevel=1)
        final_suffix += ".gz"
        if rng.random() < 0.3:
            g, data = rng.choice((_truncate, _bitflip, _cut_range))(rng, data)
            names.append("gz_" + g)
    path = tmp / f"case{final_suffix}"
    path.write_bytes(data)
    argv = ["replay", str(path), "--out", str(tmp / "out"), "--no-plots", "--no-parquet"]
    r = rng.random()
    if r < 0.3:
        argv.append("--no-rerun")
    elif r < 0.4:
        argv += ["--time-base", "log"]
    if rng.random() < 0.05:
        argv += ["--format", rng.choice(("blf", "asc", "log", "trc", "csv", "db"))]
        names.append("forced_format")
    if rng.random() < 0.1:
        argv.append("--json")
    if rng.random() < 0.05:
        argv += ["--filter", rng.choice(("BENCH_SPEED", "0x110", "0x7FF", "NOPE", "0xZZ"))]
    return argv, "+".join(names)


# -- mutations: YAML -------------------------------------------------------------------------------

HUGE_VALUES: list[Any] = [1e300, -1e300, 1e308, float("inf"), float("-inf"), float("nan"), -1.0, 0, 0.0, -0.0, 1e-300,
                          5e-324, 10**400, -(10**30), 2**63, 2**64 + 1, 1e-9, 1e9, True, False]
TYPE_SWAPS: list[Any] = [None, "", "text", "1e3", "yes", [], [1, 2], {}, {"a": 1}, [[[]]], "0x10", "~", "-.inf",
                         "2.0e+5"]


#: At most this many key paths are listed (a seed document with aliases shares nodes: its tree of
#: paths can be exponential in the document's size -- seed 41 ran out of memory listing one).
MAX_PATHS = 20_000


def _paths(doc: Any, limit: int = MAX_PATHS) -> list[tuple]:  # type: ignore[type-arg]
    """Key paths of the nodes of ``doc`` in pre-order (the root is ``()``), the first ``limit``."""
    out: list[tuple] = []  # type: ignore[type-arg]
    stack: list[tuple[tuple, Any]] = [((), doc)]  # type: ignore[type-arg]
    while stack and len(out) < limit:
        path, node = stack.pop()
        out.append(path)
        items = list(node.items()) if isinstance(node, dict) else list(enumerate(node)) if isinstance(node, list) else []
        stack.extend(((*path, k), v) for k, v in reversed(items))
    return out


def _yaml_struct(rng: random.Random, doc: Any) -> tuple[str, Any]:
    doc = copy.deepcopy(doc)
    ops = []
    for _ in range(rng.choice((1, 1, 2, 3))):
        paths = [p for p in _paths(doc) if p]
        if not paths:
            break
        path = rng.choice(paths)
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        key = path[-1]
        op = rng.choice(("huge", "huge", "huge", "type", "delete", "unknown", "rename", "nest"))
        ops.append(op)
        if op == "huge":
            parent[key] = rng.choice(HUGE_VALUES)
        elif op == "type":
            parent[key] = rng.choice(TYPE_SWAPS)
        elif op == "delete":
            del parent[key]
        elif op == "unknown" and isinstance(parent, dict):
            parent[rng.choice(("extra", "x" * 200, "sample_time", "Law", "", "bus2"))] = rng.choice(HUGE_VALUES + TYPE_SWAPS)
        elif op == "rename" and isinstance(parent, dict):
            parent[str(key) + rng.choice(("_x", "S", " "))] = parent.pop(key)
        elif op == "nest":
            v: Any = parent[key]
            for _ in range(rng.choice((2, 10, 60))):
                v = [v] if rng.random() < 0.5 else {"k": v}
            parent[key] = v
    return "struct_" + "_".join(ops), doc


def _dump(doc: Any) -> str:
    import yaml

    return yaml.safe_dump(doc, allow_unicode=True, sort_keys=False)


def _yaml_text(rng: random.Random, text: str) -> tuple[str, str]:
    r = rng.random()
    lines = text.splitlines(keepends=True)
    if r < 0.2 and lines:  # duplicate a key line (same indentation: a duplicate key)
        cands = [i for i, ln in enumerate(lines) if ":" in ln and not ln.lstrip().startswith("#")]
        if cands:
            i = rng.choice(cands)
            j = i + rng.choice((0, 1, 2))
            lines.insert(min(j, len(lines)), lines[i])
        return "dup_key", "".join(lines)
    if r < 0.3:  # anchors and aliases, up to a small expansion bomb
        depth, width = rng.choice(((1, 2), (3, 3), (5, 5), (6, 9), (9, 9)))
        bomb = ["a0: &a0 [x, y]\n"] + [f"a{k}: &a{k} [{', '.join(['*a' + str(k - 1)] * width)}]\n" for k in range(1, depth)]
        top = f"alias_top: *a{depth - 1}\n"
        if rng.random() < 0.5:  # alias used as a real key's value
            cands = [i for i, ln in enumerate(lines) if ln[:1].isalpha() and ":" in ln]
            if cands:
                i = rng.choice(cands)
                key = lines[i].split(":")[0]
                lines[i] = f"{key}: *a{depth - 1}\n"
                return f"alias_{depth}x{width}", "".join(bomb + lines)
        return f"alias_{depth}x{width}", "".join(bomb) + top + text
    if r < 0.37:  # deep nesting in flow style
        n = rng.choice((50, 500, 5000))
        return f"deep_{n}", text + "deep: " + "[" * n + "]" * n + "\n"
    if r < 0.45:
        return "merge_key", text + "merged:\n  <<: [*nope]\n" if rng.random() < 0.5 else text + "m: &m {a: 1}\nn:\n  <<: *m\n"
    if r < 0.65:
        return _text_tokens(rng, text, hex_too=False)
    if r < 0.8:
        return _lines(rng, text)
    if r < 0.85:
        return "tags", text + rng.choice(("t: !!python/object:os.system x\n", "t: !!binary AAAA\n", "t: !!set {a, b}\n",
                                          "t: !!timestamp 2001-12-14\n", "t: !custom 1\n", "? [a, b]\n: c\n"))
    b = text.encode("utf-8")
    if r < 0.9:
        name, b = _random_bytes(rng, b)
    elif r < 0.95:
        name, b = _truncate(rng, b)
    else:
        name, b = rng.choice((_bitflip, _insert_random, _cut_range))(rng, b)
    return name, b.decode("latin-1") if rng.random() < 0.3 else b.decode("utf-8", "surrogateescape")


def mutate_yaml(rng: random.Random, text: str) -> tuple[str, str]:
    import yaml

    if rng.random() < 0.5:
        name, doc = _yaml_struct(rng, load_text(text, "seed"))
        try:
            return name, _dump(doc)
        except (yaml.YAMLError, ValueError, RecursionError, UserError):  # pragma: no cover - unrepresentable
            return name, text
    return _yaml_text(rng, text)


def _write(path: Path, text: str) -> Path:
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    return path


def _yaml_file(rng: random.Random, tmp: Path, text: str, name: str) -> tuple[Path, str]:
    mut, out = mutate_yaml(rng, text)
    suffix = ".yaml" if rng.random() < 0.95 else rng.choice((".yml", ".json", "", ".blf"))
    return _write(tmp / (name + suffix), out), mut


def _node_text(seeds: Seeds, rng: random.Random) -> str:
    """A node config with absolute controller / plant paths (fast plant, short time-outs)."""
    import yaml

    base = rng.choice(("softhil.yaml", "softhil.yaml", "bench.yaml", "vcan.yaml"))
    if base == "softhil.yaml":
        return seeds.fast_node.read_text(encoding="utf-8")
    doc = load_text(seeds.configs[base], base)
    doc.update(controller=str(CONFIG_DIR / "controller.yaml"), plant=str(seeds.fast_plant), safety=str(CONFIG_DIR / "safety.yaml"))
    return _dump(doc)


def make_config_case(seeds: Seeds, kind: str, rng: random.Random, tmp: Path) -> tuple[list[str] | Callable[[], Any], str]:
    out = str(tmp / "out")
    short = str(seeds.short_log)
    if kind == "controller":
        path, mut = _yaml_file(rng, tmp, seeds.configs["controller.yaml"], "controller")
        r = rng.random()
        if r < 0.8:
            return ["replay", short, "--config", str(path), "--out", out, "--no-plots", "--no-parquet"], mut
        if r < 0.93:
            return ["design", "--controller-config", str(path), "--out", out, "--json"], "design:" + mut
        return ["simulate", "--controller-config", str(path), "--plant-config", str(seeds.fast_plant), "--out", out,
                "--no-plot"], "simulate:" + mut
    if kind == "plant":
        import yaml

        doc = load_text(seeds.configs["plant.yaml"], "plant.yaml")
        doc["duration_s"] = 0.25
        path, mut = _yaml_file(rng, tmp, _dump(doc), "plant")
        argv = ["simulate", "--plant-config", str(path), "--out", out, "--no-plot"]
        if rng.random() < 0.15:
            argv += ["--step", rng.choice(("0", "nan", "1e-300", "-1", "inf", "1e300", "0.001", "x"))]
            mut += "+step"
        return argv, mut
    if kind == "safety":
        path, mut = _yaml_file(rng, tmp, seeds.configs["safety.yaml"], "safety")
        codec = BusCodec.default()
        return (lambda: load_safety(path, codec=codec)), mut
    if kind == "node":
        path, mut = _yaml_file(rng, tmp, _node_text(seeds, rng), "node")
        r = rng.random()
        if r < 0.75:
            return ["replay", short, "--config", str(path), "--out", out, "--no-plots", "--no-parquet"], mut
        if r < 0.9:
            return ["sim-ecu", "--config", str(path), "--out", out], "sim-ecu:" + mut
        return ["run", "--config", str(path), "--out", out], "run:" + mut
    if kind == "inject":
        specs = [rng.choice(seeds.inject) for _ in range(rng.choice((1, 1, 2)))]
        mut = "spec"
        r = rng.random()
        if r < 0.6:
            specs = [_mutate_spec(rng, s) for s in specs]
        elif r < 0.8:
            mut, text = mutate_yaml(rng, _dump({"inject": specs}))
            f = _write(tmp / "inject.yaml", text)
            return ["sim-ecu", "--config", str(seeds.fast_node), "--out", out, "--inject-file", str(f)], "file:" + mut
        else:
            b = bytes(rng.randbytes(rng.choice((1, 10, 40))))
            specs = [b.decode("latin-1").replace("\x00", "")]
            mut = "random"
        cmd = "softhil" if rng.random() < 0.5 else "sim-ecu"
        argv = [cmd, "--config", str(seeds.fast_node), "--out", out] + (["--no-plot"] if cmd == "softhil" else [])
        for s in specs:
            argv += ["--inject", s]
        return argv, f"{cmd}:{mut}"
    if kind == "dbc":
        text = seeds.dbc
        r = rng.random()
        if r < 0.35:
            mut, text = _lines(rng, text)
        elif r < 0.7:
            mut, text = _text_tokens(rng, text, hex_too=False)
        elif r < 0.8:
            mut, text = _dbc_dup(rng, text)
        else:
            mut, b = rng.choice((_bitflip, _truncate, _random_bytes, _insert_random, _cut_range))(rng, text.encode())
            text = b.decode("utf-8", "surrogateescape") if rng.random() < 0.7 else b.decode("latin-1")
        path = _write(tmp / ("bench.dbc" if rng.random() < 0.95 else "bench.txt"), text)
        if rng.random() < 0.6:
            argv = ["dbc", "busload", "--dbc", str(path), "--json"]
            if rng.random() < 0.2:
                argv += ["--limit-percent", rng.choice(("nan", "inf", "-5", "0", "1e308"))]
            return argv, mut
        extra = ["--no-rerun"] if rng.random() < 0.3 else []
        return ["replay", short, "--dbc", str(path), "--out", out, "--no-plots", "--no-parquet", *extra], "replay:" + mut
    raise ValueError(kind)


def _dbc_dup(rng: random.Random, text: str) -> tuple[str, str]:
    """Duplicate a BO_/SG_ block line or rename a message/signal."""
    lines = text.splitlines(keepends=True)
    cands = [i for i, ln in enumerate(lines) if ln.lstrip().startswith(("BO_ ", "SG_ ", "VAL_", "BA_", "CM_"))]
    if not cands:
        return "dbc_dup", text
    i = rng.choice(cands)
    if rng.random() < 0.5:
        lines.insert(i, lines[i])
        return "dbc_dup", "".join(lines)
    parts = lines[i].split(" ")
    k = rng.randrange(len(parts))
    parts[k] = parts[k] + rng.choice(("X", "_2", "0", ""))
    lines[i] = " ".join(parts)
    return "dbc_rename", "".join(lines)


def _mutate_spec(rng: random.Random, spec: str) -> str:
    r = rng.random()
    if r < 0.4:
        return _text_tokens(rng, spec, hex_too=True)[1]
    if r < 0.55:
        i = rng.randrange(len(spec) + 1)
        return spec[:i] + rng.choice((":", "@", "+", ",", "=", ".", "*", "ms", "s", " ", "")) + spec[i:]
    if r < 0.7:
        return spec[: rng.randrange(len(spec) + 1)]
    if r < 0.85:
        kind, _, rest = spec.partition(":")
        return rng.choice(("drop", "delay", "corrupt_crc", "freeze_counter", "stuck", "noise", "out_of_range", "babble",
                           "silence", "heartbeat_loss", "DROP", "x")) + ":" + rest
    key = rng.choice(("rate", "delay_s", "value", "sigma", "side", "rate_hz", "dlc", "data", "seed", "bogus"))
    val = rng.choice(EXTREME_TEXT + ("max", "min", "zz", "0102", "1" * 40))
    head, at, tail = spec.partition("@")
    sep = "," if head.count(":") >= 2 else ":"
    return f"{head}{sep}{key}={val}{at}{tail}"


# -- running one case ------------------------------------------------------------------------------


def _signature(exc: BaseException) -> tuple[str, str, str]:
    """(type, deepest project frame, innermost frame) of an escaped exception."""
    tb = traceback.extract_tb(exc.__traceback__)
    inner = tb[-1] if tb else None
    proj = None
    for fr in tb:
        p = Path(fr.filename)
        try:
            rel = p.resolve().relative_to(PKG_ROOT)
        except ValueError:
            continue
        if rel.parts[0] in ("brdct_hil", "sim_ecu"):
            proj = (str(rel), fr.lineno, fr.name)
    where = f"{proj[0]}:{proj[1]} {proj[2]}" if proj else "?"
    inner_s = f"{Path(inner.filename).name}:{inner.lineno} {inner.name}" if inner else "?"
    return type(exc).__name__, where, inner_s


@dataclass
class Outcome:
    result: str  # success | clean_error | silent_failure | timeout | traceback
    code: Any = None
    signature: str = ""
    message: str = ""
    inner: str = ""
    stderr_chars: int = 0


#: a case that waits (not computes) is stopped after this many times its CPU limit of wall time
WALL_PER_CPU = 10.0


def _set_timers(cpu_s: float) -> None:
    signal.setitimer(signal.ITIMER_PROF, cpu_s)
    signal.setitimer(signal.ITIMER_REAL, cpu_s * WALL_PER_CPU if cpu_s else 0.0)


def run_case(case: list[str] | Callable[[], Any], time_limit_s: float) -> Outcome:
    """Run one case; ``time_limit_s`` is CPU time (a loaded host does not turn slow cases into timeouts)."""
    from brdct_hil.errors import UserError

    out, err = io.StringIO(), io.StringIO()
    old = {sig: signal.signal(sig, _alarm) for sig in (signal.SIGALRM, signal.SIGPROF)}
    _set_timers(time_limit_s)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            if callable(case):
                try:
                    case()
                    code: Any = 0
                except UserError as exc:
                    print(f"error: {exc}", file=sys.stderr)
                    code = 2
            else:
                from brdct_hil.cli import main

                try:
                    code = main(case)
                except SystemExit as exc:  # argparse usage error
                    code = exc.code
        _set_timers(0)
    except CaseTimeout:
        return Outcome("timeout")
    except BaseException as exc:  # noqa: BLE001 - a traceback is what the fuzzer looks for
        _set_timers(0)
        if isinstance(exc, KeyboardInterrupt):
            raise
        typ, where, inner = _signature(exc)
        return Outcome("traceback", None, f"{typ} @ {where}", f"{typ}: {str(exc)[:200]}", inner)
    finally:
        _set_timers(0)
        for sig, handler in old.items():
            signal.signal(sig, handler)
    text = err.getvalue()
    if code in (0, None):
        return Outcome("success", 0, stderr_chars=len(text))
    if text.strip():
        msg = next((ln for ln in text.splitlines() if "error" in ln), text.strip().splitlines()[-1])
        return Outcome("clean_error", code, message=msg[:200], stderr_chars=len(text))
    return Outcome("silent_failure", code, stderr_chars=len(text))


# -- the file-case driver --------------------------------------------------------------------------


def _kinds(target: str) -> dict[str, float]:
    return LOG_KINDS if target == "logs" else CONFIG_KINDS


def case_plan(target: str, n: int) -> list[str]:
    """Kind of every case index (shares of :data:`CONFIG_KINDS` / :data:`LOG_KINDS`)."""
    kinds = _kinds(target)
    total = sum(kinds.values())
    plan: list[str] = []
    for k, share in kinds.items():
        plan += [k] * round(n * share / total)
    while len(plan) < n:
        plan.append(next(iter(kinds)))
    plan = plan[:n]
    random.Random(f"plan:{target}:{n}").shuffle(plan)
    return plan


def make_case(seeds: Seeds, target: str, kind: str, seed: int, index: int, tmp: Path) -> tuple[Any, str]:
    rng = random.Random(f"{seed}:{target}:{kind}:{index}")
    if target == "logs":
        return make_log_case(seeds, kind, rng, tmp)
    return make_config_case(seeds, kind, rng, tmp)


def _new_counts() -> dict[str, Any]:
    return {"cases": 0, "success": 0, "clean_error": 0, "silent_failure": 0, "timeout": 0, "traceback": 0,
            "seconds": 0.0, "max_stderr_chars": 0, "tracebacks": {}, "by_mutation": {}}


def _add(counts: dict[str, Any], o: Outcome, mutation: str, where: dict[str, Any], dt: float) -> None:
    counts["cases"] += 1
    counts[o.result] += 1
    counts["seconds"] += dt
    counts["max_stderr_chars"] = max(counts["max_stderr_chars"], o.stderr_chars)
    mut = mutation.split("+")[0]
    bm = counts["by_mutation"].setdefault(mut, {})
    bm[o.result] = bm.get(o.result, 0) + 1
    if o.result == "traceback":
        t = counts["tracebacks"].setdefault(o.signature, {"count": 0, "raised_at": o.inner, "message": o.message,
                                                          "first_case": where, "mutations": {}})
        t["count"] += 1
        t["mutations"][mut] = t["mutations"].get(mut, 0) + 1
    elif o.result in ("timeout", "silent_failure"):
        key = f"{o.result}_examples"
        ex = counts.setdefault(key, [])
        if len(ex) < 5:
            ex.append({**where, "mutation": mutation})


def run_file_cases(target: str, indices: list[int], n: int, seed: int, time_limit_s: float,
                   keep: Path | None = None, seeds: Seeds | None = None, memo: bool = True) -> dict[str, dict[str, Any]]:
    """Counts per kind for the case ``indices`` (of ``n``, kinds from :func:`case_plan`) of ``target``."""
    plan = case_plan(target, n)
    return run_cases(target, [(plan[i], i) for i in indices], seed, time_limit_s, keep, seeds, n=n, memo=memo)


def run_cases(target: str, cases: list[tuple[str, int]], seed: int, time_limit_s: float,
              keep: Path | None = None, seeds: Seeds | None = None, *, n: int | None = None,
              memo: bool = True) -> dict[str, dict[str, Any]]:
    """Counts per kind for the ``(kind, index)`` cases of ``target`` (each re-creatable from its index)."""
    import logging

    logging.disable(logging.CRITICAL)  # the library's own diagnostics would flood stderr
    base = Path(tempfile.mkdtemp(prefix="brdct-fuzz-"))
    cwd = os.getcwd()
    stack = contextlib.ExitStack()
    stack.enter_context(bus_guard())
    if memo:
        stack.enter_context(memoised_pure_steps())
    try:
        os.chdir(base)  # any default output folder (out/...) lands in the temp folder
        seeds = seeds or build_seeds(base / "seeds")
        per_kind: dict[str, dict[str, Any]] = {}
        for kind, i in cases:
            tmp = base / "case"
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir()
            case, mutation = make_case(seeds, target, kind, seed, i, tmp)
            t0 = time.perf_counter()
            o = run_case(case, time_limit_s)
            dt = time.perf_counter() - t0
            counts = per_kind.setdefault(kind, _new_counts())
            where = {"target": target, "kind": kind, "case": i, "seed": seed}
            _add(counts, o, mutation, where, dt)
            if keep is not None and o.result in ("traceback", "timeout") and (
                    o.result == "timeout" or counts["tracebacks"][o.signature]["count"] == 1):
                dest = keep / f"{target}-{kind}-{i}"
                shutil.copytree(tmp, dest, dirs_exist_ok=True, ignore=shutil.ignore_patterns("out"))
                again = f"python benchmarks/fuzz.py --target {target} --kind {kind} --case {i} --seed {seed}"
                (dest / "case.json").write_text(json.dumps({**where, "mutation": mutation, "result": o.result,
                                                            "reproduce": again,
                                                            "signature": o.signature, "message": o.message,
                                                            "argv": case if isinstance(case, list) else repr(case)},
                                                           indent=2))
    finally:
        os.chdir(cwd)
        stack.close()
        shutil.rmtree(base, ignore_errors=True)
        logging.disable(logging.NOTSET)
    return per_kind


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    for k, v in b.items():
        if k == "tracebacks":
            for sig, t in v.items():
                if sig in a[k]:
                    a[k][sig]["count"] += t["count"]
                    for m, c in t["mutations"].items():
                        a[k][sig]["mutations"][m] = a[k][sig]["mutations"].get(m, 0) + c
                else:
                    a[k][sig] = t
        elif k == "by_mutation":
            for m, d in v.items():
                tgt = a[k].setdefault(m, {})
                for r, c in d.items():
                    tgt[r] = tgt.get(r, 0) + c
        elif k == "max_stderr_chars":
            a[k] = max(a[k], v)
        elif k.endswith("_examples"):
            a[k] = (a.get(k, []) + v)[:5]
        else:
            a[k] += v
    return a


def _worker(args: tuple[str, list[int], int, int, float, str | None, bool]) -> dict[str, dict[str, Any]]:
    target, idx, n, seed, limit, keep, memo = args
    _limit_memory()
    return run_file_cases(target, idx, n, seed, limit, Path(keep) if keep else None, memo=memo)


def _limit_memory(gib: float = 6.0) -> None:
    """Cap the address space so that an expansion bomb ends in MemoryError, not in the OOM killer."""
    try:
        import resource

        lim = int(gib * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
    except (ImportError, ValueError, OSError):  # pragma: no cover
        pass


def summarise(per_kind: dict[str, dict[str, Any]]) -> dict[str, Any]:
    total = _new_counts()
    for c in per_kind.values():
        _merge(total, copy.deepcopy(c))
    for c in (*per_kind.values(), total):
        c["seconds"] = round(c["seconds"], 2)
        c["tracebacks"] = dict(sorted(c["tracebacks"].items(), key=lambda kv: -kv[1]["count"]))
    return {**total, "by_kind": per_kind}


def run_file_target(target: str, n: int, seed: int, jobs: int, time_limit_s: float, keep: Path | None,
                    memo: bool = True) -> dict[str, Any]:
    t0 = time.perf_counter()
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
    jobs = max(1, min(jobs, n))
    if jobs == 1:
        _limit_memory()
        parts = [run_file_cases(target, list(range(n)), n, seed, time_limit_s, keep, memo=memo)]
    else:
        ctx = multiprocessing.get_context("fork")
        work = [(target, list(range(w, n, jobs)), n, seed, time_limit_s, str(keep) if keep else None, memo)
                for w in range(jobs)]
        with ctx.Pool(jobs) as pool:
            parts = pool.map(_worker, work)
    per_kind: dict[str, dict[str, Any]] = {}
    for part in parts:
        for k, c in part.items():
            per_kind[k] = _merge(per_kind[k], c) if k in per_kind else c
    doc = summarise(dict(sorted(per_kind.items())))
    doc["wall_s"] = round(time.perf_counter() - t0, 1)
    return doc


def show_case(target: str, kind: str | None, index: int, seed: int, keep: Path) -> int:
    """Re-create case ``index`` of ``kind`` into ``keep`` and run it with its traceback shown."""
    if kind is None:
        raise SystemExit("--case needs --kind (" + ", ".join(_kinds(target)) + ")")
    stack = contextlib.ExitStack()
    stack.enter_context(bus_guard())
    seeds = build_seeds(keep / "seeds")
    tmp = keep / f"{target}-{kind}-{index}"
    tmp.mkdir(parents=True, exist_ok=True)
    case, mutation = make_case(seeds, target, kind, seed, index, tmp)
    print(json.dumps({"target": target, "kind": kind, "case": index, "mutation": mutation,
                      "argv": case if isinstance(case, list) else repr(case)}, indent=2))
    if callable(case):
        case()
        return 0
    from brdct_hil.cli import main

    return int(main(case) or 0)


def merge_runs(paths: list[Path]) -> dict[str, Any]:
    """One document of several ``--target logs|configs|all`` outputs (counts added per kind)."""
    docs = [json.loads(p.read_text()) for p in paths]
    out: dict[str, Any] = {"seeds": [d.get("seed") for d in docs], "runs": len(docs), "targets": {}}
    for target in ("logs", "configs"):
        per_kind: dict[str, dict[str, Any]] = {}
        wall = 0.0
        for d in docs:
            t = d.get("targets", {}).get(target)
            if not t:
                continue
            wall += t.get("wall_s", 0.0)
            for k, c in t["by_kind"].items():
                per_kind[k] = _merge(per_kind[k], c) if k in per_kind else c
        if per_kind:
            out["targets"][target] = {**summarise(dict(sorted(per_kind.items()))), "wall_s": round(wall, 1)}
    file_docs = list(out["targets"].values())
    out["total"] = {k: sum(d[k] for d in file_docs) for k in
                    ("cases", "success", "clean_error", "silent_failure", "timeout", "traceback")}
    out["total"]["distinct_tracebacks"] = len({s for d in file_docs for s in d["tracebacks"]})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", choices=("frames", "logs", "configs", "all"), default="frames")
    ap.add_argument("--cases", type=int, default=None,
                    help="file cases (logs/configs; split evenly with 'all'; default 100000); with --target frames the "
                         "number of frames")
    ap.add_argument("--frames", type=int, default=1_000_000, help="frames of the frames target (default 10^6)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=1, help="worker processes for the file cases")
    ap.add_argument("--time-limit", type=float, default=5.0, metavar="S",
                    help=f"CPU seconds per file case (default 5; wall limit {WALL_PER_CPU:g}x that)")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the inputs of tracebacks and timeouts")
    ap.add_argument("--no-memo", action="store_true", help="do not memoise the pure slow steps (memoised_pure_steps)")
    ap.add_argument("--merge", type=Path, nargs="+", default=None, metavar="JSON",
                    help="merge the JSON outputs of several runs (other seeds) into one document")
    ap.add_argument("--case", type=int, default=None, metavar="I",
                    help="re-create and run case I of --target and --kind (traceback shown; kind and index are in the "
                         "'first_case' of each traceback)")
    ap.add_argument("--kind", default=None, help="with --case: " + ", ".join([*LOG_KINDS, *CONFIG_KINDS]))
    args = ap.parse_args(argv)
    if args.merge:
        print(json.dumps(merge_runs(args.merge), indent=2, default=str))
        return 0
    if args.case is not None:
        if args.target not in ("logs", "configs"):
            ap.error("--case needs --target logs or configs")
        return show_case(args.target, args.kind, args.case, args.seed, (args.keep or Path("fuzz_case")).resolve())
    if args.target == "frames":
        doc = run_frames(args.cases or args.frames, args.seed)
        print(json.dumps(doc, indent=2))
        return 1 if doc["exceptions"] else 0
    n = args.cases if args.cases is not None else 100_000
    targets = ("logs", "configs") if args.target == "all" else (args.target,)
    out: dict[str, Any] = {"seed": args.seed, "time_limit_s": args.time_limit, "memo": not args.no_memo, "targets": {}}
    try:
        import asammdf  # noqa: F401
        out["mf4"] = "asammdf installed but MF4 not fuzzed yet"
    except ImportError:
        out["mf4"] = "not fuzzed: asammdf not installed"
    bad = 0
    if args.target == "all":
        fr = run_frames(args.frames, args.seed)
        out["targets"]["frames"] = fr
        bad += fr["exceptions"]
    for j, target in enumerate(targets):
        share = n // len(targets) + (1 if j < n % len(targets) else 0)
        doc = run_file_target(target, share, args.seed, args.jobs, args.time_limit, args.keep, memo=not args.no_memo)
        out["targets"][target] = doc
        bad += doc["traceback"]
    file_docs = [out["targets"][t] for t in targets]
    out["total"] = {k: sum(d[k] for d in file_docs) for k in
                    ("cases", "success", "clean_error", "silent_failure", "timeout", "traceback")}
    out["total"]["distinct_tracebacks"] = sum(len(d["tracebacks"]) for d in file_docs)
    print(json.dumps(out, indent=2, default=str))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
