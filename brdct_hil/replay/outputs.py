"""Replay outputs: decoded signals (CSV, Parquet if pyarrow is importable) and the shift plots.

``signals/<FRAME>.csv``: one file per DBC frame, one row per good frame, columns
``record`` (line / object / record number in the log), ``t_s`` (log timestamp), ``dir``
(``rx``/``tx`` as logged), ``counter`` (E2E counter, empty for frames without one) and
the frame's signals in SI units, each printed with the decimals of its DBC resolution
(exact). ``signals/<FRAME>.parquet`` holds the same columns (float64 values) when pyarrow
is importable. Rows are written chunk by chunk: memory does not grow with the log.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from brdct_hil.replay.decode import DecodedChunk, FrameLayout
from brdct_hil.replay.reader import FLAG_RX
from brdct_hil.replay.series import Decimator

__all__ = ["PlotSeries", "SignalWriter", "make_plots"]


class SignalWriter:
    def __init__(self, out_dir: Path, layouts: dict[str, FrameLayout], names: set[str] | None, parquet: bool = True) -> None:
        self.dir = out_dir
        self.layouts = layouts
        self.names = names
        self._csv: dict[str, TextIO] = {}
        self._fmt: dict[str, str] = {}
        self._pq: dict[str, Any] = {}
        self.rows: dict[str, int] = {}
        self.pa = self.pq = None
        self.parquet_note: str | None = None
        if parquet:
            try:
                import pyarrow as pa
                import pyarrow.parquet as pq
            except ImportError:
                self.parquet_note = "Parquet not written: pyarrow is not installed"
            else:
                self.pa, self.pq = pa, pq

    def _open(self, lay: FrameLayout) -> TextIO:
        self.dir.mkdir(parents=True, exist_ok=True)
        f = open(self.dir / f"{lay.name}.csv", "w", encoding="utf-8", newline="\n")  # noqa: SIM115
        cols = ["record", "t_s", "dir", "counter", *(s.name for s in lay.signals)]
        f.write(",".join(cols) + "\n")
        sig_fmt = ["%d" if s.integer else f"%.{s.decimals}f" for s in lay.signals]
        self._fmt[lay.name] = ",".join(["%d", "%.6f", "%s", "%s", *sig_fmt]) + "\n"
        self._csv[lay.name] = f
        self.rows[lay.name] = 0
        return f

    def write(self, dec: DecodedChunk) -> None:
        chunk = dec.chunk
        for name, block in dec.blocks.items():
            if self.names is not None and name not in self.names:
                continue
            ok = block.ok
            rows = block.rows[ok]
            if not rows.size:
                continue
            lay = block.layout
            f = self._csv.get(name) or self._open(lay)
            rec = chunk.rec[rows]
            t = chunk.t[rows]
            rx = (chunk.flags[rows] & FLAG_RX) != 0
            dirs = np.where(rx, "rx", "tx").tolist()
            counter = block.counter[ok]
            ctr = counter.astype(str).tolist() if lay.counter is not None else [""] * rows.size
            values = [block.values[s.name][ok] for s in lay.signals]
            fmt = self._fmt[name]
            f.write("".join(fmt % row for row in zip(rec.tolist(), t.tolist(), dirs, ctr, *(v.tolist() for v in values))))
            self.rows[name] += int(rows.size)
            if self.pa is not None:
                self._parquet(lay, rec, t, rx, counter, values)

    def _parquet(self, lay: FrameLayout, rec: np.ndarray, t: np.ndarray, rx: np.ndarray,
                 counter: np.ndarray, values: list[np.ndarray]) -> None:
        pa, pq = self.pa, self.pq
        assert pa is not None and pq is not None
        table = pa.table({
            "record": pa.array(rec, pa.int64()),
            "t_s": pa.array(t, pa.float64()),
            "dir": pa.array(np.where(rx, "rx", "tx")),
            "counter": pa.array(counter.astype(np.int8), pa.int8()),
            **{s.name: pa.array(v, pa.float64()) for s, v in zip(lay.signals, values)},
        })
        w = self._pq.get(lay.name)
        if w is None:
            w = self._pq[lay.name] = pq.ParquetWriter(self.dir / f"{lay.name}.parquet", table.schema)
        w.write_table(table)

    def close(self) -> list[str]:
        files = []
        for name, f in self._csv.items():
            f.close()
            files.append(str(self.dir / f"{name}.csv"))
        for name, w in self._pq.items():
            w.close()
            files.append(str(self.dir / f"{name}.parquet"))
        self._csv.clear()
        self._pq.clear()
        return files


#: Decoded series kept (decimated) for the plots: frame -> signals.
_PLOT_SIGNALS = {
    "BENCH_SPEED": ("PsSpeed", "Clutch2Speed", "WheelSpeed"),
    "BENCH_STATUS": ("Clutch1Speed",),
    "BENCH_TORQUE": ("PsTorque", "DriveTorque"),
    "BENCH_ACTUATOR": ("Act1Force", "Act2Force", "Act1Angle", "Act2Angle"),
    "CTRL_CMD": ("PmsmTorqueCmd", "Act1ForceCmd", "Act2ForceCmd"),
}


class PlotSeries:
    """Bounded, decimated copies of the decoded signals the plots use."""

    def __init__(self, capacity: int = 20000) -> None:
        self.series = {f: Decimator(("t_s", *sigs), capacity) for f, sigs in _PLOT_SIGNALS.items()}
        self.t0: float | None = None

    def extend(self, dec: DecodedChunk) -> None:
        chunk = dec.chunk
        if self.t0 is None and len(chunk):
            self.t0 = float(chunk.t[0])
        for frame, dm in self.series.items():
            block = dec.blocks.get(frame)
            if block is None:
                continue
            ok = block.ok
            if not ok.any():
                continue
            cols = {"t_s": chunk.t[block.rows[ok]] - (self.t0 or 0.0)}
            for s in _PLOT_SIGNALS[frame]:
                if s in block.values:
                    cols[s] = block.values[s][ok]
            dm.extend(cols)


_RPM = 60.0 / (2.0 * math.pi)


def make_plots(out_dir: Path, decoded: PlotSeries, rerun: Decimator | None, title: str) -> tuple[list[str], str | None]:
    """``shift.png`` (and ``commands.png`` with a re-run) like the paper's Fig. 11-13.

    Returns (files, note); the note says why nothing was plotted (matplotlib missing, no data).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return [], "plots skipped: matplotlib is not installed (pip install matplotlib)"
    s = {f: d.arrays() for f, d in decoded.series.items()}
    if not any(len(d["t_s"]) for d in s.values()):
        return [], "plots skipped: no decoded sensor or command frames"
    r = rerun.arrays() if rerun is not None and len(rerun) else None
    xlabel = "log time [s]"
    if r is not None and np.isfinite(r["t_ctrl_s"]).all() and r["t_log_s"].size > 1:
        # controller time k*dt: in a lockstep log the wall-clock stamps say nothing about the physics
        xp = np.maximum.accumulate(r["t_log_s"])
        fp = r["t_ctrl_s"]
        for d in s.values():
            d["t_s"] = np.interp(d["t_s"], xp, fp)
        r["t_log_s"] = fp
        xlabel = "controller time k dt [s] (log time mapped through the sensor sets)"
    files: list[str] = []
    fig, ax = plt.subplots(5, 1, figsize=(8.5, 12), sharex=True)
    sp, st, tq, ac, cm = s["BENCH_SPEED"], s["BENCH_STATUS"], s["BENCH_TORQUE"], s["BENCH_ACTUATOR"], s["CTRL_CMD"]
    a = ax[0]
    a.plot(sp["t_s"], sp["PsSpeed"] * _RPM, label=r"$\omega_{ps}$")
    a.plot(st["t_s"], st["Clutch1Speed"] * _RPM, label=r"$\omega_{c1}$")
    a.plot(sp["t_s"], sp["Clutch2Speed"] * _RPM, label=r"$\omega_{c2}$")
    a.set_ylabel("speed [rpm]")
    a.legend(loc="best", fontsize=8)
    a = ax[1]
    if r is not None:
        a.plot(r["t_log_s"], r["slip_rad_s"], label=r"slip $\omega_{ps}-\omega_{c2}$")
        a.plot(r["t_log_s"], r["slip_ref_rad_s"], "--", label="slip reference (re-run)")
    else:
        a.plot(sp["t_s"], sp["PsSpeed"] - sp["Clutch2Speed"], label=r"slip $\omega_{ps}-\omega_{c2}$")
    a.set_ylabel("slip [rad/s]")
    a.legend(loc="best", fontsize=8)
    a = ax[2]
    a.plot(tq["t_s"], tq["DriveTorque"], label=r"$T_d$ measured")
    if r is not None:
        a.plot(r["t_log_s"], r["t_d_ref_nm"], "--", label=r"$T_d$ reference (re-run)")
    a.plot(tq["t_s"], tq["PsTorque"], label=r"$T_{ps}$ measured")
    a.set_ylabel("torque [N m]")
    a.legend(loc="best", fontsize=8)
    a = ax[3]
    a.plot(cm["t_s"], cm["Act1ForceCmd"], label=r"$F_{a1}$ command (logged)")
    a.plot(cm["t_s"], cm["Act2ForceCmd"], label=r"$F_{a2}$ command (logged)")
    a.plot(ac["t_s"], ac["Act1Force"], ":", label=r"$F_{a1}$ sensor")
    a.plot(ac["t_s"], ac["Act2Force"], ":", label=r"$F_{a2}$ sensor")
    if r is not None:
        a.plot(r["t_log_s"], r["re_Act2ForceCmd"], "--", label=r"$F_{a2}$ re-run")
    a.set_ylabel("actuator force [N]")
    a.legend(loc="best", fontsize=8)
    a = ax[4]
    if r is not None:
        a.plot(r["t_log_s"], r["t_v_hat_nm"], label=r"$\hat T_v$ [N m]")
        a.plot(r["t_log_s"], r["d_hat_n"], label=r"$\hat d$ [N]")
        a.set_ylabel("EH-DOB estimates")
    else:
        a.plot(cm["t_s"], cm["PmsmTorqueCmd"], label=r"$T_{ps}$ command (logged)")
        a.set_ylabel("PMSM torque [N m]")
    a.legend(loc="best", fontsize=8)
    a.set_xlabel(xlabel)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = out_dir / "shift.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(str(path))
    if r is not None:
        fig, ax = plt.subplots(3, 1, figsize=(8.5, 8), sharex=True)
        for a, sig, unit in zip(ax, ("PmsmTorqueCmd", "Act1ForceCmd", "Act2ForceCmd"), ("N m", "N", "N")):
            a.plot(r["t_log_s"], r[f"rec_{sig}"], label="logged")
            a.plot(r["t_log_s"], r[f"re_{sig}"], "--", label="re-run")
            a.set_ylabel(f"{sig} [{unit}]")
            b = a.twinx()
            b.plot(r["t_log_s"], r[f"diff_{sig}"], color="tab:red", lw=0.8, label="re-run - logged")
            b.set_ylabel("difference", color="tab:red")
            a.legend(loc="upper left", fontsize=8)
        ax[-1].set_xlabel(xlabel)
        fig.suptitle(f"{title}: recorded vs recomputed commands", fontsize=10)
        fig.tight_layout()
        path = out_dir / "commands.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(str(path))
    return files, None
