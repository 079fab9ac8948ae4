"""Per-message statistics in constant memory, updated chunk by chunk with numpy.

Per DBC frame: frame count by status and direction, rate, inter-arrival time (mean, std,
min, max and percentiles), E2E counter failures, CRC and DLC failures, and gaps longer
than ``gap_factor`` (3) cycle times (``GenMsgCycleTime``), each with its first record
numbers. Nothing grows with the log:

* mean and variance of the inter-arrival time merge per chunk (Chan et al.), so the std
  is exact;
* percentiles come from a fixed log-spaced histogram (200 bins per decade from 100 ns to
  10^4 s: +-0.6 % resolution); ``dt == 0`` (frames with the same timestamp) has its own bin;
* the inter-arrival time runs over *every* frame of the ID (good or bad): it is the bus
  timing; the counter check runs over the good (``ok``) frames only;
* timestamps come repaired by :class:`~brdct_hil.replay.reader.Timeline` (finite, never
  backwards); the steps to and from a frame whose log time was unusable are left out.

Counter rule: the 4-bit counter of consecutive good frames must advance by exactly 1
(mod 16); a repeat (delta 0) and a jump (delta > 1, ``delta - 1`` frames lost) each count
as one counter failure. Jitter is the standard deviation of the inter-arrival time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from brdct_hil.bus.codec import id_text
from brdct_hil.bus.e2e import counter_delta
from brdct_hil.replay.decode import (
    BAD_CRC,
    BAD_DLC,
    ERROR_FRAME,
    FD_MISMATCH,
    OK,
    REMOTE_FRAME,
    STATUS_NAMES,
    DecodedChunk,
    FrameBlock,
)
from brdct_hil.replay.reader import FLAG_EXT, FLAG_RX, Problems

__all__ = ["MessageStatistics", "StatsCollector"]

_LO_EXP, _HI_EXP, _PER_DECADE = -7, 4, 200
_EDGES = np.logspace(_LO_EXP, _HI_EXP, (_HI_EXP - _LO_EXP) * _PER_DECADE + 1)
_KEEP = 20  # first records kept per kind


class MessageStatistics:
    """Accumulator of one frame."""

    def __init__(self, name: str, frame_id: str, cycle_s: float | None, gap_factor: float) -> None:
        self.name = name
        self.frame_id = frame_id
        self.cycle_s = cycle_s
        self.gap_s = gap_factor * cycle_s if cycle_s else None
        self.count = self.ok = self.bad_crc = self.bad_dlc = self.remote = self.fd_mismatch = 0
        self.rx = self.tx = 0
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.n_dt = 0
        self.mean_dt = 0.0
        self.m2_dt = 0.0
        self.min_dt = math.inf
        self.max_dt = -math.inf
        self.zero_dt = 0
        self.negative_dt = 0
        self.hist = np.zeros(_EDGES.size + 1, dtype=np.int64)
        self.last_bad = False  # the last frame's log time was unusable (see Timeline)
        self.gaps = 0
        self.gap_first: list[dict[str, float | int]] = []
        self.last_counter: int | None = None
        self.counter_failures = self.counter_repeated = self.counter_jumps = self.frames_lost = 0
        self.counter_first: list[int] = []
        self.crc_first: list[int] = []
        self.dlc_first: list[int] = []

    def update(self, block: FrameBlock, rec: np.ndarray, t: np.ndarray, flags: np.ndarray,
               t_bad: np.ndarray | None = None) -> None:
        st = block.status
        if not st.size:
            return
        remote, fd = st == REMOTE_FRAME, st == FD_MISMATCH
        self.remote += int(remote.sum())
        self.fd_mismatch += int(fd.sum())
        screened = remote | fd  # rejected frames: not this message's, so not in its count, rate or timing
        if screened.any():
            keep = ~screened
            st, rec, t, flags = st[keep], rec[keep], t[keep], flags[keep]
            t_bad = t_bad[keep] if t_bad is not None else None
            counter = block.counter[keep]
        else:
            counter = block.counter
        n = st.size
        if not n:
            return
        self.count += n
        ok = st == OK
        self.ok += int(ok.sum())
        crc = st == BAD_CRC
        dlc = st == BAD_DLC
        self.bad_crc += int(crc.sum())
        self.bad_dlc += int(dlc.sum())
        rx = int(((flags & FLAG_RX) != 0).sum())
        self.rx += rx
        self.tx += n - rx
        if len(self.crc_first) < _KEEP and crc.any():
            self.crc_first += rec[crc][: _KEEP - len(self.crc_first)].tolist()
        if len(self.dlc_first) < _KEEP and dlc.any():
            self.dlc_first += rec[dlc][: _KEEP - len(self.dlc_first)].tolist()
        self._timing(rec, t, t_bad)
        self._counters(counter[ok], rec[ok])

    def _timing(self, rec: np.ndarray, t: np.ndarray, t_bad: np.ndarray | None) -> None:
        if self.t_first is None:
            self.t_first = float(t[0])
            tt, rr = t, rec
            bb = t_bad
        else:
            tt = np.concatenate(([self.t_last], t))
            rr = np.concatenate(([-1], rec))
            bb = None if t_bad is None and not self.last_bad else np.concatenate(
                ([self.last_bad], np.zeros(t.size, dtype=bool) if t_bad is None else t_bad))
        self.t_last = float(t[-1])
        self.last_bad = bool(t_bad[-1]) if t_bad is not None else False
        dt = np.diff(tt)
        if bb is not None and bb.any():  # a step to or from a frame whose log time was unusable
            keep = np.flatnonzero(~(bb[:-1] | bb[1:]))
            dt, tt, rr = dt[keep], tt[keep], rr[keep + 1]
            rr = np.concatenate(([-1], rr))
        if not dt.size:
            return
        # Chan's parallel merge of mean and M2
        nb = dt.size
        mb = float(dt.mean())
        m2b = float(((dt - mb) ** 2).sum())
        na = self.n_dt
        delta = mb - self.mean_dt
        tot = na + nb
        self.mean_dt += delta * nb / tot
        self.m2_dt += m2b + delta * delta * na * nb / tot
        self.n_dt = tot
        self.min_dt = min(self.min_dt, float(dt.min()))
        self.max_dt = max(self.max_dt, float(dt.max()))
        neg = dt < 0
        zero = dt == 0
        self.negative_dt += int(neg.sum())
        self.zero_dt += int(zero.sum())
        pos = dt[dt > 0]
        if pos.size:
            self.hist += np.bincount(np.searchsorted(_EDGES, pos), minlength=self.hist.size)
        if self.gap_s is not None:
            g = np.flatnonzero(dt > self.gap_s)
            if g.size:
                self.gaps += int(g.size)
                for j in g[: max(0, _KEEP - len(self.gap_first))].tolist():
                    self.gap_first.append({"record": int(rr[j + 1]), "after_s": float(tt[j]), "gap_s": float(dt[j])})

    def _counters(self, counter: np.ndarray, rec: np.ndarray) -> None:
        if not counter.size:
            return
        c = counter.astype(np.int64)
        if self.last_counter is not None:
            c = np.concatenate(([self.last_counter], c))
            r = np.concatenate(([-1], rec))
        else:
            r = rec
        self.last_counter = int(counter[-1])
        delta = counter_delta(c[1:], c[:-1])  # elementwise on the int64 counters
        bad = delta != 1
        if bad.any():
            self.counter_failures += int(bad.sum())
            self.counter_repeated += int((delta == 0).sum())
            jumps = delta > 1
            self.counter_jumps += int(jumps.sum())
            self.frames_lost += int((delta[jumps] - 1).sum())
            if len(self.counter_first) < _KEEP:
                self.counter_first += r[1:][bad][: _KEEP - len(self.counter_first)].tolist()

    def _percentile(self, q: float) -> float | None:
        total = self.zero_dt + int(self.hist.sum())
        if not total:
            return None
        target = q / 100.0 * total
        if target <= self.zero_dt:
            return 0.0
        cum = np.cumsum(self.hist) + self.zero_dt
        j = int(np.searchsorted(cum, target))
        lo = _EDGES[j - 1] if j >= 1 else self.min_dt
        hi = _EDGES[j] if j < _EDGES.size else self.max_dt
        lo, hi = max(lo, self.min_dt), min(hi, self.max_dt)
        return float(math.sqrt(lo * hi)) if lo > 0 and hi > 0 else float(hi)

    def as_dict(self, unit: str) -> dict[str, Any]:
        duration = (self.t_last - self.t_first) if self.t_first is not None and self.t_last is not None else 0.0
        std = math.sqrt(self.m2_dt / self.n_dt) if self.n_dt else None
        return {
            "id": self.frame_id,
            "count": self.count,
            "ok": self.ok,
            "rx": self.rx,
            "tx": self.tx,
            "rate_hz": (self.count - 1) / duration if duration > 0 else None,
            "cycle_time_s": self.cycle_s,
            "inter_arrival_s": {
                "mean": self.mean_dt if self.n_dt else None,
                "std": std,
                "min": self.min_dt if self.n_dt else None,
                "max": self.max_dt if self.n_dt else None,
                "p1": self._percentile(1),
                "p50": self._percentile(50),
                "p99": self._percentile(99),
                "p99_9": self._percentile(99.9),
                "zero": self.zero_dt,
                "negative": self.negative_dt,
            },
            "jitter_s": std,
            "gaps": {"threshold_s": self.gap_s, "count": self.gaps, "max_s": self.max_dt if self.gaps else None,
                     "first": [{unit: g["record"], "after_s": g["after_s"], "gap_s": g["gap_s"]} for g in self.gap_first]},
            "counter_failures": self.counter_failures,
            "counter_repeated": self.counter_repeated,
            "counter_jumps": self.counter_jumps,
            "frames_lost": self.frames_lost,
            "crc_failures": self.bad_crc,
            "dlc_failures": self.bad_dlc,
            "remote_frames": self.remote,
            "fd_mismatch_frames": self.fd_mismatch,
            f"first_counter_failure_{unit}s": self.counter_first,
            f"first_crc_failure_{unit}s": self.crc_first,
            f"first_dlc_failure_{unit}s": self.dlc_first,
        }


class StatsCollector:
    """Statistics of every DBC frame plus counts of unknown IDs and rejected frames."""

    def __init__(self, layouts: dict[str, Any], cycle_s: dict[str, float | None], unit: str,
                 problems: Problems, gap_factor: float = 3.0) -> None:
        self.unit = unit
        self.problems = problems
        self.messages = {
            name: MessageStatistics(name, lay.id_text, cycle_s.get(name), gap_factor) for name, lay in layouts.items()
        }
        self.frames = 0
        self.decoded = 0
        self.rejected: dict[str, int] = {}
        self.unknown_ids: dict[str, int] = {}
        self.t_first: float | None = None
        self.t_last: float | None = None

    def update(self, dec: DecodedChunk) -> None:
        chunk = dec.chunk
        n = len(chunk)
        if not n:
            return
        self.frames += n
        if self.t_first is None:
            self.t_first = float(chunk.t[0])
        self.t_last = float(chunk.t[-1])
        counts = np.bincount(dec.status, minlength=len(STATUS_NAMES))
        self.decoded += int(counts[OK])
        for code in range(1, len(STATUS_NAMES)):
            if counts[code]:
                reason = STATUS_NAMES[code]
                self.rejected[reason] = self.rejected.get(reason, 0) + int(counts[code])
        for ident, k in dec.unknown.items():
            self.unknown_ids[ident] = self.unknown_ids.get(ident, 0) + k
        if dec.unknown_rows.size:
            rows = dec.unknown_rows
            room = self.problems.keep - len(self.problems.first)
            for r in rows[: max(0, room)].tolist():
                ident = id_text(int(chunk.can_id[r]), bool(chunk.flags[r] & FLAG_EXT))
                self.problems.add("unknown_id", self.unit, int(chunk.rec[r]), t_s=float(chunk.t[r]), id=ident)
            if rows.size > max(0, room):
                self.problems.counts["unknown_id"] = self.problems.counts.get("unknown_id", 0) + int(rows.size) - max(0, room)
        err = np.flatnonzero(dec.status == ERROR_FRAME)
        if err.size:
            self.problems.add_many("error_frame", self.unit, chunk.rec[err])
        for name, block in dec.blocks.items():
            rows = block.rows
            t_bad = chunk.t_bad[rows] if chunk.t_bad is not None else None
            self.messages[name].update(block, chunk.rec[rows], chunk.t[rows], chunk.flags[rows], t_bad)
            bad = block.status != OK
            if bad.any():
                for code in (BAD_DLC, BAD_CRC, REMOTE_FRAME, FD_MISMATCH):
                    sel = block.status == code
                    if sel.any():
                        detail = ""
                        if code == BAD_DLC:
                            lens = sorted(set(chunk.length[rows[sel]].tolist()))
                            detail = f"length {','.join(map(str, lens[:4]))} != {block.layout.length}"
                        self.problems.add_many(STATUS_NAMES[code], self.unit, chunk.rec[rows[sel]], detail, frame=name)

    def messages_dict(self) -> dict[str, Any]:
        return {name: s.as_dict(self.unit) for name, s in self.messages.items() if s.count}
