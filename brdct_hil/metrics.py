"""Shift metrics (``metrics.json``), shared by ``simulate`` and ``softhil``; pure, no I/O
except :func:`load_metrics_config` and the trace CSV helpers.

Input: any trace-like column store whose columns are named as
:data:`brdct_hil.simulate.TRACE_COLUMNS` (a :class:`~brdct_hil.simulate.Trace`, a dict of
lists or arrays), phase as the integer code of :class:`brdct_hil.control.shift.Phase`.
Settings and the ``--check`` bounds come from ``config/metrics.yaml`` (:class:`MetricsParams`).

Phases are measured on the plant truth, not read from the controller's timers:

* shift request ``t_req``: the first row in the controller's ``TORQUE_PHASE`` (the controller
  commands the shift when clutch-1 speed reaches the shift point);
* clutch-1 release ``t_rel``: the first row after ``t_req`` with
  ``|t_c1_nm| <= tp_release_fraction * |t_c1_nm(t_req)|`` (5 % of the torque clutch 1 carried
  at the request);
* lock-up ``t_lock``: the start of the stretch of ``locked2 = 1`` rows that begins after
  ``t_req`` and lasts to the end of the trace (a clutch that locks and breaks away again has
  not locked up).

Keys (:data:`METRIC_KEYS`; None, JSON ``null``, where a value cannot be computed, never NaN):

* ``rms_slip_error_rad_s``, ``rms_drive_torque_error_nm``: RMS of truth minus reference over the
  IP measured on the truth, ``t_rel <= t < t_lock``, on the rows where the references exist (the
  controller's inertia phase); ``max_abs_*`` their peaks.
* ``rms_d_error_n``, ``rms_tv_error_nm``: RMS of estimate minus truth over that window after its
  first ``converge_s``; ``peak_abs_d_n``, ``peak_abs_tv_nm`` the truth's peaks there,
  ``*_error_pct_of_peak`` the ratio in %, and ``skill_d``, ``skill_tv`` the skill against a
  constant, ``1 - RMS(err) / std(signal)`` over the same window (0: no better than the window
  mean, 1: exact; None when the signal is (nearly) constant there: std below 0.5 % of its peak
  magnitude, e.g. T_v of a constant road load). A large offset cannot flatter it.
  ``d_error_mean_n`` / ``d_error_std_n`` (and ``tv_error_mean_nm`` / ``tv_error_std_nm``) split
  that RMS into its mean and its standard deviation (``RMS^2 = mean^2 + std^2``),
  ``d_error_std_pct_of_peak`` the std in % of the peak. The mean is where constant offsets the
  estimator cannot tell from ``d`` land: a sensor's zero-point error moves ``d_hat`` one for one
  (the load cell's: ``T_c2 = f2 - f1 (F_a + d)`` sees only ``F_a + d``), so ``d`` itself is
  known only to the sensors' calibration; the std is the estimator's own error.
* ``shift_started``: ``t_req`` exists; else ``no_shift_reason`` says why, e.g. "clutch-1 speed
  peaked at 257 rpm < 300 rpm shift point". ``simulate`` adds ``core_fault`` (the controller core's
  latched fault: when, phase, why) when the core faulted, and puts it first in ``no_shift_reason``.
* ``tp_duration_s`` = ``t_rel - t_req``, ``ip_duration_s`` = ``t_lock - t_rel``,
  ``lockup_time_s`` = ``t_lock`` (trace time), ``shift_time_s`` = ``t_lock - t_req``;
  ``locked_up``: ``t_lock`` exists.
* ``diverged`` (``diverged_reason`` says which): a non-finite state/command/estimate value; or
  clutch 2 locked after the request and broke away again under LOCKUP or SECOND_GEAR, still slipping
  at the end of the trace (however long it is); or
  no lock-up within ``ip_timeout_factor`` (2) times the planned IP after the release (after the
  planned TP when clutch 1 never released) while the trace lasts that long; or
  ``max |slip error|`` over the IP above ``max_abs_slip_error_rad_s``, or ``max |T_d error|``
  above ``max_abs_drive_torque_error_nm``. A shift that never started has not diverged.
* shift quality, from ``t_req`` on: ``peak_jerk_m_s3``, ``rms_jerk_m_s3`` (vehicle jerk at the
  wheel radius from the true wheel speed; acceleration smoothed by a ``jerk_filter_s`` moving
  mean; up to the end of the post-lock-up window), ``friction_energy_c1_j``,
  ``friction_energy_c2_j`` (``integral |T_ck (w_ps - w_ck)| dt``), ``post_lockup_td_p2p_nm``
  (``max - min`` of the true T_d over ``post_lockup_window_s`` after ``t_lock``; None when the
  trace ends earlier), ``slip_accel_at_lockup_rad_s2`` (mean slope of the true slip over the
  ``lockup_slope_window_s`` before ``t_lock``; 0 is a smooth synchronisation).
* ``max_sensitivity_db``: ``brdct_hil.control.design.max_disturbance_sensitivity_db(cfg, law)``
  when that function exists, else None (pass ``max_sensitivity_db=`` to skip the call).
* ``law``, ``scenario``, ``sensor_set``: labels of the run.

:func:`check_metrics` compares a metrics dict with the bounds of ``metrics.yaml``'s ``bounds``
section (``brdct-hil simulate|softhil --check``).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import logging
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from brdct_hil.control.shift import RPM, Phase
from brdct_hil.control.tare import describe_tare
from brdct_hil.errors import ConfigError
from brdct_hil.params import CONFIG_DIR, load_yaml, spec

LOG = logging.getLogger(__name__)

__all__ = [
    "METRIC_KEYS",
    "CheckBounds",
    "CheckOverride",
    "MetricsParams",
    "check_metrics",
    "compute_metrics",
    "format_check",
    "format_metrics_table",
    "load_metrics_config",
    "print_metrics_table",
    "read_trace_csv",
    "run_verdict",
    "write_trace_csv",
]

METRIC_KEYS = (
    "law",
    "rms_slip_error_rad_s",
    "rms_drive_torque_error_nm",
    "rms_d_error_n",
    "rms_tv_error_nm",
    "peak_abs_d_n",
    "peak_abs_tv_nm",
    "tp_duration_s",
    "ip_duration_s",
    "diverged",
    "max_sensitivity_db",
    "scenario",
    "sensor_set",
    "shift_started",
    "no_shift_reason",
    "locked_up",
    "lockup_time_s",
    "shift_time_s",
    "diverged_reason",
    "max_abs_slip_error_rad_s",
    "max_abs_drive_torque_error_nm",
    "d_error_pct_of_peak",
    "tv_error_pct_of_peak",
    "skill_d",
    "skill_tv",
    "peak_jerk_m_s3",
    "rms_jerk_m_s3",
    "friction_energy_c1_j",
    "friction_energy_c2_j",
    "post_lockup_td_p2p_nm",
    "slip_accel_at_lockup_rad_s2",
    "d_error_mean_n",
    "d_error_std_n",
    "d_error_std_pct_of_peak",
    "tv_error_mean_nm",
    "tv_error_std_nm",
)

#: Keys that are labels or reasons (text), never bounded by ``check``.
_TEXT_KEYS = ("law", "scenario", "sensor_set", "no_shift_reason", "diverged_reason")
_BOOL_KEYS = ("diverged", "shift_started", "locked_up")

#: Columns that must stay finite in every row (references and d_n are NaN by design).
_FINITE_COLUMNS = (
    "w_ps_rad_s",
    "w_c1_rad_s",
    "w_c2_rad_s",
    "w_v_rad_s",
    "slip_rad_s",
    "t_d_nm",
    "t_ps_cmd_nm",
    "force1_cmd_n",
    "force2_cmd_n",
    "t_v_hat_nm",
    "d_hat_n",
)

_AUTO = object()


# -- settings and bounds ---------------------------------------------------------------------


def _check_keys(where: str, keys: Any, allowed: Sequence[str]) -> list[tuple[str, str]]:
    return [(f"{where}.{k}", f"not a bounded metric (one of {', '.join(allowed)})") for k in keys if k not in allowed]


_NUMERIC_KEYS = tuple(k for k in METRIC_KEYS if k not in _TEXT_KEYS + _BOOL_KEYS)


@dataclass(frozen=True)
class CheckBounds:
    """``--check`` bounds: ``metric <= max``, ``metric >= min``, ``metric == equal`` (booleans).

    A bounded metric that is None (not measured) misses its bound.
    """

    max: dict[str, float] = spec()
    min: dict[str, float] = spec()
    equal: dict[str, bool] = spec()

    def check(self) -> list[tuple[str, str]]:
        return (_check_keys("max", self.max, _NUMERIC_KEYS) + _check_keys("min", self.min, _NUMERIC_KEYS)
                + _check_keys("equal", self.equal, _BOOL_KEYS))  # fmt: skip

    def merged(self, over: CheckOverride | None) -> CheckBounds:
        """These bounds with a scenario's changes: its entries replace, ``drop`` removes."""
        if over is None:
            return self
        def part(base: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
            return {k: v for k, v in {**base, **new}.items() if k not in over.drop}
        return CheckBounds(part(self.max, over.max), part(self.min, over.min), part(self.equal, over.equal))


@dataclass(frozen=True)
class CheckOverride:
    """A scenario's change to the ``check`` bounds (same sections, plus ``drop``: keys to unbound)."""

    max: dict[str, float] = spec(default={})
    min: dict[str, float] = spec(default={})
    equal: dict[str, bool] = spec(default={})
    drop: list[str] = spec(default=[])

    def check(self) -> list[tuple[str, str]]:
        errors = CheckBounds(self.max, self.min, self.equal).check() + _check_keys("drop", self.drop, _NUMERIC_KEYS + _BOOL_KEYS)
        if any(k in _UNDROPPABLE for k in self.drop):
            errors.append(("drop", f"cannot drop {', '.join(k for k in _UNDROPPABLE if k in self.drop)}: a diverged "
                                   "shift or one that never locked up always fails --check (a scenario expecting one "
                                   "says so with equal)"))
        return errors


#: Bounds a scenario may change (``equal``) but not remove.
_UNDROPPABLE = ("diverged", "locked_up")


@dataclass(frozen=True)
class MetricsParams:
    """``config/metrics.yaml``: how a shift is measured and the ``--check`` bounds."""

    converge_s: float = spec("nonneg", within=(0.0, 10.0), why="a wait after the IP start")  # estimation window starts this long after the IP start
    tp_release_fraction: float = spec("unit")  # clutch 1 released below this share of its torque at the request
    ip_timeout_factor: float = spec("positive", within=(1.0, 100.0), why="a factor on the planned IP")  # diverged: no lock-up within factor x planned IP
    max_abs_slip_error_rad_s: float = spec("positive", within=(1e-6, 1e4), why="a slip speed")  # diverged: |slip error| in the IP above this
    max_abs_drive_torque_error_nm: float = spec("positive", within=(1e-6, 1e5), why="a drive torque")  # diverged: |T_d error| in the IP above this
    wheel_radius_m: float = spec("positive", within=(0.05, 2.0), why="a wheel's rolling radius")  # vehicle speed = wheel radius x wheel speed
    jerk_filter_s: float = spec("nonneg", within=(0.0, 0.5), why="a moving mean of a few samples to a few hundred ms")  # moving mean of the vehicle acceleration before the jerk
    post_lockup_window_s: float = spec("positive", within=(1e-3, 10.0), why="a window after lock-up")  # T_d peak-to-peak window after lock-up
    lockup_slope_window_s: float = spec("positive", within=(1e-3, 1.0), why="a window before lock-up")  # slip slope window before lock-up
    bounds: CheckBounds = spec()  # what --check applies


def load_metrics_config(path: str | Path | None = None) -> MetricsParams:
    """Metrics settings (default ``config/metrics.yaml``); one ConfigError per bad file."""
    if path is None:
        return _default_params()
    return load_yaml(MetricsParams, path)


@functools.lru_cache(maxsize=1)
def _default_params() -> MetricsParams:
    return load_yaml(MetricsParams, CONFIG_DIR / "metrics.yaml")


def check_metrics(metrics: Mapping[str, Any], bounds: CheckBounds) -> list[tuple[str, str, Any, bool]]:
    """``(key, rule, value, ok)`` per bound, in the order max, min, equal."""
    out: list[tuple[str, str, Any, bool]] = []
    for key, lim in bounds.max.items():
        v = metrics.get(key)
        out.append((key, f"<= {lim:g}", v, isinstance(v, (int, float)) and v <= lim))
    for key, lim in bounds.min.items():
        v = metrics.get(key)
        out.append((key, f">= {lim:g}", v, isinstance(v, (int, float)) and v >= lim))
    for key, want in bounds.equal.items():
        v = metrics.get(key)
        out.append((key, f"== {'true' if want else 'false'}", v, v is want))
    return out


def format_check(results: Sequence[tuple[str, str, Any, bool]]) -> str:
    """One line per bound (``ok`` / ``MISS``) and a summary line."""
    lines = [f"check {'ok' if ok else 'MISS':<4} {key:<30} {_fmt(v):>10}  {rule}" for key, rule, v, ok in results]
    missed = sum(1 for *_, ok in results if not ok)
    lines.append(f"check: {len(results) - missed}/{len(results)} bounds met" + (f", {missed} missed" if missed else ""))
    return "\n".join(lines)


# -- helpers -------------------------------------------------------------------------------


def _col(trace: Any, name: str) -> np.ndarray:
    return np.asarray(trace[name], dtype=float)


def _rms(x: np.ndarray) -> float | None:
    x = x[~np.isnan(x)]
    if x.size == 0:
        return None
    return float(np.sqrt(np.mean(x * x)))


def _mean_std(x: np.ndarray) -> tuple[float | None, float | None]:
    """Mean and standard deviation (``RMS^2 = mean^2 + std^2``) of the finite values, or Nones."""
    x = x[~np.isnan(x)]
    if x.size == 0:
        return None, None
    return float(np.mean(x)), float(np.std(x))


def _peak(x: np.ndarray) -> float | None:
    x = x[~np.isnan(x)]
    return float(np.max(np.abs(x))) if x.size else None


def _first_time(t: np.ndarray, phase: np.ndarray, p: Phase) -> float | None:
    idx = np.flatnonzero(phase == int(p))
    return float(t[idx[0]]) if idx.size else None


def _finite_or_none(v: float | None) -> float | None:
    return v if v is not None and math.isfinite(v) else None


_SENSITIVITY: dict[tuple[str, str], float | None] = {}


def _sensitivity(cfg: Any, law: str) -> float | None:
    """``max_sensitivity_db``: a function of the controller configuration and law only (kept per
    process, so the runs of a campaign over plant samples compute it once)."""
    key = (repr(cfg), law)
    if key not in _SENSITIVITY:
        if len(_SENSITIVITY) >= 64:
            _SENSITIVITY.clear()
        _SENSITIVITY[key] = _sensitivity_uncached(cfg, law)
    return _SENSITIVITY[key]


def _sensitivity_uncached(cfg: Any, law: str) -> float | None:
    try:
        from brdct_hil.control import design
    except ImportError:  # pragma: no cover
        return None
    fn = getattr(design, "max_disturbance_sensitivity_db", None)
    if fn is None or cfg is None:
        return None
    value = fn(cfg, law)
    return None if value is None else _finite_or_none(float(value))


#: A signal whose std over the window is below this fraction of its peak magnitude counts as
#: constant: a skill against a constant says nothing there (a constant road load's T_v varies by
#: ~0.01 % with the aero term; the skill came out as -430).
SKILL_MIN_REL_STD = 0.005


def _skill(err_rms: float | None, signal: np.ndarray) -> float | None:
    """``1 - RMS(err) / std(signal)``: skill against the best constant (the window mean); None
    when the signal is (nearly) constant, ``std < SKILL_MIN_REL_STD * max|signal|``."""
    s = signal[~np.isnan(signal)]
    if err_rms is None or s.size < 2:
        return None
    std = float(np.std(s))
    floor = max(SKILL_MIN_REL_STD * float(np.max(np.abs(s))), 1e-12)
    return 1.0 - err_rms / std if std > floor else None


def _pct(err: float | None, peak: float | None) -> float | None:
    return 100.0 * err / peak if err is not None and peak else None


# -- phases from the plant truth -------------------------------------------------------------


@dataclass
class _Phases:
    t_req: float | None = None
    t_rel: float | None = None
    t_lock: float | None = None
    i_req: int | None = None
    i_lock: int | None = None


def _measure_phases(trace: Any, t: np.ndarray, phase: np.ndarray, p: MetricsParams) -> _Phases:
    out = _Phases()
    req = np.flatnonzero(phase == int(Phase.TORQUE_PHASE))
    if not req.size:
        return out
    i = int(req[0])
    out.i_req, out.t_req = i, float(t[i])
    tc1 = np.abs(_col(trace, "t_c1_nm"))
    rel = np.flatnonzero((np.arange(t.size) > i) & (tc1 <= p.tp_release_fraction * tc1[i]))
    if rel.size:
        out.t_rel = float(t[rel[0]])
    locked = _col(trace, "locked2") > 0.5
    if locked[-1]:
        unlocked = np.flatnonzero(~locked)
        j = int(unlocked[-1]) + 1 if unlocked.size else 0
        if j > i:
            out.i_lock, out.t_lock = j, float(t[j])
    return out


def _no_shift_reason(trace: Any, t: np.ndarray, cfg: Any) -> str:
    w_c1 = _col(trace, "w_c1_rad_s")
    if not t.size:
        return "the trace is empty"
    peak_rpm = float(np.nanmax(w_c1)) / RPM
    shift = getattr(cfg, "shift", None)
    if shift is not None and peak_rpm < shift.trigger_clutch1_rpm:
        return f"clutch-1 speed peaked at {peak_rpm:.0f} rpm < {shift.trigger_clutch1_rpm:g} rpm shift point"
    return f"the controller never entered the torque phase (clutch-1 speed peaked at {peak_rpm:.0f} rpm)"


# -- the metrics -----------------------------------------------------------------------------


def _ip_window(t: np.ndarray, ip: np.ndarray, ph: _Phases) -> np.ndarray:
    """The rows the tracking and estimation figures cover: the controller's inertia-phase rows (where
    the references exist) inside the IP measured on the truth, clutch-1 release to clutch-2 lock-up
    (rows after the lock-up, where slip and its reference are both ~0, would flatter the RMS);
    without a release or a lock-up the controller's rows from / up to there."""
    win = ip.copy()
    if ph.t_rel is not None:
        win &= t >= ph.t_rel - 1e-9
    if ph.t_lock is not None:
        win &= t < ph.t_lock - 1e-9
    return win


def _tracking(trace: Any, ip: np.ndarray) -> dict[str, Any]:
    slip_err = _col(trace, "slip_rad_s") - _col(trace, "slip_ref_rad_s")
    td_err = _col(trace, "t_d_nm") - _col(trace, "t_d_ref_nm")
    if not ip.any():
        return {"slip_err": slip_err, "td_err": td_err}
    return {
        "slip_err": slip_err,
        "td_err": td_err,
        "rms_slip_error_rad_s": _rms(slip_err[ip]),
        "rms_drive_torque_error_nm": _rms(td_err[ip]),
        "max_abs_slip_error_rad_s": _peak(slip_err[ip]),
        "max_abs_drive_torque_error_nm": _peak(td_err[ip]),
    }


def _estimation(trace: Any, win: np.ndarray) -> dict[str, Any]:
    if not win.any():
        return {}
    d, d_hat = _col(trace, "d_n")[win], _col(trace, "d_hat_n")[win]
    tv, tv_hat = _col(trace, "t_v_nm")[win], _col(trace, "t_v_hat_nm")[win]
    rms_d, rms_tv = _rms(d_hat - d), _rms(tv_hat - tv)
    peak_d, peak_tv = _peak(d), _peak(tv)
    (mean_d, std_d), (mean_tv, std_tv) = _mean_std(d_hat - d), _mean_std(tv_hat - tv)
    return {
        "rms_d_error_n": rms_d,
        "rms_tv_error_nm": rms_tv,
        "peak_abs_d_n": peak_d,
        "peak_abs_tv_nm": peak_tv,
        "d_error_pct_of_peak": _pct(rms_d, peak_d),
        "tv_error_pct_of_peak": _pct(rms_tv, peak_tv),
        "skill_d": _skill(rms_d, d),
        "skill_tv": _skill(rms_tv, tv),
        "d_error_mean_n": mean_d,
        "d_error_std_n": std_d,
        "d_error_std_pct_of_peak": _pct(std_d, peak_d),
        "tv_error_mean_nm": mean_tv,
        "tv_error_std_nm": std_tv,
    }


def _shift_quality(trace: Any, t: np.ndarray, ph: _Phases, p: MetricsParams) -> dict[str, Any]:
    if ph.i_req is None or t.size < 3:
        return {}
    out: dict[str, Any] = {}
    dt = float(np.median(np.diff(t)))
    w_ps = _col(trace, "w_ps_rad_s")
    seg = slice(ph.i_req, None)
    steps = np.diff(t[seg], append=t[-1])
    for k in (1, 2):
        power = np.abs(_col(trace, f"t_c{k}_nm") * (w_ps - _col(trace, f"w_c{k}_rad_s")))[seg]
        out[f"friction_energy_c{k}_j"] = float(np.sum(power * steps))
    t_end = t[-1] if ph.t_lock is None else min(t[-1], ph.t_lock + p.post_lockup_window_s)
    accel = np.gradient(_col(trace, "w_v_rad_s"), t) * p.wheel_radius_m
    n = max(1, round(p.jerk_filter_s / dt))
    if 2 * n >= t.size:  # the moving mean's edges cover the whole trace: no jerk figure
        return out
    if n > 1:
        accel = np.convolve(accel, np.ones(n) / n, mode="same")
    jerk = np.gradient(accel, t)
    win = (t >= ph.t_req) & (t <= t_end + 1e-9)
    # keep clear of the moving mean's edges
    win[: n] = False
    win[t.size - n:] = False
    if win.any():
        out["peak_jerk_m_s3"] = _peak(jerk[win])
        out["rms_jerk_m_s3"] = _rms(jerk[win])
    if ph.t_lock is not None:
        if t[-1] >= ph.t_lock + p.post_lockup_window_s - 0.5 * dt:
            td = _col(trace, "t_d_nm")[(t >= ph.t_lock) & (t <= ph.t_lock + p.post_lockup_window_s + 1e-9)]
            out["post_lockup_td_p2p_nm"] = float(np.max(td) - np.min(td))
        before = np.flatnonzero((t >= ph.t_lock - p.lockup_slope_window_s - 1e-9) & (t < ph.t_lock))
        if before.size >= 2:
            slip = _col(trace, "slip_rad_s")
            a, b = int(before[0]), int(before[-1])
            out["slip_accel_at_lockup_rad_s2"] = float((slip[b] - slip[a]) / (t[b] - t[a]))
    return out


def _phase_codes(trace: Any) -> np.ndarray:
    """The controller's phase column as whole codes (a missing value: -1)."""
    return np.rint(np.nan_to_num(_col(trace, "phase"), nan=-1.0))


def _break_away(trace: Any, t: np.ndarray, ph: _Phases) -> str | None:
    """Clutch 2 locked after the request, then slipped again under the controller's lock-up or second gear and
    was still slipping at the end of the trace (a review: a weak clamp force locked at 1.80 s, broke away at
    1.9 s and slipped up to 4.4 rad/s in SECOND_GEAR, and a trace ending 5 ms before the lock-up deadline was
    "not diverged"). Any such unlock counts, not only the first after the request (a second review: a 3 ms stick
    in the IP hid the later break-away). An abort's safe state opening the clutch is not a break-away."""
    if ph.t_req is None or ph.t_lock is not None or ph.i_req is None:
        return None
    locked = _col(trace, "locked2") > 0.5
    if locked[-1]:
        return None
    phase = _phase_codes(trace)
    unlocks = np.flatnonzero(locked[:-1] & ~locked[1:]) + 1  # rows where clutch 2 stops holding
    unlocks = unlocks[(unlocks > ph.i_req) & np.isin(phase[unlocks], (int(Phase.LOCKUP), int(Phase.SECOND_GEAR)))]
    if not unlocks.size:
        return None
    k = int(unlocks[-1])
    before = np.flatnonzero(~locked[:k])
    j = int(before[-1]) + 1 if before.size else 0  # the start of the lock that broke there
    return (f"clutch 2 locked at t = {t[j]:.3f} s and broke away at t = {t[k]:.3f} s in {Phase(int(phase[k])).name}; "
            f"still slipping at the end ({abs(_col(trace, 'slip_rad_s')[-1]):.3g} rad/s)")


def _divergence(trace: Any, t: np.ndarray, ph: _Phases, track: dict[str, Any], ip: np.ndarray, cfg: Any,
                p: MetricsParams) -> str | None:
    """Why the shift diverged, or None (see the module doc)."""
    keys = _keys(trace)
    for c in _FINITE_COLUMNS:
        if c in keys:
            bad = np.flatnonzero(~np.isfinite(_col(trace, c)))
            if bad.size:
                return f"non-finite {c} at t = {t[bad[0]]:.4f} s"
    for name, key in (("slip", "slip_err"), ("T_d", "td_err")):
        bad = np.flatnonzero(ip & ~np.isfinite(track[key]))
        if bad.size:
            return f"non-finite {name} error at t = {t[bad[0]]:.4f} s"
    if ph.t_req is None:
        return None
    broke = _break_away(trace, t, ph)
    if broke is not None:
        return broke
    shift = getattr(cfg, "shift", None)
    if shift is not None:
        start = ph.t_rel if ph.t_rel is not None else ph.t_req + shift.tp_duration_s
        deadline = start + p.ip_timeout_factor * shift.ip_duration_s
        if ph.t_lock is None and t[-1] >= deadline:
            aborted = np.flatnonzero(_phase_codes(trace) == int(Phase.ABORTED))
            why = f" (shift aborted at t = {t[aborted[0]]:.3f} s)" if aborted.size else ""
            return f"no clutch-2 lock-up within {p.ip_timeout_factor:g} x the planned {shift.ip_duration_s:g} s IP (by t = {deadline:.3f} s){why}"
        if ph.t_lock is not None and ph.t_lock > deadline:
            return f"clutch 2 locked at t = {ph.t_lock:.3f} s, after {p.ip_timeout_factor:g} x the planned {shift.ip_duration_s:g} s IP"
    for key, bound, unit in (("max_abs_slip_error_rad_s", p.max_abs_slip_error_rad_s, "rad/s"),
                             ("max_abs_drive_torque_error_nm", p.max_abs_drive_torque_error_nm, "N m")):
        v = track.get(key)
        if v is not None and v > bound:
            return f"{key} {v:.3g} {unit} > bound {bound:g} {unit}"
    return None


def compute_metrics(
    trace: Any,
    cfg: Any,
    law: str,
    *,
    params: MetricsParams | None = None,
    scenario: str = "default",
    sensor_set: str = "default",
    max_sensitivity_db: Any = _AUTO,
    sensor_tare: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``metrics.json`` of one shift (keys :data:`METRIC_KEYS`, in that order); see the module doc.

    ``cfg``: the controller config (the planned TP/IP and the shift point come from ``cfg.shift``);
    ``params``: :class:`MetricsParams` (default ``config/metrics.yaml``); ``sensor_tare``: the core's
    first-gear tare (:meth:`brdct_hil.control.tare.SensorTare.report`), added as key ``sensor_tare``
    after :data:`METRIC_KEYS` (None: the tare is off, no such key).
    """
    p = params if params is not None else _default_params()
    t = _col(trace, "t_s")
    phase = _phase_codes(trace).astype(int)
    ip = phase == int(Phase.INERTIA_PHASE)
    ph = _measure_phases(trace, t, phase, p) if t.size else _Phases()
    win = _ip_window(t, ip, ph)
    t_win = float(t[win][0]) if win.any() else None
    track = _tracking(trace, win)
    est = _estimation(trace, win & (t >= t_win + p.converge_s - 1e-9)) if t_win is not None else {}
    quality = _shift_quality(trace, t, ph, p)
    why = _divergence(trace, t, ph, track, win, cfg, p) if t.size else None
    sens = _sensitivity(cfg, law) if max_sensitivity_db is _AUTO else max_sensitivity_db
    values: dict[str, Any] = {**{k: v for k, v in track.items() if k in METRIC_KEYS}, **est, **quality}
    out: dict[str, Any] = {k: _finite_or_none(values.get(k)) for k in _NUMERIC_KEYS}
    out.update(
        law=law,
        scenario=scenario,
        sensor_set=sensor_set,
        max_sensitivity_db=sens,
        shift_started=ph.t_req is not None,
        no_shift_reason=None if ph.t_req is not None else _no_shift_reason(trace, t, cfg),
        locked_up=ph.t_lock is not None,
        tp_duration_s=None if ph.t_req is None or ph.t_rel is None else ph.t_rel - ph.t_req,
        ip_duration_s=None if ph.t_rel is None or ph.t_lock is None else ph.t_lock - ph.t_rel,
        lockup_time_s=ph.t_lock,
        shift_time_s=None if ph.t_req is None or ph.t_lock is None else ph.t_lock - ph.t_req,
        diverged=why is not None,
        diverged_reason=why,
    )
    doc = {k: out[k] for k in METRIC_KEYS}
    if sensor_tare is not None:
        doc["sensor_tare"] = dict(sensor_tare)
    return doc


def _keys(trace: Any) -> Sequence[str]:
    cols = getattr(trace, "columns", None)
    if cols is not None:
        return tuple(cols)
    if isinstance(trace, Mapping):
        return tuple(trace.keys())
    return ()


# -- trace CSV -----------------------------------------------------------------------------


def write_trace_csv(trace: Any, path: str | Path, columns: Sequence[str] | None = None) -> Path:
    """``trace.csv``: header of ``columns`` (default the trace's own, i.e. TRACE_COLUMNS), one row
    per sample, floats as ``repr`` (exact round trip, byte-identical for identical runs)."""
    if columns is None:
        columns = _keys(trace)
        if not columns:
            from brdct_hil.simulate import TRACE_COLUMNS

            columns = TRACE_COLUMNS
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    data = [trace[c] for c in columns]
    with open(p, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for row in zip(*data):
            w.writerow([repr(float(v)) for v in row])
    return p


def read_trace_csv(path: str | Path) -> dict[str, list[float]]:
    """Columns of a trace CSV written by :func:`write_trace_csv` (floats)."""
    with open(path, newline="", encoding="utf-8") as f:
        r = csv.reader(f)
        head = next(r)
        cols: list[list[float]] = [[] for _ in head]
        for row in r:
            for c, v in zip(cols, row):
                c.append(float(v))
    return dict(zip(head, cols))


# -- table ---------------------------------------------------------------------------------

_UNITS = {
    "rms_slip_error_rad_s": "rad/s",
    "rms_drive_torque_error_nm": "N m",
    "rms_d_error_n": "N",
    "rms_tv_error_nm": "N m",
    "peak_abs_d_n": "N",
    "peak_abs_tv_nm": "N m",
    "tp_duration_s": "s",
    "ip_duration_s": "s",
    "max_sensitivity_db": "dB",
    "lockup_time_s": "s",
    "shift_time_s": "s",
    "max_abs_slip_error_rad_s": "rad/s",
    "max_abs_drive_torque_error_nm": "N m",
    "d_error_pct_of_peak": "%",
    "tv_error_pct_of_peak": "%",
    "d_error_mean_n": "N",
    "d_error_std_n": "N",
    "d_error_std_pct_of_peak": "%",
    "tv_error_mean_nm": "N m",
    "tv_error_std_nm": "N m",
    "peak_jerk_m_s3": "m/s^3",
    "rms_jerk_m_s3": "m/s^3",
    "friction_energy_c1_j": "J",
    "friction_energy_c2_j": "J",
    "post_lockup_td_p2p_nm": "N m",
    "slip_accel_at_lockup_rad_s2": "rad/s^2",
}


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_metrics_table(metrics: Mapping[str, Any], reference: Mapping[str, Any] | None = None, ref_label: str = "offline") -> str:
    """Aligned text table of ``metrics`` (optionally beside a reference run and the % difference)."""
    head = f"{'metric':<30} {'value':>12}"
    if reference is not None:
        head += f" {ref_label:>12} {'diff %':>8}"
    lines = [head, "-" * len(head)]
    for key in (k for k in METRIC_KEYS if k in metrics):
        v = metrics[key]
        line = f"{key:<30} {_fmt(v):>12}"
        if reference is not None:
            r = reference.get(key)
            diff = ""
            if isinstance(v, float) and isinstance(r, float) and not isinstance(v, bool) and r != 0:
                diff = f"{100.0 * (v - r) / abs(r):+.1f}"
            line += f" {_fmt(r):>12} {diff:>8}"
        unit = _UNITS.get(key)
        lines.append(line + (f"  {unit}" if unit else ""))
    tare = metrics.get("sensor_tare")
    if tare is not None:  # controller.yaml tare (design decision 17): what the run's readings lost
        lines.append(f"{'sensor_tare':<30} " + describe_tare(tare))
    return "\n".join(lines)


def print_metrics_table(metrics: Mapping[str, Any], reference: Mapping[str, Any] | None = None, ref_label: str = "offline") -> None:
    print(format_metrics_table(metrics, reference, ref_label))


def run_verdict(metrics: Mapping[str, Any], bounds: CheckBounds | None, command: str, *, safe_state: str | None = None) -> int:
    """Exit code of a scored run, printing why it is not 0.

    1 with one line on stderr when the shift never started (``no_shift_reason``), unless the
    controller was taken to its safe state (``safe_state``: why; then the missing shift is that
    defined reaction and only noted); with ``bounds`` (``--check``) the bounds are printed and a
    missed one gives 1; else 0.
    """
    code = 0
    if not metrics.get("shift_started") and safe_state is not None:
        LOG.warning("%s: no shift: the controller went to its safe state (%s)", command, safe_state)
    elif not metrics.get("shift_started"):
        print(f"brdct-hil {command}: error: scenario {metrics.get('scenario')!r} cannot shift: {metrics.get('no_shift_reason')}", file=sys.stderr)
        code = 1
    if bounds is not None:
        results = check_metrics(metrics, bounds)
        print(format_check(results))
        if not all(ok for *_, ok in results):
            code = 1
    return code
