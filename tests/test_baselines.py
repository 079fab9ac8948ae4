"""Baselines that mean what they say (issue 11 item 3): ``none`` reads no disturbance estimate
anywhere, ``matched`` reads ``d`` only; the law names come from one table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from brdct_hil.control import controller as controller_mod
from brdct_hil.control.composite import CompensationGain
from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.params import LAW_ESTIMATES, LAWS
from brdct_hil.simulate import run_offline

pytestmark = pytest.mark.slow

_CMD = ("t_ps_cmd_nm", "force1_cmd_n", "force2_cmd_n", "t_d_ref_nm", "slip_ref_rad_s")


def test_law_table():
    assert LAWS == ("proposed", "matched", "conventional", "none")
    assert LAW_ESTIMATES["none"] == () and LAW_ESTIMATES["matched"] == ("d",)
    assert LAW_ESTIMATES["proposed"] == LAW_ESTIMATES["conventional"] == ("t_v", "d", "e_ps")


@pytest.mark.parametrize("f1", [0.3, 0.43])
def test_matched_beta_compensates_d_only(ctrl_cfg, f1):
    model = LinearPowertrain.from_params(ctrl_cfg.powertrain)
    beta = np.array(CompensationGain(model, "matched")(f1))
    np.testing.assert_allclose(beta[:, 0], 0.0, atol=0)  # no T_v column
    full = -np.linalg.pinv(model.b_u(f1)) @ model.b_d(f1)  # [28]: -b_u^+ b_d
    np.testing.assert_allclose(beta[:, 1], full[:, 1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(beta[:, 1], [0.0, -1.0], atol=1e-12)  # d is exactly matched


def _poisoned_run(monkeypatch, ctrl_cfg, plant_cfg, law, poison):
    """``poison``: ``(T_v_hat, d_hat[, e_ps_hat])`` to replace (None: as estimated)."""
    from brdct_hil.control.estimator import DisturbanceKalman

    real = controller_mod.ShiftController._observe
    real_eps = DisturbanceKalman.e_ps_hat

    def observe(self, m):
        tv, d = real(self, m)
        return (poison[0] if poison[0] is not None else tv, poison[1] if poison[1] is not None else d)

    def e_ps_hat(self):
        return poison[2] if len(poison) > 2 and poison[2] is not None else real_eps.fget(self)

    with monkeypatch.context() as mp:
        mp.setattr(controller_mod.ShiftController, "_observe", observe)
        mp.setattr(DisturbanceKalman, "e_ps_hat", property(e_ps_hat))
        # the reference path drives the estimator through _observe (the compiled sample has it inside)
        return run_offline(ctrl_cfg, plant_cfg, law=law, duration_s=2.2, compiled=False)


@pytest.fixture(scope="module")
def clean_runs(ctrl_cfg, plant_cfg):
    return {law: run_offline(ctrl_cfg, plant_cfg, law=law, duration_s=2.2) for law in ("none", "matched", "proposed")}


def _same(a, b, cols=_CMD):
    for c in cols:
        x, y = np.asarray(a[c]), np.asarray(b[c])
        assert np.array_equal(x, y, equal_nan=True), c


def test_none_never_reads_an_estimate(monkeypatch, ctrl_cfg, plant_cfg, clean_runs):
    """Poisoned estimates (NaN and +-1e6) leave every command of ``none`` bit-identical."""
    for poison in ((math.nan, math.nan, math.nan), (1e6, -1e6, 1e6)):
        tr = _poisoned_run(monkeypatch, ctrl_cfg, plant_cfg, "none", poison)
        _same(tr, clean_runs["none"])
        assert max(tr["phase"]) >= 3  # the run went through the IP to lock-up


def test_matched_reads_d_but_not_t_v(monkeypatch, ctrl_cfg, plant_cfg, clean_runs):
    tr = _poisoned_run(monkeypatch, ctrl_cfg, plant_cfg, "matched", (1e6, None, 1e6))
    _same(tr, clean_runs["matched"])
    tr = _poisoned_run(monkeypatch, ctrl_cfg, plant_cfg, "matched", (None, 40.0))
    assert not np.array_equal(np.asarray(tr["force2_cmd_n"]), np.asarray(clean_runs["matched"]["force2_cmd_n"]))


def test_proposed_does_read_both(monkeypatch, ctrl_cfg, plant_cfg, clean_runs):
    """The poison test can fail: the proposed law's commands move with a poisoned T_v estimate."""
    tr = _poisoned_run(monkeypatch, ctrl_cfg, plant_cfg, "proposed", (1e3, None))
    assert not np.array_equal(np.asarray(tr["t_ps_cmd_nm"]), np.asarray(clean_runs["proposed"]["t_ps_cmd_nm"]))


def test_proposed_compensates_the_pmsm_shaft_error_with_t_ps(monkeypatch, ctrl_cfg, plant_cfg, clean_runs):
    """e_ps acts as T_ps does (beta = -1 on T_ps, 0 on F_a): a poisoned e_ps_hat of +2 N m moves the
    proposed law's T_ps command by -2 N m times the IP blend-in ramp (as beta's d column), from the IP on;
    nothing before it, and no force until the plant has answered (the first samples: same trajectory)."""
    tr = _poisoned_run(monkeypatch, ctrl_cfg, plant_cfg, "proposed", (None, None, 2.0))
    ref = _poisoned_run(monkeypatch, ctrl_cfg, plant_cfg, "proposed", (None, None, 0.0))  # the same, e_ps_hat 0
    ph, t = np.asarray(tr["phase"]), np.asarray(tr["t_s"])
    after, before = np.asarray(tr["t_ps_cmd_nm"]), np.asarray(ref["t_ps_cmd_nm"])
    ip0 = int(np.flatnonzero(ph == 2)[0])
    diff = np.flatnonzero(after != before)
    assert diff.size and diff[0] > ip0  # only the IP reads it (its first sample has the ramp at 0)
    assert not np.array_equal(np.asarray(ref["t_ps_cmd_nm"]), np.asarray(clean_runs["proposed"]["t_ps_cmd_nm"]))  # it is read
    first = diff[:5]
    g = (t[first] - t[ip0]) / ctrl_cfg.shift.ip_compensation_ramp_s
    got = after[first] - before[first]
    assert got[0] == pytest.approx(-2.0 * g[0], rel=1e-9)
    # then the flange gap term (ps_flange_gap_tau_s: low-passed flange - previous command, 1 % per sample)
    # answers the changed command before the flange does: a few 1e-4 N m
    np.testing.assert_allclose(got[1:], -2.0 * g[1:], rtol=1e-2)
    np.testing.assert_array_equal(np.asarray(tr["force2_cmd_n"])[first], np.asarray(ref["force2_cmd_n"])[first])
