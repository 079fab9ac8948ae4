"""The plant's integration: one source, a reference (pure-Python) and a compiled (numba) path.

Tolerance of compiled vs reference: relative 1e-9 on every trace sample and metric (the two
paths execute the same operations in the same order on IEEE doubles and agree bit for bit
here; the margin only allows a libm that rounds a transcendental one ulp differently).
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from brdct_hil.metrics import compute_metrics
from brdct_hil.params import load_controller
from brdct_hil.control.design import cached_design_feedback as _feedback_design
from brdct_hil.simulate import run_offline
from sim_ecu import plant_kernel
from sim_ecu.plant import BrdctPlant, PlantCommand
from sim_ecu.plant_params import load_plant

ROOT = Path(__file__).resolve().parents[1]
REL = 1e-9


def _close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= REL * max(abs(a), abs(b), 1e-12)


def _assert_same_trace(a: dict[str, list[float]], b: dict[str, list[float]]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert len(a[k]) == len(b[k]), k
        bad = [i for i, (x, y) in enumerate(zip(a[k], b[k])) if not _close(x, y)]
        assert not bad, f"{k}: first difference at sample {bad[0]}: {a[k][bad[0]]!r} vs {b[k][bad[0]]!r}"


def _perturbed_plant():  # type: ignore[no-untyped-def]
    """A plant unlike the default (a Monte-Carlo corner): mu +30 %, inertias and k_d moved."""
    p = load_plant()
    fr = replace(p.friction, mu_base=p.friction.mu_base * 1.3, mu_slip_gain=p.friction.mu_slip_gain * 1.3)
    pw = replace(p.powertrain, j_ps_kg_m2=p.powertrain.j_ps_kg_m2 * 0.82, j_v_kg_m2=p.powertrain.j_v_kg_m2 * 1.19,
                 k_d_nm_rad=p.powertrain.k_d_nm_rad * 0.8)  # fmt: skip
    return replace(p, friction=fr, powertrain=pw, sensors=replace(p.sensors, seed=424242))


needs_numba = pytest.mark.skipif(plant_kernel.compiled() is None, reason="numba not installed (extra [fast])")


@needs_numba
@pytest.mark.parametrize("plant_cfg", [load_plant(), _perturbed_plant()], ids=["default", "perturbed"])
def test_issue12_compiled_plant_gives_the_reference_trace_and_metrics(plant_cfg) -> None:  # type: ignore[no-untyped-def]
    ctrl = load_controller()
    ref = run_offline(ctrl, plant_cfg, compiled=False)
    fast = run_offline(ctrl, plant_cfg, compiled=True)
    _assert_same_trace(ref.data, fast.data)
    m_ref, m_fast = (compute_metrics(t.data, ctrl, ctrl.law) for t in (ref, fast))
    assert m_ref.keys() == m_fast.keys()
    for k, v in m_ref.items():
        if isinstance(v, float):
            assert _close(v, m_fast[k]), (k, v, m_fast[k])
        else:
            assert v == m_fast[k], k
    assert m_ref["shift_started"] and len(ref.data["t_s"]) > 1000  # a real shift, not a stub


def test_issue12_reference_plant_reproduces_the_previous_plant_bit_for_bit() -> None:
    """Today's plant (flat-state kernel) integrates exactly as the frozen copy of the previous one."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import frozen_shift
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    ctrl, plant_cfg = load_controller(), _perturbed_plant()
    old = frozen_shift.run_offline_frozen(ctrl, plant_cfg)
    new = run_offline(ctrl, plant_cfg, compiled=False)
    assert old.data.keys() == new.data.keys()
    for k in old.data:
        same = all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(old.data[k], new.data[k]))
        assert same and len(old.data[k]) == len(new.data[k]), k


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=needs_numba)])
def test_issue12_advance_equals_single_steps_and_outputs_follow_the_state(compiled: bool) -> None:
    cfg = load_plant()
    a, b = BrdctPlant(cfg, compiled=compiled), BrdctPlant(cfg, compiled=compiled)
    cmd = PlantCommand(18.0, 3000.0, 900.0)
    for p in (a, b):
        p.preload(PlantCommand(18.0, 3000.0, 200.0))
    before = a.sensors()
    assert before.t_d_nm != 0.0  # the preloaded twist carries the drive torque
    for p in (a, b):
        p.set_command(cmd)
    a.advance(37)
    for _ in range(37):
        b.step()
    assert a.sensors() == b.sensors() and a.truth() == b.truth()
    s, t = a.sensors(), a.truth()
    assert s.t_s == pytest.approx(37 * cfg.integration_step_s)
    assert s.force2_n > 200.0  # the force loop follows the new command
    assert t.t_v_nm == pytest.approx(a.road_load(s.t_s, s.w_v_rad_s), rel=0, abs=0)
    assert t.mu2 == a.clutch[1].mu(s.w_ps_rad_s - s.w_c2_rad_s)


def test_issue12_compiled_without_numba_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BRDCT_HIL_JIT", "0")
    monkeypatch.setattr(plant_kernel, "_compiled", None)
    with pytest.raises(RuntimeError, match="numba"):
        BrdctPlant(load_plant(), compiled=True)
    assert not BrdctPlant(load_plant(), compiled=None).compiled


def test_issue12_feedback_design_is_shared_only_by_equal_configs() -> None:
    ctrl = load_controller()
    other = replace(ctrl, loopshaping=replace(ctrl.loopshaping, gamma_factor=ctrl.loopshaping.gamma_factor * 1.2))
    d1, d2, d3 = _feedback_design(ctrl), _feedback_design(load_controller()), _feedback_design(other)
    assert d1 is d2
    assert d3 is not d1 and d3.gamma != d1.gamma



def test_issue12_sensitivity_metric_is_kept_per_config_and_law() -> None:
    from brdct_hil.control.design import max_disturbance_sensitivity_db
    from brdct_hil.metrics import _sensitivity

    ctrl = load_controller()
    assert _sensitivity(ctrl, "proposed") == pytest.approx(max_disturbance_sensitivity_db(ctrl, "proposed"))
    assert _sensitivity(ctrl, "none") == pytest.approx(max_disturbance_sensitivity_db(ctrl, "none"))
    assert _sensitivity(ctrl, "none") > 0.0 > _sensitivity(ctrl, "proposed")  # README: +5.5 / -12.5 dB
