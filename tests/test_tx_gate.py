"""TX gate, panda style: every command value across its DBC range x armed/not armed x phase.

Each sweep asserts, value by value, whether the gate passes the command unchanged, clamps it
(``CMD_LIMIT``/``RATE_LIMIT``, soft) or faults (``TIE_UP``/``INTERNAL``, hard), against an oracle
written from the rules with an independent capacity estimate (bisection on
``BallRamp.force_for_torque``, not the gate's table).
"""

from __future__ import annotations

import functools
import math

import pytest

from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.contract import FaultBit
from brdct_hil.control.shift import Phase
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.params import load_controller
from brdct_hil.safety.config import SafetyParams, load_safety
from brdct_hil.safety.tx_gate import CapacityEstimator, TxGate

DT = 1e-3
SOFT = FaultBit.CMD_LIMIT | FaultBit.RATE_LIMIT


@pytest.fixture(scope="module")
def params(codec: BusCodec) -> SafetyParams:
    return load_safety(codec=codec)


@pytest.fixture(scope="module")
def ramp() -> BallRamp:
    return BallRamp(load_controller().ballramp)


@pytest.fixture()
def gate(codec: BusCodec, params: SafetyParams, ramp: BallRamp) -> TxGate:
    return TxGate(codec, params.tx, ramp, dt_s=DT, safe_force_n=params.safe_state.safe_force_n)


_RAMP = BallRamp(load_controller().ballramp)
_MU = load_safety().tx.tie_up.mu


@functools.lru_cache(maxsize=None)
def capacity_oracle(force_n: float) -> float:
    """Torque whose nominal equilibrium force is ``force_n`` (bisection at the tie-up mu)."""
    ramp, mu = _RAMP, _MU
    if force_n <= ramp.force_for_torque(0.0, mu):
        return 0.0
    lo, hi = 0.0, 1.0
    while ramp.force_for_torque(hi, mu) < force_n:
        hi *= 2.0
    for _ in range(40):  # 1e-12 of the bracket
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ramp.force_for_torque(mid, mu) < force_n else (lo, mid)
    return 0.5 * (lo + hi)


def clamp(v: float, lo: float, hi: float) -> float:
    return min(max(v, lo), hi)


def armed_oracle(p: SafetyParams, last: tuple[float, float, float], cmd: tuple[float, float, float], phase: Phase):  # type: ignore[no-untyped-def]
    """(values, bits, hard, tie-up margin [N m]) the rules give for ``cmd`` after ``last`` (armed)."""
    tx = p.tx
    lo = (tx.t_ps_min_nm, tx.force_min_n, tx.force_min_n)
    hi = (tx.t_ps_max_nm, tx.force_max_n, tx.force_max_n)
    steps = (tx.t_ps_rate_nm_s * DT, tx.force_rate_n_s * DT, tx.force_rate_n_s * DT)
    bits = 0
    limited = tuple(clamp(v, a, b) for v, a, b in zip(cmd, lo, hi))
    if limited != cmd:
        bits |= FaultBit.CMD_LIMIT
    rated = tuple(clamp(v, ref - s, ref + s) for v, ref, s in zip(limited, last, steps))
    if rated != limited:
        bits |= FaultBit.RATE_LIMIT
    c1, c2 = capacity_oracle(rated[1]), capacity_oracle(rated[2])
    tie = tx.tie_up
    if phase == Phase.TORQUE_PHASE:
        margin = tie.tp_gain * abs(rated[0]) + tie.tp_margin_nm - (c1 + c2)
    else:
        margin = tie.single_capacity_nm - min(c1, c2)
    if margin < 0:
        return last, bits | FaultBit.TIE_UP, True, margin
    return rated, bits, False, margin


#: A reference command per phase (the previous command): a plausible one that does not tie up.
REFERENCE = {
    Phase.FIRST_GEAR: (17.0, 250.0, 0.0),
    Phase.TORQUE_PHASE: (17.0, 90.0, 30.0),
    Phase.INERTIA_PHASE: (12.0, 0.0, 60.0),
    Phase.LOCKUP: (16.5, 0.0, 200.0),
    Phase.SECOND_GEAR: (17.0, 0.0, 250.0),
    Phase.ABORTED: (0.0, 0.0, 0.0),
}

TORQUE_GRID = [-300.0 + 0.25 * i for i in range(2401)]  # the whole DBC range of PmsmTorqueCmd
FORCE_GRID = [-1000.0 + 4.0 * i for i in range(1001)]  # the whole DBC range of Act1/Act2ForceCmd


def sweep(gate: TxGate, last: tuple[float, float, float], channel: int, grid: list[float], *, armed: bool, phase: Phase):  # type: ignore[no-untyped-def]
    out = []
    for v in grid:
        gate.reset_reference(1.0 - DT, *last)
        cmd = list(last)
        cmd[channel] = v
        out.append((v, tuple(cmd), gate.check(1.0, *cmd, armed=True if armed else False, phase=phase)))
    return out


@pytest.mark.parametrize("phase", list(Phase))
@pytest.mark.parametrize("channel", [0, 1, 2], ids=["t_ps", "force1", "force2"])
def test_armed_sweep(gate: TxGate, params: SafetyParams, phase: Phase, channel: int) -> None:
    last = REFERENCE[phase]
    grid = TORQUE_GRID if channel == 0 else FORCE_GRID
    near_threshold = 0
    passed, clamped, faulted = [], [], []
    for v, cmd, res in sweep(gate, last, channel, grid, armed=True, phase=phase):
        values, bits, hard, margin = armed_oracle(params, last, cmd, phase)
        if abs(margin) < 0.05:  # within 0.05 N m of the tie-up bound the table interpolation decides
            near_threshold += 1
            continue
        assert res.hard == hard and res.bits == bits, (v, res, bits)
        assert all(math.isclose(a, b, abs_tol=1e-9) for a, b in zip(res[:3], values)), (v, res)
        (faulted if hard else clamped if bits else passed).append(v)
        assert res.clamped == bool(bits & SOFT)
    assert near_threshold <= 2
    step = (params.tx.t_ps_rate_nm_s if channel == 0 else params.tx.force_rate_n_s) * DT
    ref = last[channel]
    # passing values are a subset of the rate window around the previous command, inside the limits
    assert passed and min(passed) >= ref - step - 1e-9 and max(passed) <= ref + step + 1e-9
    assert all(-50.0 <= v <= 100.0 for v in passed) if channel == 0 else all(-200.0 <= v <= 2000.0 for v in passed)
    assert clamped or faulted  # the sweep leaves the window on both sides


def test_armed_sweep_summaries(gate: TxGate, params: SafetyParams) -> None:
    """Concrete numbers of the sweeps above (the DBC grid), one line per rule."""
    fg = {v: r for v, _, r in sweep(gate, REFERENCE[Phase.FIRST_GEAR], 0, TORQUE_GRID, armed=True, phase=Phase.FIRST_GEAR)}
    assert [v for v, r in fg.items() if not r.bits] == [12.0 + 0.25 * i for i in range(41)]  # 17 +- 5 N m
    assert fg[30.0].bits == FaultBit.RATE_LIMIT and fg[30.0].t_ps_nm == 22.0
    assert fg[150.0].bits == FaultBit.CMD_LIMIT | FaultBit.RATE_LIMIT and fg[150.0].t_ps_nm == 22.0
    assert fg[-300.0].t_ps_nm == 12.0 and not fg[-300.0].hard
    # torque phase: capacities ~36 N m are allowed while 2 |T_ps| + 10 >= 36, i.e. |T_ps| >= ~13 N m
    tp = {v: r for v, _, r in sweep(gate, REFERENCE[Phase.TORQUE_PHASE], 0, TORQUE_GRID, armed=True, phase=Phase.TORQUE_PHASE)}
    tied = sorted(v for v, r in tp.items() if r.hard)
    assert tied and all(r.bits & FaultBit.TIE_UP for r in tp.values() if r.hard)
    assert 12.0 <= max(r.t_ps_nm for r in tp.values() if r.hard) <= 17.0  # the held command is the previous one
    assert tp[10.0].hard and not tp[16.0].hard
    # first gear: clutch 2 may not take more than 5 N m while clutch 1 holds 120 N m
    f2 = {v: r for v, _, r in sweep(gate, REFERENCE[Phase.FIRST_GEAR], 2, FORCE_GRID, armed=True, phase=Phase.FIRST_GEAR)}
    ok = [v for v, r in f2.items() if not r.hard]
    assert max(ok) < 40.0 and f2[40.0].hard and f2[40.0].bits & FaultBit.TIE_UP
    assert not f2[-200.0].hard and (f2[-1000.0].bits, f2[-1000.0].force2_n) == (FaultBit.CMD_LIMIT, -200.0)
    assert (f2[-400.0].bits, f2[-400.0].force2_n) == (FaultBit.CMD_LIMIT, -200.0)


def test_not_armed_sweep(gate: TxGate, params: SafetyParams) -> None:
    """Not armed: only steps towards the safe state, torque first; identical in every phase."""
    step_t, step_f = params.tx.t_ps_rate_nm_s * DT, params.tx.force_rate_n_s * DT
    safe = params.safe_state.safe_force_n
    for phase in Phase:
        # torque still on: the torque may only move towards 0 (rate-limited), the forces not at all
        last = (17.0, 250.0, 120.0)
        for v, _, r in sweep(gate, last, 0, TORQUE_GRID, armed=False, phase=phase):
            if 17.0 - step_t <= v <= 17.0:
                assert (r.bits, r.t_ps_nm) == (0, v)
            elif 0.0 <= v < 17.0 - step_t:
                assert (r.bits, r.hard, r.t_ps_nm) == (FaultBit.RATE_LIMIT, False, 17.0 - step_t)
            else:
                assert r.hard and r.bits & FaultBit.INTERNAL and 17.0 - step_t <= r.t_ps_nm <= 17.0
        for channel in (1, 2):
            for v, _, r in sweep(gate, last, channel, FORCE_GRID, armed=False, phase=phase):
                assert (r.force1_n, r.force2_n) == (250.0, 120.0)  # frozen until a zero torque was sent
                assert (r.hard, r.bits) == ((False, 0) if v == last[channel] else (True, FaultBit.INTERNAL))
        # torque already 0: the torque must stay 0; each force may move between its last value and safe
        last = (0.0, 250.0, 120.0)
        for v, _, r in sweep(gate, last, 0, TORQUE_GRID, armed=False, phase=phase):
            assert r.t_ps_nm == 0.0 and (r.hard == (v != 0.0))
        for channel in (1, 2):
            ref = last[channel]
            for v, _, r in sweep(gate, last, channel, FORCE_GRID, armed=False, phase=phase):
                got = r[channel]
                if safe <= v <= ref and ref - v <= step_f:
                    assert (r.bits, got) == (0, v)
                elif safe <= v <= ref:
                    assert (r.bits, r.hard, got) == (FaultBit.RATE_LIMIT, False, ref - step_f)
                else:
                    assert r.hard and r.bits & FaultBit.INTERNAL and safe <= got <= ref
        # disarmed at the safe command: nothing but the safe command passes
        last = (0.0, safe, safe)
        for channel, grid in ((0, TORQUE_GRID), (1, FORCE_GRID), (2, FORCE_GRID)):
            for v, _, r in sweep(gate, last, channel, grid, armed=False, phase=phase):
                assert tuple(r[:3]) == last and r.hard == (v != last[channel])


def test_tie_up_grid(gate: TxGate, params: SafetyParams) -> None:
    """Both forces over 0..600 N (no rate limit: the reference is the command): fault exactly where the rule says."""
    grid = [10.0 * i for i in range(61)]
    tie = params.tx.tie_up
    for phase in Phase:
        for f1 in grid:
            for f2 in grid:
                gate.reset_reference(1.0 - DT, 17.0, f1, f2)
                r = gate.check(1.0, 17.0, f1, f2, armed=True, phase=phase)
                c1, c2 = capacity_oracle(f1), capacity_oracle(f2)
                if phase == Phase.TORQUE_PHASE:
                    margin = tie.tp_gain * 17.0 + tie.tp_margin_nm - (c1 + c2)
                else:
                    margin = tie.single_capacity_nm - min(c1, c2)
                if abs(margin) > 0.05:
                    assert r.hard == (margin < 0) and (r.bits == FaultBit.TIE_UP if margin < 0 else r.bits == 0), (phase, f1, f2)


def test_non_finite_is_internal_and_repeats_the_previous(gate: TxGate) -> None:
    gate.reset_reference(0.0, 17.0, 250.0, 0.0)
    for bad in (math.nan, math.inf, -math.inf):
        for cmd in ((bad, 250.0, 0.0), (17.0, bad, 0.0), (17.0, 250.0, bad)):
            for armed in (True, False):
                r = gate.check(0.001, *cmd, armed=armed)
                assert r.hard and r.bits == FaultBit.INTERNAL and tuple(r[:3]) == (17.0, 250.0, 0.0)


def test_rate_limit_after_a_late_cycle(gate: TxGate) -> None:
    gate.reset_reference(0.0, 0.0, 0.0, 0.0)
    assert gate.check(0.001, 100.0, 0.0, 0.0, armed=True).t_ps_nm == 5.0
    assert gate.check(0.003, 100.0, 0.0, 0.0, armed=True).t_ps_nm == 15.0  # two cycles late: two steps
    assert gate.check(0.013, 100.0, 0.0, 0.0, armed=True).t_ps_nm == 25.0  # ten late: still two (rate_max_gap_cycles)
    assert gate.check(0.013, 100.0, 0.0, 0.0, armed=True).t_ps_nm == 30.0  # same time again: one step per call


def test_allow_list(codec: BusCodec, gate: TxGate) -> None:
    allowed = {codec.frame_id("CTRL_CMD"), codec.frame_id("CTRL_STATUS")}
    for fid in range(0x800):
        assert gate.allow_id(fid) == (fid in allowed)
    assert gate.refused_ids == 0x800 - 2


def test_capacity_estimator_inverts_force_for_torque(ramp: BallRamp) -> None:
    est = CapacityEstimator(ramp, 0.30, max_force_n=2000.0)
    assert est(0.0) == 0.0 and est(ramp.force_for_torque(0.0, 0.30) - 1e-6) == 0.0
    for t in [0.5 * i for i in range(1, 2000)]:
        f = ramp.force_for_torque(t, 0.30)
        assert est(f) == pytest.approx(t, rel=2e-3, abs=0.05)
    values = [est(f) for f in FORCE_GRID]
    assert all(b >= a for a, b in zip(values, values[1:]))  # monotonic, keeps growing beyond the table
    assert est(5000.0) > est(2000.0)


def test_nominal_upshift_passes_the_gate_untouched(gate: TxGate) -> None:
    """The controller's own commands over the default up-shift: no clamp, no fault."""
    from test_rx_checks import nominal_trace  # noqa: PLC0415  (the cached offline run)

    d = nominal_trace()
    gate.reset_reference(-DT, d["t_ps_cmd_nm"][0], d["force1_cmd_n"][0], d["force2_cmd_n"][0])
    for k in range(len(d["t_s"])):
        r = gate.check(k * DT, d["t_ps_cmd_nm"][k], d["force1_cmd_n"][k], d["force2_cmd_n"][k], armed=True, phase=int(d["phase"][k]))
        assert r.bits == 0 and (r.t_ps_nm, r.force1_n, r.force2_n) == (d["t_ps_cmd_nm"][k], d["force1_cmd_n"][k], d["force2_cmd_n"][k]), (k, r)
    assert gate.violations == {}
