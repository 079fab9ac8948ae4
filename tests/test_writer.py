"""Writes off the hot path (:mod:`brdct_hil.bus.writer`): back-pressure never blocks the caller and
every dropped record is counted; close drains; a failing write is reported, not raised; and a
realtime node stopped by SIGTERM has written every frame and trace row (zero drops)."""

from __future__ import annotations

import csv
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from brdct_hil.bus.runlog import count_frames
from brdct_hil.bus.writer import BackgroundWriter

REPO = Path(__file__).resolve().parents[1]


def test_issue13_back_pressure_drops_and_counts_never_blocks(caplog) -> None:  # type: ignore[no-untyped-def]
    got: list[int] = []

    def slow(i: int) -> None:
        time.sleep(0.02)
        got.append(i)

    w = BackgroundWriter("t", capacity=8, idle_s=0.001)
    worst = 0.0
    accepted = 0
    with caplog.at_level(logging.WARNING, logger="brdct_hil.bus.writer"):
        for i in range(200):
            t = time.perf_counter()
            accepted += w.put(slow, i)
            worst = max(worst, time.perf_counter() - t)
        w.close()
    assert worst < 0.005  # a put is an append, the writer's 20 ms write never holds it up
    assert w.drops == 200 - accepted > 150 and got == sorted(got) and len(got) == accepted  # kept ones in order
    assert w.stats()["writer_drops"] == w.drops and w.high_water <= 8
    assert "records dropped" in caplog.text


def test_issue13_close_drains_every_queued_record_in_order() -> None:
    got: list[int] = []
    w = BackgroundWriter("t", capacity=100_000)
    for i in range(20_000):
        w.put(got.append, i)
    w.close()
    assert got == list(range(20_000)) and w.drops == 0 and w.written == 20_000
    assert not w.put(got.append, -1) and w.drops == 1  # after close: refused and counted


def test_issue13_a_failing_write_is_reported_and_the_rest_counted(caplog) -> None:  # type: ignore[no-untyped-def]
    def bad(i: int) -> None:
        if i == 3:
            raise OSError(28, "No space left on device")

    for inline in (False, True):
        w = BackgroundWriter("t", inline=inline)
        for i in range(10):
            w.put(bad, i)  # never raises into the loop
        w.close()
        assert w.error is not None and "No space left" in w.error
        assert w.written == 3 and w.drops == 7


def test_issue13_lockstep_writes_inline() -> None:
    got: list[int] = []
    w = BackgroundWriter("t", inline=True)
    w.put(got.append, 1)
    assert got == [1]  # at once, in the caller's thread: nothing can be dropped
    w.close()


def _rows(path: Path) -> int:
    with open(path, encoding="utf-8") as f:
        return sum(1 for _ in f) - 1


def test_issue13_sigterm_to_realtime_pair_flushes_everything_zero_drops(tmp_path: Path, udp_pair_config) -> None:  # type: ignore[no-untyped-def]
    _, cfg = udp_pair_config(tmp_path / "cfg.yaml", 30.0, mode="realtime")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    base = [sys.executable, "-m", "brdct_hil"]
    procs = {
        name: subprocess.Popen([*base, name, "--config", str(cfg), "--out", str(tmp_path), "--json-result", str(tmp_path / f"{name}.json")],
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        for name in ("sim-ecu", "run")
    }  # fmt: skip
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            trace = tmp_path / "ctrl_trace.csv"
            if trace.is_file() and _rows(trace) > 500:
                break
            time.sleep(0.05)
        procs["run"].send_signal(signal.SIGTERM)
        _, err = procs["run"].communicate(timeout=30)
        assert procs["run"].returncode == 143, err
        procs["sim-ecu"].send_signal(signal.SIGTERM)
        procs["sim-ecu"].communicate(timeout=30)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    res = json.loads((tmp_path / "run.json").read_text(encoding="utf-8"))
    assert res["writer_drops"] == 0 and res["rx_stats"]["writer"]["writer_drops"] == 0
    assert _rows(tmp_path / "ctrl_trace.csv") == res["cycles"] - res["timing"]["skipped"] > 500  # every cycle's row
    frames = count_frames(tmp_path / "runlog.blf")  # the BLF was closed properly: every frame in it
    assert frames["rx"] == res["frames_rx"] and frames["tx"] == res["frames_tx"]
    with open(tmp_path / "runlog_decoded.csv", encoding="utf-8") as f:
        assert sum(1 for _ in csv.reader(f)) - 1 == res["frames_rx"] + res["frames_tx"]
    ecu = json.loads((tmp_path / "sim-ecu.json").read_text(encoding="utf-8"))
    assert ecu["rx_stats"]["writer"]["writer_drops"] == 0


def test_issue13_sync_waits_for_every_queued_record() -> None:
    """Statistics read after sync() (run-log counts in rx_stats.json, before close) are complete."""
    got: list[int] = []

    def slow(i: int) -> None:
        time.sleep(0.001)
        got.append(i)

    w = BackgroundWriter("t")
    for i in range(50):
        w.put(slow, i)
    assert w.sync(10.0) and got == list(range(50))
    w.close()
