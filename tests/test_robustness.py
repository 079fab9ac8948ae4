"""Robustness of the closed loop against a bench lighter than its own truth (scenario mismatch
``inertia_scale``, all three inertias scaled), offline.

A review on untuned cases found the proposed law limit-cycling at 16-22 Hz (slip error swinging by
2 rad/s, slip RMS 5x ``none``'s) with the inertias x 0.84-0.86 and the d channel as a double
integrator, and, with the first random-walk density (80 (N m)^2/s), again at x 0.75. The d channel
is a random walk of density ``t_c2_rate_psd`` chosen for this margin (README design decision 10).
Here: no limit cycle and no worse than ``none`` in slip at x 0.75 and x 0.80, ideal and realistic
sensors; and the two former designs fail the same check where they did (so it can fail). Also: a
zero error of the T_ps flange is not turned into torque by the PMSM-shaft error state's compensation.
"""

from __future__ import annotations

import dataclasses
import functools

import pytest

from brdct_hil.metrics import compute_metrics
from brdct_hil.params import load_controller
from brdct_hil.scenario import PlantMismatch, Scenario, apply_scenario
from brdct_hil.simulate import run_offline
from sim_ecu.plant_params import load_plant

pytestmark = pytest.mark.slow

#: a slip error this large is a limit cycle (every case and law of the scenario matrix peaks below 0.8)
LIMIT_CYCLE_RAD_S = 1.0


def _kalman(**changes: object):  # type: ignore[no-untyped-def]
    ctrl = load_controller()
    return dataclasses.replace(ctrl, observer=dataclasses.replace(ctrl.observer, kalman=dataclasses.replace(ctrl.observer.kalman, **changes)))


@functools.cache
def _run(scale: float, sensor_set: str, law: str, design: str = "default") -> dict:
    ctrl = {"default": load_controller, "integrated": lambda: _kalman(d_model="integrated", t_ps_error_rate_psd=0.0),
            "rw80": lambda: _kalman(t_c2_rate_psd=80.0, t_ps_error_rate_psd=0.0)}[design]()  # fmt: skip
    sc = Scenario(name=f"inertia x {scale}", sensor_set=sensor_set, mismatch=PlantMismatch(inertia_scale=scale))
    ctrl, plant = apply_scenario(sc, ctrl, load_plant())
    trace = run_offline(ctrl, plant, law=law)
    return compute_metrics(trace.data, ctrl, law, max_sensitivity_db=None)


def _limit_cycles(m: dict) -> bool:
    return bool(m["diverged"]) or m["max_abs_slip_error_rad_s"] > LIMIT_CYCLE_RAD_S


@pytest.mark.parametrize("sensor_set", ["ideal", "realistic"])
@pytest.mark.parametrize("scale", [0.75, 0.80])
def test_no_limit_cycle_on_a_lighter_bench(scale: float, sensor_set: str) -> None:
    p, n = _run(scale, sensor_set, "proposed"), _run(scale, sensor_set, "none")
    assert p["locked_up"] and not _limit_cycles(p), (p["max_abs_slip_error_rad_s"], p["diverged_reason"])
    assert p["rms_slip_error_rad_s"] <= n["rms_slip_error_rad_s"]


def test_the_former_d_channels_limit_cycle_where_they_did() -> None:
    """The check above can fail: the double-integrator channel at x 0.80, the random walk of density
    80 at x 0.75 (ideal sensors: nothing masks the oscillation) limit-cycle and lose to ``none`` (both
    as they were: without the PMSM-shaft error state, which also removes the rw80 cycle at x 0.75)."""
    for scale, design in ((0.80, "integrated"), (0.75, "rw80")):
        p, n = _run(scale, "ideal", "proposed", design), _run(scale, "ideal", "none")
        assert _limit_cycles(p), design
        assert p["rms_slip_error_rad_s"] > 2.0 * n["rms_slip_error_rad_s"], design


def _flange_bias_td(bias_nm: float, **kalman_or_shift: float) -> float:
    """T_d RMS of the proposed law, default case, with the T_ps flange reading ``bias_nm`` high."""
    ctrl = load_controller()
    if "t_ps_error_rate_psd" in kalman_or_shift:
        ctrl = _kalman(t_ps_error_rate_psd=kalman_or_shift["t_ps_error_rate_psd"])
    if "ps_flange_gap_tau_s" in kalman_or_shift:
        ctrl = dataclasses.replace(ctrl, shift=dataclasses.replace(ctrl.shift, ps_flange_gap_tau_s=kalman_or_shift["ps_flange_gap_tau_s"]))
    plant = load_plant()
    r = plant.sensors.realistic
    plant = dataclasses.replace(plant, sensors=dataclasses.replace(plant.sensors, realistic=dataclasses.replace(r, ps_torque=dataclasses.replace(r.ps_torque, bias=bias_nm))))
    trace = run_offline(ctrl, plant, law="proposed")
    return float(compute_metrics(trace.data, ctrl, "proposed", max_sensitivity_db=None)["rms_drive_torque_error_nm"])


def test_a_t_ps_flange_zero_error_is_not_fed_back_as_torque() -> None:
    """The filter's T_ps input is the flange, so a flange zero error b shows as e_ps_hat = -b. Compensated
    relative to the flange (``ps_flange_gap_tau_s: 0``) that is b N m of real torque on the shaft (a review,
    untared: T_d +11..51 % at b = +2..+4 N m, worse than without the e_ps state; with the first-gear tare,
    b = 4: 3.10 N m against 1.78 relative to the command and 3.96 without the state); relative to the command
    (the default: e_ps_hat + low-passed flange - command) the bias cancels and the e_ps state keeps its gain."""
    bias = 4.0
    former = _flange_bias_td(bias, t_ps_error_rate_psd=0.0)  # no e_ps state: the bias lands in d
    default = _flange_bias_td(bias)
    against_flange = _flange_bias_td(bias, ps_flange_gap_tau_s=0.0)
    assert load_controller().shift.ps_flange_gap_tau_s > 0.0 and load_controller().observer.kalman.t_ps_error_rate_psd > 0.0
    assert default < 0.8 * former, (default, former)
    assert against_flange > 1.4 * default, (against_flange, default)  # the check can fail: the former compensation
