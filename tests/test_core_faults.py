"""The controller core never raises on finite inputs: an impossible state is a core fault with a
reason, which the service reports through its safety layer (INTERNAL, safe ramp) and ``run``'s
exit status, and which the replay counts as divergence (issue 9, item 1).

Repro of the defect: a PsSpeed 0.3 rad/s (or 0.5 rad/s) above clutch 1 in first gear -- inside
the safety layer's first-gear slip bound of 0.5 rad/s -- means the core never sees clutch 1 locked,
so the EH-DOB never starts; entering the torque phase then called ``reset_channel(1)`` on the
unstarted observer: ``AttributeError: 'EHDOB' object has no attribute '_f1'``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import uuid
from dataclasses import replace
from pathlib import Path

import can
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from brdct_hil import cli
from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.contract import CtrlMode, FaultBit
from brdct_hil.bus.e2e import counter_of, next_counter
from brdct_hil.bus.interfaces import load_node_config, node_config_to_mapping, open_bus
from brdct_hil.control.controller import Measurement, ShiftController
from brdct_hil.control.shift import RPM, Phase
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.control.observer import EHDOB
from brdct_hil.safety import SafetyState
from brdct_hil.safety.config import load_safety
from brdct_hil.service import ControllerService

FIELDS = tuple(f.name for f in dataclasses.fields(Measurement) if f.name != "t_s")


# -- the observer --------------------------------------------------------------------------------


def test_ehdob_is_defined_before_reset(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """reset_channel / set_inputs / hold before reset() are defined, and reset() then starts cleanly."""
    models = [LinearPowertrain.from_params(ctrl_cfg.powertrain), LinearPowertrain.clutch1_locked(ctrl_cfg.powertrain)]
    ramp = BallRamp(ctrl_cfg.ballramp)
    fresh = EHDOB(models, ramp, ctrl_cfg.observer, 1e-3, history_samples=20)
    used = EHDOB(models, ramp, ctrl_cfg.observer, 1e-3, history_samples=20)
    used.reset_channel(1, estimate=5.0)  # raised AttributeError ('_f1') before
    assert not used.started and used.d_hat == [0.0, 5.0]
    used.set_inputs(17.0, 0.0, 0.0)
    used.hold()
    with pytest.raises(RuntimeError, match="before reset"):
        used.update((1.0, 0.0, 100.0), ramp.f1(0.0), 0)
    x, f1 = (2.0, 0.1, 150.0), ramp.f1(0.02)
    for obs in (fresh, used):  # a reset makes both the same observer: nothing of the above is left
        obs.reset(x, f1, mode=1)
        obs.set_inputs(17.0, 0.0, 0.0)
    assert not used.held
    for k in range(50):
        xk = (2.0 + 0.01 * k, 0.1, 150.0 + k)
        assert fresh.update(xk, f1, 1) == used.update(xk, f1, 1)
        fresh.set_inputs(17.0, 0.0, 0.0)
        used.set_inputs(17.0, 0.0, 0.0)


# -- the core -------------------------------------------------------------------------------------


def _offline_with_ps_offset(monkeypatch, ctrl_cfg, plant_cfg, feedback, offset_rad_s: float):  # type: ignore[no-untyped-def]
    """``simulate.run_offline`` to just past the shift point with PsSpeed reading ``offset_rad_s`` high."""
    from brdct_hil import simulate

    made: list[ShiftController] = []

    class Offset(ShiftController):
        def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
            super().__init__(*args, **kwargs)
            made.append(self)

        def step(self, m):  # type: ignore[no-untyped-def]
            return super().step(replace(m, w_ps_rad_s=m.w_ps_rad_s + offset_rad_s))

    monkeypatch.setattr(simulate, "ShiftController", Offset)
    trace = simulate.run_offline(ctrl_cfg, plant_cfg, feedback=feedback, duration_s=0.7)
    return made[0], trace


@pytest.mark.parametrize("offset_rad_s", [0.3, 0.5])
def test_issue9_1_ps_speed_offset_is_a_core_fault_not_a_crash(monkeypatch, ctrl_cfg, plant_cfg, feedback, offset_rad_s) -> None:  # type: ignore[no-untyped-def]
    ctrl, trace = _offline_with_ps_offset(monkeypatch, ctrl_cfg, plant_cfg, feedback, offset_rad_s)
    assert ctrl.fault is not None and "estimator never ran" in ctrl.fault and "clutch 1" in ctrl.fault
    assert ctrl.phase == Phase.ABORTED and len(trace) == 700
    phases = trace["phase"]
    first = next(i for i, p in enumerate(phases) if p != Phase.FIRST_GEAR)
    assert phases[first] == Phase.ABORTED  # at the shift point, not later in the torque phase
    assert 0.5 <= trace["t_s"][first] <= 0.52
    for i in range(first, len(trace)):
        assert phases[i] == Phase.ABORTED
        assert (trace["t_ps_cmd_nm"][i], trace["force1_cmd_n"][i], trace["force2_cmd_n"][i]) == (0.0, 0.0, 0.0)


def test_a_small_offset_still_shifts(monkeypatch, ctrl_cfg, plant_cfg, feedback) -> None:  # type: ignore[no-untyped-def]
    """Below the core's lock threshold the observer runs: no fault, the torque phase begins."""
    ctrl, trace = _offline_with_ps_offset(monkeypatch, ctrl_cfg, plant_cfg, feedback, 0.05)
    assert ctrl.fault is None and Phase.TORQUE_PHASE in trace["phase"]


def _plausible(ctrl_cfg):  # type: ignore[no-untyped-def]
    """One sample near a first-gear/shift operating point (speeds around the shift trigger);
    ``slip1`` in [-1, 1] is scaled per example (clutch 1 locked, or not)."""
    w = st.floats(0.0, 60.0)
    th = st.floats(0.0, ctrl_cfg.ballramp.theta_max_rad + 0.005)
    force = st.floats(-400.0, 2040.0)
    return st.fixed_dictionaries({
        "w_c1_rad_s": w, "slip1": st.floats(-1.0, 1.0), "w_c2_rad_s": w,
        "w_v_rad_s": st.floats(-5.0, 10.0), "theta1_rad": th, "force1_n": force, "theta2_rad": th, "force2_n": force,
        "t_ps_nm": st.floats(-80.0, 130.0), "t_d_nm": st.floats(-800.0, 1580.0),
    })  # fmt: skip


finite = st.floats(allow_nan=False, allow_infinity=False)
extreme = st.one_of(finite, st.floats(-2e4, 2e4), st.sampled_from([0.0, -0.0, 5e-324, -1e-300, 1e300, -1.7e308]))


@pytest.fixture(scope="module")
def controller_factory(ctrl_cfg, feedback):  # type: ignore[no-untyped-def]
    return lambda: ShiftController(ctrl_cfg, feedback)


def test_core_never_raises_on_finite_inputs(ctrl_cfg, controller_factory) -> None:  # type: ignore[no-untyped-def]
    """Property: random finite measurements and times (plausible, extreme, jumps back and forth) never
    raise; every command is finite and within the law's limits; a fault aborts with a reason from one
    of the explicit checks (the numerical fallback is never what catches it)."""
    lim = ctrl_cfg.limits

    @settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
    @given(
        steps=st.lists(st.tuples(st.one_of(st.floats(0.0, 0.25), st.just(1e-3)), _plausible(ctrl_cfg)), min_size=10, max_size=80),
        slip_scale=st.sampled_from([0.05, 0.05, 0.05, 0.3, 1.0]),
        corrupt=st.lists(st.tuples(st.integers(0, 79), st.sampled_from((*FIELDS, "t_s")), extreme), max_size=3),
        request_at=st.integers(0, 10),
    )
    def check(steps, slip_scale, corrupt, request_at) -> None:  # type: ignore[no-untyped-def]
        ctrl = controller_factory()
        t = 0.0
        for k, (dt, v) in enumerate(steps):
            if k == request_at:
                ctrl.request_shift()
            vals = {f: v[f] for f in FIELDS if f != "w_ps_rad_s"} | {"w_ps_rad_s": v["w_c1_rad_s"] + slip_scale * v["slip1"]}
            vals["t_s"] = t = t + dt
            for i, field, value in corrupt:
                if i == k:
                    vals[field] = value
            t = vals["t_s"]  # a jump of the clock (back or forth) stays
            cmd = ctrl.step(Measurement(**vals))
            assert all(math.isfinite(u) for u in (cmd.t_ps_nm, cmd.force1_n, cmd.force2_n)), cmd
            assert lim.t_ps_min_nm <= cmd.t_ps_nm <= lim.t_ps_max_nm
            assert lim.force_min_n <= cmd.force1_n <= lim.force_max_n and lim.force_min_n <= cmd.force2_n <= lim.force_max_n
            fault = getattr(ctrl, "fault", None)
            if fault is not None:
                assert cmd.phase == Phase.ABORTED and "numerical error" not in fault, fault

    check()


@pytest.mark.parametrize(("field", "value", "words"), [
    ("w_ps_rad_s", 1e300, "w_ps = 1e+300"),
    ("theta2_rad", -1.7e308, "theta2"),
    ("force2_n", float("nan"), "force2 = nan"),
    ("t_s", -1.0, "before the previous"),
    ("t_s", float("inf"), "not finite"),
])  # fmt: skip
def test_fault_reason_names_the_input(controller_factory, field, value, words) -> None:  # type: ignore[no-untyped-def]
    ctrl = controller_factory()
    base = Measurement(0.0, 30.0, 30.0, 16.0, 2.0, 0.05, 250.0, 0.0, 0.0, 17.0, 200.0)
    assert ctrl.step(base).phase == Phase.FIRST_GEAR and ctrl.fault is None
    cmd = ctrl.step(replace(base, **{field: value}))
    assert cmd.phase == Phase.ABORTED and ctrl.fault is not None and words in ctrl.fault
    reason = ctrl.fault
    ctrl.step(base)  # latched: the first reason stays, the core stays aborted
    assert ctrl.fault == reason and ctrl.phase == Phase.ABORTED


# -- the service ----------------------------------------------------------------------------------

W_C1 = 320.0 * RPM  # above the 300 rpm shift trigger
RATIO = (2.0 * 4.17) / (3.85 * 4.0)  # w_c2 / w_c1 with both input shafts on the output shaft


class _Bench:
    """A first-gear bench at the shift point whose PsSpeed reads ``offset`` above clutch 1."""

    def __init__(self, codec: BusCodec, bus: can.BusABC, offset: float) -> None:
        self.codec, self.bus, self.offset = codec, bus, offset
        self.counters: dict[str, int] = {}

    def send(self, name: str, signals: dict, counter: int | None = None) -> None:
        if counter is None:
            counter = self.counters.get(name, 0)
            self.counters[name] = next_counter(counter)
        self.bus.send(can.Message(arbitration_id=self.codec.frame_id(name), data=self.codec.encode(name, signals, counter),
                                  is_extended_id=False))

    def cycle(self, k: int) -> None:
        if k % 10 == 0:
            self.send("BENCH_STATUS", {"Clutch1Speed": W_C1, "BenchState": 0, "CtrlHeartbeatLost": 0,
                                       "Clutch1Temp": 363.15, "Clutch2Temp": 363.15})
        if k % 100 == 0:
            self.send("SUPERVISOR_REQ", {"ShiftRequest": 1, "ModeRequest": 1, "ResetRequest": 0})
        tag = counter_of(k)
        self.send("BENCH_SPEED", {"PsSpeed": W_C1 + self.offset, "Clutch2Speed": W_C1 * RATIO,
                                  "WheelSpeed": W_C1 / (3.85 * 4.0)}, tag)
        self.send("BENCH_ACTUATOR", {"Act1Angle": 0.05, "Act2Angle": 0.0, "Act1Force": 250.0, "Act2Force": 0.0}, tag)
        self.send("BENCH_TORQUE", {"PsTorque": 17.0, "DriveTorque": 250.0}, tag)

    def commands(self, timeout_s: float = 0.0) -> list[dict]:
        out = []
        while (m := self.bus.recv(timeout_s)) is not None:
            d = self.codec.decode(m.arbitration_id, m.data)
            if d.name == "CTRL_CMD":
                out.append(d.signals)
            timeout_s = 0.0
        return out


def _node(tmp_path: Path):  # type: ignore[no-untyped-def]
    node = load_node_config()
    return replace(node, bus=replace(node.bus, channel=f"core-{uuid.uuid4()}"), runlog=replace(node.runlog, format="log"),
                   service=replace(node.service, exit_on_stop=False))


@pytest.fixture
def rig(tmp_path: Path, ctrl_cfg, feedback):  # type: ignore[no-untyped-def]
    codec = BusCodec.default()
    node = _node(tmp_path)
    buses = [open_bus(node.bus), open_bus(node.bus)]
    svc = ControllerService(node, buses[0], tmp_path, ctrl_cfg=ctrl_cfg, feedback=feedback, codec=codec, safety=load_safety())
    svc.open()
    bench = _Bench(codec, buses[1], 0.3)
    yield svc, bench
    svc.close()
    for b in buses:
        b.shutdown()


def _drive(svc: ControllerService, bench: _Bench, cycles: int) -> list[dict]:
    cmds: list[dict] = []
    for k in range(cycles):
        bench.cycle(k)
        svc.poll()
        cmds += bench.commands()
        if svc.done:
            break
    return cmds


def _reasons(svc: ControllerService) -> list[str]:
    return [tr["reason"] for tr in svc.safety.stats()["transitions"]]


def test_service_core_fault_goes_safe_with_the_reason(rig) -> None:  # type: ignore[no-untyped-def]
    svc, bench = rig
    cmds = _drive(svc, bench, 80)  # raised AttributeError out of poll() before
    assert svc.fault & FaultBit.INTERNAL and svc.ctrl.phase == Phase.ABORTED
    assert svc.safety.state is SafetyState.SAFE and int(cmds[-1]["CtrlMode"]) == CtrlMode.SAFE
    assert (cmds[-1]["PmsmTorqueCmd"], cmds[-1]["Act1ForceCmd"], cmds[-1]["Act2ForceCmd"]) == (0.0, 0.0, 0.0)
    assert any(r.startswith("controller core: ") and "estimator never ran" in r for r in _reasons(svc))
    res = svc.result()
    assert res.core_fault is not None and "estimator never ran" in res.core_fault and not res.core_raised
    assert not svc.done  # a core fault is latched like any fault: a supervisor reset may re-arm a fresh core


def test_service_survives_a_raising_core(rig) -> None:  # type: ignore[no-untyped-def]
    svc, bench = rig
    bench.offset = 0.0
    _drive(svc, bench, 3)
    assert svc.armed

    def boom(m):  # type: ignore[no-untyped-def]
        raise ZeroDivisionError("float division by zero")

    svc.ctrl.step = boom  # type: ignore[method-assign]
    cmds = _drive(svc, bench, 200)
    assert svc.done and "controller core error" in svc.end_reason and "ZeroDivisionError" in svc.end_reason
    assert svc.fault & FaultBit.INTERNAL and svc.safety.state is SafetyState.SAFE
    live = [c for c in cmds if int(c["CtrlMode"]) == CtrlMode.LOCKSTEP]
    assert live[-1]["PmsmTorqueCmd"] < 17.0  # the ordered ramp was sent live, then the safe command
    assert int(cmds[-1]["CtrlMode"]) == CtrlMode.SAFE and cmds[-1]["PmsmTorqueCmd"] == 0.0
    res = svc.result()
    assert res.core_raised and "ZeroDivisionError" in (res.core_fault or "")
    assert any("controller core: raised ZeroDivisionError" in r for r in _reasons(svc))


def test_run_exits_non_zero_after_a_core_fault(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """``brdct-hil run`` against a bench whose PsSpeed reads 0.3 rad/s high: exit 1, reason on stderr
    and in rx_stats.json, the bench left with the safe command -- no traceback."""
    node = replace(_node(tmp_path), service=replace(load_node_config().service, exit_on_stop=True))
    node = replace(node, controller=str(Path(cli.__file__).resolve().parents[1] / "config" / "controller.yaml"))
    cfg = tmp_path / "node.yaml"
    cfg.write_text(yaml.safe_dump(node_config_to_mapping(node), sort_keys=False), encoding="utf-8")
    codec = BusCodec.default()
    bus = open_bus(node.bus)
    bench = _Bench(codec, bus, 0.3)
    cmds: list[dict] = []
    done = threading.Event()

    def play() -> None:
        try:
            if bus.recv(30.0) is None:  # the service's idle heartbeat: it is listening
                return
            for k in range(400):
                if done.is_set():
                    return
                bench.cycle(k)
                cmds.extend(bench.commands(timeout_s=1.0))
                if k > 60 and int(cmds[-1]["CtrlMode"]) == CtrlMode.SAFE:
                    bench.send("SUPERVISOR_REQ", {"ShiftRequest": 0, "ModeRequest": 0, "ResetRequest": 0})
                    bench.cycle(k + 1)
                    return
        finally:
            done.set()

    th = threading.Thread(target=play, daemon=True)
    th.start()
    try:
        code = cli.main(["run", "--config", str(cfg), "--out", str(tmp_path / "run")])
    finally:
        done.set()
        th.join(5.0)
        bus.shutdown()
    err = capsys.readouterr().err
    assert code == 1, err
    assert "controller core fault" in err and "estimator never ran" in err and "Traceback" not in err
    stats = json.loads((tmp_path / "run" / "rx_stats.json").read_text())
    assert any("estimator never ran" in tr["reason"] for tr in stats["safety"]["transitions"])
    assert stats["safety"]["fault_bits"] & FaultBit.INTERNAL
    assert int(cmds[-1]["CtrlMode"]) == CtrlMode.SAFE and cmds[-1]["PmsmTorqueCmd"] == 0.0


# -- the replay -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def shift_point_msgs(ctrl_cfg, plant_cfg) -> list[can.Message]:  # type: ignore[no-untyped-def]
    from test_replay import lockstep_messages

    return lockstep_messages(BusCodec.default(), ctrl_cfg, plant_cfg, 0.7)  # the shift point is at about 0.5 s


def _with_ps_offset(msgs: list[can.Message], offset: float) -> list[can.Message]:
    codec = BusCodec.default()
    fid = codec.frame_id("BENCH_SPEED")
    out = []
    for m in msgs:
        if m.arbitration_id == fid:
            d = codec.decode(fid, m.data)
            sig = dict(d.signals, PsSpeed=d.signals["PsSpeed"] + offset)
            m = can.Message(timestamp=m.timestamp, arbitration_id=fid, is_extended_id=False, is_rx=m.is_rx,
                            data=codec.encode("BENCH_SPEED", sig, d.counter), channel=m.channel)
        out.append(m)
    return out


def test_replay_of_the_offset_log_diverges_at_the_core_fault(tmp_path: Path, capsys, shift_point_msgs) -> None:  # type: ignore[no-untyped-def]
    """The issue's log: the re-run reported "0 diverged" and the crash only as a note."""
    from test_replay import replay, summary, write

    log = write(tmp_path / "offset.blf", _with_ps_offset(shift_point_msgs, 0.3))
    code, out, _ = replay(capsys, log, "--out", tmp_path / "o", "--no-plots")
    rr = summary(tmp_path / "o")["rerun"]
    assert rr["controller_error"] is None and "estimator never ran" in rr["controller_fault"]
    assert rr["diverged"] > 0 and rr["first_divergence"]["phase"] == "aborted"
    assert rr["controller_fault"].startswith(f"cycle {rr['first_divergence']['cycle']}: ")  # diverges where it faulted
    # the shift point: 0.507 s with the ideal sensors, 0.481 s with the realistic default set
    assert 0.47 <= rr["first_divergence"]["t_ctrl_s"] <= 0.52
    assert "controller core fault" in out and code == 0  # compared like any command: the log itself is fine


def test_replay_counts_a_crash_of_the_rerun_as_divergence(tmp_path: Path, capsys, monkeypatch, shift_point_msgs) -> None:  # type: ignore[no-untyped-def]
    from test_replay import replay, summary, write

    import brdct_hil.replay.engine as engine_mod
    import brdct_hil.replay.rerun as rerun_mod

    class Crashing(ShiftController):
        def step(self, m):  # type: ignore[no-untyped-def]
            if m.t_s >= 0.1 - 1e-9:
                raise RuntimeError("core bug")
            return super().step(m)

    monkeypatch.setattr(rerun_mod, "ShiftController", Crashing)
    log = write(tmp_path / "run.blf", shift_point_msgs)
    code, out, _ = replay(capsys, log, "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    rr = s["rerun"]
    assert code != 0 and code == getattr(engine_mod, "EXIT_RERUN_FAILED", None)
    assert (rr["compared"], rr["equal"], rr["diverged"], rr["not_rerun_after_error"]) == (100, 100, 1, 599)
    fd = rr["first_divergence"]
    assert fd["cycle"] == 100 and "RuntimeError: core bug" in fd["controller_error"] and fd["recorded_hex"]
    assert s["first_divergence_s"] == pytest.approx(0.1, abs=0.001)
    assert "1 diverged" in out and "counted as divergence" in out
