"""Shift phase machine and references."""

import pytest

from brdct_hil.control.reference import SmoothTransition, TorqueCrossing, quintic_blend
from brdct_hil.control.shift import RPM, Phase, ShiftSequencer


def test_quintic_blend_ends_with_zero_rate_and_acceleration():
    assert quintic_blend(0.0) == (0.0, 0.0, 0.0)
    assert quintic_blend(1.0) == (1.0, 0.0, 0.0)
    h, dh, ddh = quintic_blend(0.5)
    assert h == pytest.approx(0.5) and dh == pytest.approx(1.875) and ddh == pytest.approx(0.0)
    # numerical derivative agrees
    e = 1e-6
    assert (quintic_blend(0.3 + e)[0] - quintic_blend(0.3 - e)[0]) / (2 * e) == pytest.approx(quintic_blend(0.3)[1], rel=1e-6)


def test_transition_and_crossing():
    s = SmoothTransition(1.0, 0.8, 14.0, 0.0)
    assert s(1.0) == (14.0, 0.0)
    assert s(1.8)[0] == 0.0 and s(1.8)[1] == 0.0
    c = TorqueCrossing(0.5, 0.5, 15.0, 0.3)
    assert c(0.5) == pytest.approx((19.5, 0.0))
    assert c(0.75) == pytest.approx((9.75, 7.5))
    assert c(1.0) == pytest.approx((0.0, 15.0))


def test_phase_sequence(ctrl_cfg):
    p = ctrl_cfg.shift
    seq = ShiftSequencer(p)
    trig = p.trigger_clutch1_rpm * RPM
    assert seq.advance(0.0, trig + 1, 10.0) == Phase.FIRST_GEAR  # no request yet
    seq.request()
    assert seq.advance(0.1, trig - 1, 10.0) == Phase.FIRST_GEAR  # below 300 rpm
    assert seq.advance(0.2, trig, 10.0) == Phase.TORQUE_PHASE
    assert seq.advance(0.2 + p.tp_duration_s - 0.01, trig, 10.0) == Phase.TORQUE_PHASE
    assert seq.advance(0.2 + p.tp_duration_s, trig, 10.0) == Phase.INERTIA_PHASE
    t_ip = 0.2 + p.tp_duration_s
    assert seq.advance(t_ip + p.ip_duration_s, 0, 5.0) == Phase.INERTIA_PHASE  # slip not closed
    assert seq.advance(t_ip + p.ip_duration_s + 0.01, 0, 0.1) == Phase.LOCKUP
    t_l = t_ip + p.ip_duration_s + 0.01
    assert seq.advance(t_l + p.lockup_ramp_s, 0, 0.0) == Phase.SECOND_GEAR


def test_lockup_timeout_forces_lockup(ctrl_cfg):
    p = ctrl_cfg.shift
    seq = ShiftSequencer(p)
    seq.request()
    seq.advance(0.0, 1e3, 10.0)
    seq.advance(p.tp_duration_s, 1e3, 10.0)
    assert seq.phase == Phase.INERTIA_PHASE
    assert seq.advance(p.tp_duration_s + p.ip_duration_s + p.lockup_timeout_s, 0, 3.0) == Phase.LOCKUP


def test_the_phase_timers_do_not_depend_on_where_the_clock_started(ctrl_cfg):
    """Every phase timer allows 1e-9 s of rounding: the lock-up timeout did not (a review: driven with slip that
    never closes from 400 IP start indices at 1 ms, 367 timed out after 1000 samples and 33 after 1001)."""
    p = ctrl_cfg.shift
    dt = 1e-3
    counts = set()
    for k0 in range(0, 4000, 10):
        seq = ShiftSequencer(p)
        seq.request()
        seq.advance(k0 * dt, 1e3, 10.0)  # torque phase from k0
        k = k0 + 1
        while seq.phase == Phase.TORQUE_PHASE:
            seq.advance(k * dt, 1e3, 10.0)
            k += 1
        k_ip = k - 1
        while seq.phase == Phase.INERTIA_PHASE:
            seq.advance(k * dt, 0, 3.0)  # slip never closes: the timeout ends the IP
            k += 1
        counts.add((k_ip - k0, k - 1 - k_ip))
    assert len(counts) == 1, counts


def test_abort(ctrl_cfg):
    seq = ShiftSequencer(ctrl_cfg.shift)
    seq.abort(1.0)
    assert seq.phase == Phase.ABORTED
    seq.request()
    assert not seq.requested
