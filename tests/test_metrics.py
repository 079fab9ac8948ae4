"""Metrics that can fail (issue 11.1): every failure path on a constructed case.

Synthetic traces (one row per ms, the phases of the default shift) test the definitions against
hand-computed numbers; a few closed-loop runs test that the paths fire on real runs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from brdct_hil import cli
from brdct_hil.control.shift import RPM, Phase
from brdct_hil.errors import ConfigError
from brdct_hil.metrics import (
    METRIC_KEYS,
    CheckBounds,
    CheckOverride,
    check_metrics,
    compute_metrics,
    load_metrics_config,
)
from brdct_hil.simulate import TRACE_COLUMNS, run_offline

OLD_KEYS = ("law", "rms_slip_error_rad_s", "rms_drive_torque_error_nm", "rms_d_error_n", "rms_tv_error_nm", "peak_abs_d_n",
            "peak_abs_tv_nm", "tp_duration_s", "ip_duration_s", "diverged", "max_sensitivity_db")  # fmt: skip

DT = 0.001
T_REQ, T_IP, T_LOCK_CTRL, T_SECOND = 0.5, 1.0, 1.8, 1.9  # controller phase changes of the synthetic shift
T_REL, T_LOCK = 1.05, 1.85  # its truth: clutch-1 release, clutch-2 lock-up (synthetic()'s defaults)


def synthetic(t_end: float = 2.6, t_release: float = 1.05, t_lock: float = 1.85) -> dict[str, np.ndarray]:
    """A trace of the default shift's shape: clutch 1 carries 14 N m until ``t_release``, the slip
    falls linearly to 0 at ``t_lock`` (clutch 2 locks there), references equal the truth."""
    t = np.round(np.arange(0.0, t_end, DT), 9)
    n = t.size
    tr = {c: np.zeros(n) for c in TRACE_COLUMNS}
    tr["t_s"] = t
    tr["phase"] = np.select([t < T_REQ, t < T_IP, t < T_LOCK_CTRL, t < T_SECOND], [0, 1, 2, 3], 4).astype(float)
    w_c2 = np.full(n, 60.0)
    slip = np.clip(16.0 * (t_lock - t) / (t_lock - T_IP), 0.0, 16.0)
    tr["w_c2_rad_s"], tr["slip_rad_s"], tr["w_ps_rad_s"] = w_c2, slip, w_c2 + slip
    tr["w_c1_rad_s"] = w_c2 * 15.4 / 8.34
    tr["w_v_rad_s"] = w_c2 / 8.34
    tr["t_c1_nm"] = np.where(t < t_release, 14.0, 0.0)
    tr["t_c2_nm"] = np.where(t >= t_release, 18.0, 0.0)
    tr["locked2"] = (t >= t_lock).astype(float)
    ip = tr["phase"] == 2
    tr["slip_ref_rad_s"] = np.where(ip, slip, np.nan)
    tr["t_d_nm"] = np.full(n, 150.0)
    tr["t_d_ref_nm"] = np.where(ip, 150.0, np.nan)
    tr["t_v_nm"] = 100.0 + 50.0 * t
    tr["t_v_hat_nm"] = tr["t_v_nm"] + 2.0
    tr["d_n"] = np.where(ip, 10.0 * np.sin(7.0 * t), np.nan)
    tr["d_hat_n"] = np.nan_to_num(tr["d_n"])
    return tr


def metrics(tr: dict, ctrl_cfg, **kw):  # type: ignore[no-untyped-def]
    return compute_metrics(tr, ctrl_cfg, "proposed", max_sensitivity_db=None, **kw)


@pytest.fixture(scope="module")
def params():  # type: ignore[no-untyped-def]
    return load_metrics_config()


# -- keys and phases -------------------------------------------------------------------------


def test_keys_keep_the_old_ones_and_add_labels(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    m = metrics(synthetic(), ctrl_cfg, scenario="s1", sensor_set="ideal")
    assert tuple(m) == METRIC_KEYS and METRIC_KEYS[: len(OLD_KEYS)] == OLD_KEYS
    assert m["scenario"] == "s1" and m["sensor_set"] == "ideal"
    json.dumps(m, allow_nan=False)  # no NaN anywhere


def test_phases_are_measured_on_the_plant_truth_not_the_timers(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """The controller's phases change at 0.5 / 1.0 / 1.8 s whatever happens; the measured TP ends
    when clutch-1 torque is released and the IP when clutch 2 is locked."""
    m = metrics(synthetic(t_release=1.2, t_lock=2.1), ctrl_cfg)
    assert m["shift_started"] and m["locked_up"]
    assert m["tp_duration_s"] == pytest.approx(0.7, abs=1e-9)
    assert m["ip_duration_s"] == pytest.approx(0.9, abs=1e-9)
    assert m["lockup_time_s"] == pytest.approx(2.1, abs=1e-9)
    assert m["shift_time_s"] == pytest.approx(1.6, abs=1e-9)


def test_release_threshold_is_a_share_of_the_clutch_1_torque_at_the_request(ctrl_cfg, params) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic()
    t = tr["t_s"]
    tr["t_c1_nm"] = np.where(t < 1.05, 14.0, np.where(t < 1.15, 1.0, 0.5))  # 7 %, then 3.6 % of 14 N m
    m = metrics(tr, ctrl_cfg, params=params)
    assert params.tp_release_fraction == 0.05
    assert m["tp_duration_s"] == pytest.approx(0.65, abs=1e-9)


# -- diverged ----------------------------------------------------------------------------------


def test_no_lockup_within_twice_the_planned_ip_is_diverged(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """The controller's phase machine still reaches SECOND_GEAR (it used to be the whole test)."""
    tr = synthetic(t_end=3.0)  # beyond release 1.05 s + 2 x 0.8 s
    tr["locked2"][:] = 0.0
    assert tr["phase"][-1] == int(Phase.SECOND_GEAR)
    m = metrics(tr, ctrl_cfg)
    assert m["locked_up"] is False and m["ip_duration_s"] is None and m["lockup_time_s"] is None
    assert m["diverged"] is True and "no clutch-2 lock-up within 2 x the planned 0.8 s IP" in m["diverged_reason"]


def test_an_aborted_shift_without_lockup_says_so(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic(t_end=3.0)
    tr["locked2"][:] = 0.0
    tr["phase"][tr["t_s"] >= 1.2] = float(Phase.ABORTED)
    m = metrics(tr, ctrl_cfg)
    assert m["diverged"] is True and m["diverged_reason"].endswith("(shift aborted at t = 1.200 s)")


def test_lockup_too_late_is_diverged_and_a_short_trace_is_not_judged(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    late = metrics(synthetic(t_end=3.0, t_lock=2.7), ctrl_cfg)  # release 1.05 + 2 x 0.8 = 2.65 s
    assert late["locked_up"] and late["diverged"] and "after 2 x the planned" in late["diverged_reason"]
    short = synthetic(t_end=2.0)
    short["locked2"][:] = 0.0
    m = metrics(short, ctrl_cfg)  # ends before 2.65 s: not locked, not (yet) diverged
    assert m["locked_up"] is False and m["diverged"] is False


def test_lockup_that_breaks_away_again_has_not_locked_up(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic(t_end=3.0)
    tr["locked2"][tr["t_s"] >= 2.4] = 0.0
    m = metrics(tr, ctrl_cfg)
    assert m["locked_up"] is False and m["diverged"] is True


def test_a_break_away_in_second_gear_is_diverged_however_short_the_trace(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """A review: a weak clamp locked, broke away in SECOND_GEAR and slipped to the end of a trace that ended 5 ms
    before the lock-up deadline: not locked up and "not diverged" (exit 0 with the locked_up bound dropped)."""
    tr = synthetic(t_end=2.6)  # the deadline: release 1.05 + 2 x 0.8 = 2.65 s, after the trace's end
    broke = tr["t_s"] >= 1.95
    tr["locked2"][broke] = 0.0
    tr["slip_rad_s"][broke] = 4.0 * (tr["t_s"][broke] - 1.95)
    m = metrics(tr, ctrl_cfg)
    assert m["locked_up"] is False and m["diverged"] is True, m
    assert m["diverged_reason"].startswith("clutch 2 locked at t = 1.850 s and broke away at t = 1.950 s in SECOND_GEAR"), m
    # a short stick in the IP before it does not hide the break-away (a second review)
    stick = tr.copy()
    stick["locked2"] = tr["locked2"].copy()
    stick["locked2"][(tr["t_s"] >= 1.700) & (tr["t_s"] < 1.703)] = 1.0
    m = metrics(stick, ctrl_cfg)
    assert m["diverged"] is True and "broke away at t = 1.950 s in SECOND_GEAR" in m["diverged_reason"], m
    # an abort's safe state opening the clutch after the lock-up is no break-away (nor a lock-up: the trace ends open)
    tr["phase"][broke] = float(Phase.ABORTED)
    m = metrics(tr, ctrl_cfg)
    assert m["locked_up"] is False and m["diverged"] is False, m


def test_a_scenario_cannot_drop_the_lock_up_bound() -> None:
    errors = CheckOverride(drop=["locked_up", "post_lockup_td_p2p_nm"]).check()
    assert any(key == "drop" and "cannot drop locked_up" in why for key, why in errors), errors
    assert CheckOverride(equal={"locked_up": False}).check() == []  # a case expecting no lock-up says so


def test_nan_state_is_diverged_with_where(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic()
    tr["w_ps_rad_s"][1400] = math.nan
    m = metrics(tr, ctrl_cfg)
    assert m["diverged"] is True and m["diverged_reason"] == "non-finite w_ps_rad_s at t = 1.4000 s"


def test_tracking_error_beyond_the_configured_bound_is_diverged(ctrl_cfg, params) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic()
    ip = tr["phase"] == 2
    tr["slip_rad_s"] = tr["slip_rad_s"] + np.where(ip, 2.0, 0.0)  # 2 rad/s off in the IP (a limit cycle's size)
    m = metrics(tr, ctrl_cfg, params=params)
    assert m["diverged"] is True and m["diverged_reason"] == "max_abs_slip_error_rad_s 2 rad/s > bound 1.5 rad/s"
    loose = dataclasses.replace(params, max_abs_slip_error_rad_s=2.5)
    assert metrics(tr, ctrl_cfg, params=loose)["diverged"] is False
    tr2 = synthetic()
    tr2["t_d_nm"] = tr2["t_d_nm"] + np.where(tr2["phase"] == 2, 70.0, 0.0)
    m2 = metrics(tr2, ctrl_cfg, params=params)
    assert m2["diverged"] is True and m2["diverged_reason"].startswith("max_abs_drive_torque_error_nm 70")


def test_a_shift_that_never_starts_says_why_and_has_not_diverged(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic()
    tr["phase"][:] = 0.0
    tr["w_c1_rad_s"][:] = 257.0 * RPM
    m = metrics(tr, ctrl_cfg)
    assert m["shift_started"] is False and m["diverged"] is False and m["locked_up"] is False
    assert m["no_shift_reason"] == "clutch-1 speed peaked at 257 rpm < 300 rpm shift point"
    assert m["rms_slip_error_rad_s"] is None and m["tp_duration_s"] is None


# -- shift quality and estimation ----------------------------------------------------------------


def test_friction_energy_per_clutch(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic()
    m = metrics(tr, ctrl_cfg)
    # clutch 2 carries 18 N m from 1.05 s; its slip 16 (1.85 - t) / 0.85 rad/s reaches 0 at 1.85 s:
    # integral = 18 x 16 / 0.85 x 0.8^2 / 2 = 108.4 J
    assert m["friction_energy_c2_j"] == pytest.approx(18.0 * 16.0 / 0.85 * 0.8**2 / 2.0, rel=2e-3)
    t = tr["t_s"]
    # clutch 1 slips w_ps - w_c1 while it carries 14 N m: synthetic w_c1 differs from w_ps
    expect1 = float(np.sum(np.where((t >= T_REQ) & (t < 1.05), 14.0 * np.abs(tr["w_ps_rad_s"] - tr["w_c1_rad_s"]), 0.0)) * DT)
    assert m["friction_energy_c1_j"] == pytest.approx(expect1, rel=1e-9)


def test_vehicle_jerk_from_the_wheel_speed(ctrl_cfg, params) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic()
    t = tr["t_s"]
    jerk = 2.0  # m/s^3 from the request on: a = j (t - t_req), w_v = j (t - t_req)^2 / 2 / r
    tau = np.clip(t - T_REQ, 0.0, None)
    tr["w_v_rad_s"] = 5.0 + jerk * tau**2 / 2.0 / params.wheel_radius_m
    m = metrics(tr, ctrl_cfg, params=params)
    assert m["peak_jerk_m_s3"] == pytest.approx(jerk, rel=0.05)
    assert m["rms_jerk_m_s3"] == pytest.approx(jerk, rel=0.05)
    tr["w_v_rad_s"] = 5.0 + np.where(t >= 1.3, 0.01, 0.0)  # a 0.01 rad/s wheel-speed step: a jerk spike
    assert metrics(tr, ctrl_cfg, params=params)["peak_jerk_m_s3"] > 10.0


def test_post_lockup_drive_torque_peak_to_peak_and_slip_slope(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic()
    t = tr["t_s"]
    after = t >= 1.85
    tr["t_d_nm"] = np.where(after, 150.0 + 8.0 * np.sin(2 * np.pi * 3.0 * (t - 1.85)), 150.0)
    m = metrics(tr, ctrl_cfg)
    assert m["post_lockup_td_p2p_nm"] == pytest.approx(16.0, rel=1e-3)  # 3 Hz: a full period in 0.5 s
    assert m["slip_accel_at_lockup_rad_s2"] == pytest.approx(-16.0 / 0.85, rel=1e-6)
    assert metrics(synthetic(t_end=2.2), ctrl_cfg)["post_lockup_td_p2p_nm"] is None  # window not complete


def test_estimation_skill_against_a_constant(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    tr = synthetic()
    t = tr["t_s"]
    win = (tr["phase"] == 2) & (t >= T_REL + 0.1 - 1e-9) & (t < T_LOCK - 1e-9)
    m = metrics(tr, ctrl_cfg)
    std_tv = float(np.std(tr["t_v_nm"][win]))
    assert m["rms_tv_error_nm"] == pytest.approx(2.0) and m["skill_tv"] == pytest.approx(1.0 - 2.0 / std_tv)
    assert m["skill_d"] == pytest.approx(1.0) and m["d_error_pct_of_peak"] == pytest.approx(0.0)
    tr["t_v_hat_nm"] = np.full(t.size, float(np.mean(tr["t_v_nm"][win])))  # the best constant: skill 0
    assert metrics(tr, ctrl_cfg)["skill_tv"] == pytest.approx(0.0, abs=1e-9)
    tr["t_v_hat_nm"] = tr["t_v_nm"] + 3.0 * std_tv  # an offset: 3 x worse than the constant
    m = metrics(tr, ctrl_cfg)
    assert m["skill_tv"] == pytest.approx(-2.0)
    assert m["tv_error_pct_of_peak"] == pytest.approx(100.0 * 3.0 * std_tv / m["peak_abs_tv_nm"])
    # a (nearly) constant load: std 0.01 % of the level; the skill against a constant means nothing there
    tr["t_v_nm"] = 112.0 + 0.011 * np.sin(t)
    tr["t_v_hat_nm"] = tr["t_v_nm"] + 2.0
    m = metrics(tr, ctrl_cfg)
    assert m["skill_tv"] is None and m["rms_tv_error_nm"] == pytest.approx(2.0)


def test_tracking_and_estimation_cover_the_truths_ip_only(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """The window is the controller's inertia-phase rows inside release -> lock-up of the truth: an
    error before the release or after the lock-up (still the controller's IP) counts nowhere."""
    base = metrics(synthetic(t_lock=1.75), ctrl_cfg)
    tr = synthetic(t_lock=1.75)
    t = tr["t_s"]
    outside = (tr["phase"] == 2) & ((t < T_REL - 1e-9) | (t >= 1.75 - 1e-9))
    assert outside.sum() == 50 + 50  # 1.00-1.05 and 1.75-1.80
    tr["slip_rad_s"] = tr["slip_rad_s"] + np.where(outside, 5.0, 0.0)
    tr["t_v_hat_nm"] = tr["t_v_hat_nm"] + np.where(outside, 50.0, 0.0)
    m = metrics(tr, ctrl_cfg)
    for k in ("rms_slip_error_rad_s", "max_abs_slip_error_rad_s", "rms_tv_error_nm"):
        assert m[k] == base[k], k
    assert m["diverged"] is False  # 5 rad/s outside the IP is not a divergence of the IP
    tr["slip_rad_s"][(t >= 1.5) & (t < 1.51)] += 2.0  # inside: counted
    m = metrics(tr, ctrl_cfg)
    assert m["max_abs_slip_error_rad_s"] == pytest.approx(2.0) and m["diverged"] is True


def test_estimation_error_splits_into_mean_and_std(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """An offset and a fluctuation are told apart: RMS^2 = mean^2 + std^2, each in its own key."""
    tr = synthetic()
    t = tr["t_s"]
    rng = np.random.default_rng(7)
    noise = rng.normal(0.0, 0.5, t.size)
    tr["d_hat_n"] = np.nan_to_num(tr["d_n"]) - 2.0 + noise  # a load cell reading 2 N high: d_hat 2 N low
    win = (tr["phase"] == 2) & (t >= T_REL + 0.1 - 1e-9) & (t < T_LOCK - 1e-9) & np.isfinite(tr["d_n"])
    m = metrics(tr, ctrl_cfg)
    e = noise[win] - 2.0
    assert m["d_error_mean_n"] == pytest.approx(float(np.mean(e))) and m["d_error_mean_n"] == pytest.approx(-2.0, abs=0.1)
    assert m["d_error_std_n"] == pytest.approx(float(np.std(e))) and m["d_error_std_n"] == pytest.approx(0.5, rel=0.15)
    assert m["rms_d_error_n"] ** 2 == pytest.approx(m["d_error_mean_n"] ** 2 + m["d_error_std_n"] ** 2)
    assert m["d_error_std_pct_of_peak"] == pytest.approx(100.0 * m["d_error_std_n"] / m["peak_abs_d_n"])
    assert m["d_error_std_pct_of_peak"] < m["d_error_pct_of_peak"]  # the offset is in the RMS, not in the std
    # T_v: a pure offset has no std; a pure fluctuation no mean
    tr["t_v_hat_nm"] = tr["t_v_nm"] + 3.0
    m = metrics(tr, ctrl_cfg)
    assert m["tv_error_mean_nm"] == pytest.approx(3.0) and m["tv_error_std_nm"] == pytest.approx(0.0, abs=1e-9)
    tr["t_v_hat_nm"] = tr["t_v_nm"] + np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)
    m = metrics(tr, ctrl_cfg)
    assert abs(m["tv_error_mean_nm"]) < 0.01 and m["tv_error_std_nm"] == pytest.approx(1.0, rel=0.01)


# -- check bounds ----------------------------------------------------------------------------------


def test_check_bounds_can_miss(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    m = metrics(synthetic(), ctrl_cfg)
    bounds = CheckBounds(max={"rms_tv_error_nm": 1.0, "post_lockup_td_p2p_nm": 1.0}, min={"skill_d": 0.5}, equal={"locked_up": True})
    res = {k: ok for k, _, _, ok in check_metrics(m, bounds)}
    assert res == {"rms_tv_error_nm": False, "post_lockup_td_p2p_nm": True, "skill_d": True, "locked_up": True}
    m["locked_up"] = False
    m["skill_d"] = None  # not measured: misses
    res = {k: ok for k, _, _, ok in check_metrics(m, bounds)}
    assert res["locked_up"] is False and res["skill_d"] is False
    merged = bounds.merged(CheckOverride(max={"rms_tv_error_nm": 30.0}, drop=["skill_d"]))
    assert merged.max == {"rms_tv_error_nm": 30.0, "post_lockup_td_p2p_nm": 1.0} and merged.min == {}


def test_metrics_config_bound_on_an_unknown_key_is_one_error(tmp_path: Path) -> None:
    src = (Path(__file__).resolve().parents[1] / "config" / "metrics.yaml").read_text()
    bad = tmp_path / "metrics.yaml"
    bad.write_text(src.replace("rms_tv_error_nm: 8.0", "rms_tv_err_nm: 8.0"))
    with pytest.raises(ConfigError, match=r"metrics.yaml: bounds.max.rms_tv_err_nm: not a bounded metric"):
        load_metrics_config(bad)


@pytest.mark.parametrize(("line", "value", "message"), [
    ("jerk_filter_s: 0.01", "10.0", "jerk_filter_s: must lie within [0, 0.5]"),
    ("wheel_radius_m: 0.30", "1.0e+300", "wheel_radius_m: must lie within [0.05, 2]"),
    ("ip_timeout_factor: 2.0", "1.0e-300", "ip_timeout_factor: must lie within [1, 100]"),
])  # fmt: skip
def test_metrics_config_values_out_of_their_range_are_one_error(tmp_path: Path, line: str, value: str, message: str) -> None:
    """A review: jerk_filter_s 10 s raised a numpy ValueError in the jerk figure, a 1e300 m wheel gave 3.2e300 m/s^3."""
    src = (Path(__file__).resolve().parents[1] / "config" / "metrics.yaml").read_text()
    assert line in src
    bad = tmp_path / "metrics.yaml"
    bad.write_text(src.replace(line, f"{line.split(':')[0]}: {value}"))
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_metrics_config(bad)


def test_a_jerk_filter_as_long_as_the_trace_gives_no_jerk_figure(ctrl_cfg, params) -> None:  # type: ignore[no-untyped-def]
    tr = {k: v[:400] for k, v in synthetic().items()}  # 0.4 s, the filter 0.5 s
    m = compute_metrics(tr, ctrl_cfg, "proposed", params=dataclasses.replace(params, jerk_filter_s=0.5), max_sensitivity_db=None)
    assert m["peak_jerk_m_s3"] is None and m["rms_jerk_m_s3"] is None


def test_a_scenario_name_is_plotted_as_text(tmp_path: Path) -> None:
    """A review: the name "$a^^b$" in the plot title crashed matplotlib's mathtext after a good shift (exit 1)."""
    from brdct_hil.plots import plot_shift

    png = plot_shift(synthetic(), tmp_path / "shift.png", title="scenario '$a^^b$' \\frac{")
    assert png.exists() and png.stat().st_size > 1000


# -- closed loop ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_flipped_feedback_sign_is_reported_diverged(ctrl_cfg, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    """Positive feedback of the loop-shaping controller: the IP runs away."""
    from brdct_hil.control.design import design_feedback
    from brdct_hil.control.loopshaping import StateSpace

    fb = design_feedback(ctrl_cfg)
    k = fb.controller_d
    flipped = dataclasses.replace(fb, controller_d=StateSpace(k.a, k.b, -k.c, -k.d, k.dt))
    m = compute_metrics(run_offline(ctrl_cfg, plant_cfg, feedback=flipped).data, ctrl_cfg, "proposed", max_sensitivity_db=None)
    assert m["shift_started"] is True and m["diverged"] is True, m
    assert m["diverged_reason"]


@pytest.mark.slow
def test_simulate_cannot_shift_is_one_line_and_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """T_ps 8 N m from the default 250 rpm: clutch 1 never reaches the 300 rpm shift point."""
    sc = tmp_path / "tps8.yaml"
    sc.write_text("name: tps8_from_250rpm\noperating_point:\n  t_ps_nm: 8.0\n")
    code = cli.main(["simulate", "--scenario", str(sc), "--no-plot", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert err == ["brdct-hil simulate: error: scenario 'tps8_from_250rpm' cannot shift: clutch-1 speed peaked at 257 rpm < 300 rpm shift point"]
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["shift_started"] is False and m["diverged"] is False and m["scenario"] == "tps8_from_250rpm"


@pytest.mark.slow
def test_simulate_check_prints_the_bounds_and_exits_1_on_a_miss(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = Path(__file__).resolve().parents[1] / "config" / "metrics.yaml"
    loose = tmp_path / "loose.yaml"
    text = base.read_text()
    for key in ("rms_tv_error_nm: 8.0", "post_lockup_td_p2p_nm: 8.35", "skill_tv: 0.5", "d_error_pct_of_peak: 5.0"):
        text = text.replace(key, key.split(":")[0] + (": -10.0" if key.startswith("skill") else ": 1000.0"))
    loose.write_text(text)
    code = cli.main(["simulate", "--no-plot", "--out", str(tmp_path / "a"), "--check", "--metrics-config", str(loose)])
    out = capsys.readouterr().out
    assert code == 0 and "check: 9/9 bounds met" in out and "check ok   rms_slip_error_rad_s" in out
    tight = tmp_path / "tight.yaml"
    tight.write_text(text.replace("rms_slip_error_rad_s: 0.15", "rms_slip_error_rad_s: 0.01"))
    code = cli.main(["simulate", "--no-plot", "--out", str(tmp_path / "b"), "--check", "--metrics-config", str(tight)])
    out = capsys.readouterr().out
    assert code == 1 and "check MISS rms_slip_error_rad_s" in out and "1 missed" in out
    code = cli.main(["simulate", "--no-plot", "--out", str(tmp_path / "c"), "--metrics-config", str(tight)])  # no --check
    assert code == 0


def test_simulate_names_a_controller_core_fault(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A review: a core fault at t = 0 (9999 N m, then within the law's limits) said only "clutch-1 speed peaked
    at 19683 rpm"; the fault itself reached neither stdout, stderr nor metrics.json."""
    import yaml

    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "controller.yaml").read_text())
    data["limits"]["t_ps_max_nm"] = 10000.0
    data["shift"]["t_ps_nm"] = 9999.0
    cfg = tmp_path / "controller.yaml"
    cfg.write_text(yaml.safe_dump(data))
    code = cli.main(["simulate", "--controller-config", str(cfg), "--no-plot", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert code == 1 and "controller core fault: t = 0" in err, err
    assert m["core_fault"].startswith("t = 0") and m["no_shift_reason"].startswith("the controller core faulted (t = 0"), m
