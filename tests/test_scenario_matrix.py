"""The scenario matrix of config/scenarios/ against the acceptance of issue 11, offline.

Every file runs with the proposed law and with ``none`` (the four-law table is
``benchmarks/scenario_matrix.py``). The bounds are those ``--check`` applies: config/metrics.yaml
changed by the scenario's own ``bounds``. They are grouped so that a miss names what missed:

* lock-up: the proposed law shifts, locks up and does not diverge (and a no-shift scenario
  would have to say so in its bounds);
* tracking: slip and T_d RMS over the IP (realistic: 0.15 rad/s / 4.0 N m, twice better than the
  paper; realistic x3: the paper's 0.33 / 8.00);
* estimation: T_v RMS error <= 8 N m, T_v skill >= 0.5 (ramp and step loads), d error <= 5 % of
  its peak;
* the post-lock-up T_d peak-to-peak halved against 16.7 N m (default case);
* against ``none``: no worse in slip RMS on every scenario, in T_d RMS on at least 90 % of them.

Where a case misses today it is marked ``xfail(strict=True)`` with the metrics that miss and the
measured reason, not tuned to pass: another metric of the group missing there fails the test, and
when the estimator or the law improves, the strict mark turns the pass into a failure to be removed
here. Scenarios that name a sensor set not registered in
:data:`brdct_hil.scenario.SENSOR_SETS` are skipped with that reason.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import pytest

from brdct_hil.errors import ConfigError
from brdct_hil.metrics import check_metrics, load_metrics_config
from brdct_hil.scenario import load_scenario, run_scenario_offline

pytestmark = pytest.mark.slow

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"
CASES = tuple(sorted(p.stem for p in SCENARIOS.glob("*.yaml")))

GROUPS = {
    "lockup": ("shift_started", "locked_up", "diverged"),
    "tracking": ("rms_slip_error_rad_s", "rms_drive_torque_error_nm"),
    "estimation": ("rms_tv_error_nm", "skill_tv", "d_error_pct_of_peak"),
    "shuffle": ("post_lockup_td_p2p_nm",),
}

class KnownMiss(Exception):
    """Raised by a case whose misses are exactly its entry in :data:`KNOWN_MISSES` (its xfail)."""


#: Measured misses of today's core (offline, default seed; Kalman estimator with the random-walk d channel and the
#: PMSM-shaft error state e_ps, the first-gear sensor tare on; realistic sensors unless the case names a set), per
#: (group, case): the metrics that miss, and why. Any other metric of the group missing there is a plain failure; the
#: listed ones passing is an XPASS (strict). Without the tare the d error missed on 12 of the 13 realistic cases: d_hat
#: is the clutch-2 torque error at the *measured* angle and force (eq. 15) and carried the sensors' zero drifts
#: (README design decisions 16-17).
KNOWN_MISSES: dict[tuple[str, str], tuple[tuple[str, ...], str]] = {
    ("estimation", "inertia_minus_20"): (("d_error_pct_of_peak",), "d error 6.6 % of its peak > 5 %: mean -0.30 N, std "
                                         "6.3 %: the estimator's own error on a bench 20 % lighter than the nominal "
                                         "model (beyond the issue's -10 % case, which passes at 4.6 %)"),
    ("estimation", "load_step"): (("rms_tv_error_nm",), "T_v error 8.5 N m > 8 (skill 0.53): the 40 N m step is followed "
                                  "by the T_v channel (~20 rad/s, set by the model-error density of eq. 3) with a lag; a "
                                  "GLR jump detector could not find it sooner (tests/test_estimator.py)"),
    ("estimation", "tps_8_at_295rpm"): (("skill_tv",), "T_v skill 0.49 < 0.5 (seeds 1-6: 0.49-0.59; 0.50 without the "
                                        "tare): its error is a bias, -7.4 N m mean against 3.5 std -- the truth's J_v "
                                        "is 10 % above the nominal, and eq. 3 with the nominal J_v puts "
                                        "(J_v,true - J_v) w_v' = 13.5 x -0.53 = -7.2 N m into T_v_hat while the "
                                        "vehicle decelerates through this slow shift"),
}


@functools.cache
def run(case: str, law: str) -> dict[str, Any]:
    try:
        return run_scenario_offline(SCENARIOS / f"{case}.yaml", law)[1]
    except ConfigError as exc:
        if "sensor_set: unknown sensor set" in str(exc):
            pytest.skip(f"{case}: sensor set not registered yet ({exc})")
        raise


@functools.cache
def bounds(case: str):  # type: ignore[no-untyped-def]
    return load_metrics_config().bounds.merged(load_scenario(SCENARIOS / f"{case}.yaml").bounds)


def cases_for(group: str) -> list[Any]:
    out = []
    for case in CASES:
        known = KNOWN_MISSES.get((group, case))
        mark = pytest.mark.xfail(strict=True, raises=KnownMiss, reason=f"{', '.join(known[0])}: {known[1]}") if known else None
        out.append(pytest.param(case, marks=mark) if mark else case)
    return out


def assert_group(group: str, case: str) -> None:
    """The group's bounds on ``case``: a miss fails, unless it is exactly the case's known miss (KnownMiss)."""
    m = run(case, "proposed")
    res = [(k, rule, v) for k, rule, v, ok in check_metrics(m, bounds(case)) if k in GROUPS[group] and not ok]
    known = KNOWN_MISSES.get((group, case))
    expected = set(known[0]) if known else set()
    unexpected = [r for r in res if r[0] not in expected]
    assert not unexpected, f"{case}: missed {unexpected}"
    if res:
        raise KnownMiss(f"{case}: missed {res}")


@pytest.mark.parametrize("case", cases_for("lockup"))
def test_proposed_locks_up_and_does_not_diverge(case: str) -> None:
    assert_group("lockup", case)
    m = run(case, "proposed")
    assert m["shift_started"] and m["locked_up"] and not m["diverged"], m["diverged_reason"] or m["no_shift_reason"]


@pytest.mark.parametrize("case", cases_for("tracking"))
def test_proposed_tracks_within_the_bounds(case: str) -> None:
    assert_group("tracking", case)


@pytest.mark.parametrize("case", cases_for("estimation"))
def test_proposed_estimates_within_the_bounds(case: str) -> None:
    assert_group("estimation", case)


@pytest.mark.parametrize("case", cases_for("shuffle"))
def test_post_lockup_shuffle_within_the_bounds(case: str) -> None:
    assert_group("shuffle", case)


@pytest.mark.parametrize("case", cases_for("slip_vs_none"))
def test_proposed_no_worse_than_none_in_slip(case: str) -> None:
    p, n = run(case, "proposed"), run(case, "none")
    assert p["rms_slip_error_rad_s"] <= n["rms_slip_error_rad_s"]


def test_proposed_no_worse_than_none_in_drive_torque_on_90_percent() -> None:
    better, total = [], 0
    for case in CASES:
        try:
            p, n = run(case, "proposed"), run(case, "none")
        except pytest.skip.Exception:
            continue
        total += 1
        if p["rms_drive_torque_error_nm"] <= n["rms_drive_torque_error_nm"]:
            better.append(case)
    assert total and len(better) >= 0.9 * total, f"proposed <= none in T_d RMS on {len(better)}/{total}: {better}"
