"""RX checks: E2E/freshness on top of RxMonitor, plausibility, stuck-at, hold-last-value bound."""

from __future__ import annotations

import dataclasses
import functools
import math
import random
from collections.abc import Mapping

import pytest

from brdct_hil.bus.codec import BusCodec, DecodedFrame, FrameStatus
from brdct_hil.bus.contract import FaultBit
from brdct_hil.bus.e2e import counter_of, next_counter
from brdct_hil.errors import ConfigError
from brdct_hil.params import load_controller
from brdct_hil.safety.config import SafetyParams, check_against_codec, load_safety
from brdct_hil.safety.rx_checks import RxChecks, RxResult, SpeedCheck, StuckDetector

MS = 1e-3
W_PS = 26.18  # 250 rpm, first gear


@pytest.fixture(scope="module")
def params(codec: BusCodec) -> SafetyParams:
    return load_safety(codec=codec)


def make_rx(codec: BusCodec, params: SafetyParams, **rx_overrides: object) -> RxChecks:
    if rx_overrides:
        params = dataclasses.replace(params, rx=dataclasses.replace(params.rx, **rx_overrides))
    return RxChecks(codec, params, load_controller().powertrain, dt_s=MS, t0_s=0.0)


class Bench:
    """Bench frames as sim_ecu sends them (clipped to the DBC range, live noise), fed to an RxChecks."""

    def __init__(self, codec: BusCodec, rx: RxChecks, seed: int = 3) -> None:
        self.codec, self.rx = codec, rx
        self.rng = random.Random(seed)
        self.counters = dict.fromkeys(codec.names, 0)
        pt = load_controller().powertrain
        w_out = W_PS / pt.ratio1
        self.values: dict[str, dict[str, float]] = {
            "BENCH_SPEED": {"PsSpeed": W_PS, "Clutch2Speed": pt.ratio2 * w_out, "WheelSpeed": w_out},
            "BENCH_ACTUATOR": {"Act1Angle": 0.054, "Act2Angle": 0.0, "Act1Force": 250.0, "Act2Force": 0.0},
            "BENCH_TORQUE": {"PsTorque": 17.0, "DriveTorque": 150.0},
            "BENCH_STATUS": {"Clutch1Speed": W_PS, "BenchState": 0, "CtrlHeartbeatLost": 0, "Clutch1Temp": 363.15, "Clutch2Temp": 363.15},
            "SUPERVISOR_REQ": {"ShiftRequest": 0, "ResetRequest": 0, "ModeRequest": 1},
        }
        self.noise = {"PsSpeed": 0.005, "Clutch2Speed": 0.005, "WheelSpeed": 0.005, "Clutch1Speed": 0.005,
                      "PsTorque": 0.05, "DriveTorque": 0.05, "Act1Angle": 2e-6, "Act2Angle": 2e-6,
                      "Act1Force": 0.1, "Act2Force": 0.1}  # fmt: skip

    def encode(self, name: str, overrides: Mapping[str, float] | None = None, counter: int | None = None) -> bytes:
        vals = dict(self.values[name])
        for k in vals:
            vals[k] += self.rng.gauss(0.0, self.noise.get(k, 0.0)) if k in self.noise else 0.0
        vals.update(overrides or {})
        clipped = {k: min(max(v, self.codec.signal_range(name, k)[0]), self.codec.signal_range(name, k)[1]) for k, v in vals.items()}
        if counter is None:
            counter = self.counters[name]
            self.counters[name] = next_counter(counter)
        return self.codec.encode(name, clipped, counter)

    def decoded(self, name: str, overrides: Mapping[str, float] | None = None, counter: int | None = None) -> DecodedFrame:
        return self.codec.decode(self.codec.frame_id(name), self.encode(name, overrides, counter))

    def send(self, name: str, t: float, overrides: Mapping[str, float] | None = None, counter: int | None = None) -> bool:
        return self.rx.update(self.decoded(name, overrides, counter), t)

    def cycle(self, k: int, skip: tuple[str, ...] = (), **overrides: Mapping[str, float]) -> None:
        t = k * MS
        if k % 100 == 0 and "SUPERVISOR_REQ" not in skip:
            self.send("SUPERVISOR_REQ", t, overrides.get("SUPERVISOR_REQ"))
        if k % 10 == 0 and "BENCH_STATUS" not in skip:
            self.send("BENCH_STATUS", t, overrides.get("BENCH_STATUS"))
        for name in ("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE"):
            if name not in skip:
                self.send(name, t, overrides.get(name))


def run(bench: Bench, k0: int, k1: int, **kw: object):  # type: ignore[no-untyped-def]
    out = []
    for k in range(k0, k1):
        bench.cycle(k, **kw)  # type: ignore[arg-type]
        out.append(bench.rx.evaluate(k * MS))
    return out


# -- nominal: no false alarms ------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def nominal_trace() -> dict[str, list[float]]:
    from brdct_hil.simulate import run_offline
    from sim_ecu.plant_params import load_plant

    return run_offline(load_controller(), load_plant()).data


def test_nominal_upshift_raises_no_alarm(codec: BusCodec, params: SafetyParams) -> None:
    """The whole default up-shift (plant truth + sensor noise + DBC quantisation): every cycle ok, no warning."""
    d = nominal_trace()
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    g = random.Random(1).gauss
    for k in range(len(d["t_s"])):
        t = k * MS
        if k % 100 == 0:
            bench.send("SUPERVISOR_REQ", t)
        if k % 10 == 0:
            bench.send("BENCH_STATUS", t, {"Clutch1Speed": d["w_c1_rad_s"][k] + g(0, 0.005), "Clutch2Temp": d["temp2_c"][k] + 273.15})
        bench.send("BENCH_SPEED", t, {"PsSpeed": d["w_ps_rad_s"][k] + g(0, 0.005), "Clutch2Speed": d["w_c2_rad_s"][k] + g(0, 0.005),
                                      "WheelSpeed": d["w_v_rad_s"][k] + g(0, 0.005)}, counter_of(k))  # fmt: skip
        bench.send("BENCH_ACTUATOR", t, {"Act1Angle": d["theta1_rad"][k] + g(0, 2e-6), "Act2Angle": d["theta2_rad"][k] + g(0, 2e-6),
                                         "Act1Force": d["force1_n"][k] + g(0, 0.1), "Act2Force": d["force2_n"][k] + g(0, 0.1)}, counter_of(k))  # fmt: skip
        bench.send("BENCH_TORQUE", t, {"PsTorque": d["t_ps_nm"][k] + g(0, 0.05), "DriveTorque": d["t_d_nm"][k] + g(0, 0.05)}, counter_of(k))
        phase = int(d["phase"][k])
        expect = 1 if phase == 0 and t >= 0.2 else 2 if phase == 4 and t >= 2.11 else None
        r = rx.evaluate(t, expect)
        rx.note_command(d["force1_cmd_n"][k], d["force2_cmd_n"][k])
        assert r.ok and r.warn_bits == 0 and not r.held, (k, r)
    assert rx.plausibility_rejects == {}


# -- E2E: a failing frame never updates state ------------------------------------------------------


def test_failing_frames_never_update_state(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    run(bench, 0, 5)
    good = rx.evaluate(4 * MS).measurement
    assert good is not None and abs(good.w_ps_rad_s - W_PS) < 0.05
    crc_bad = bytearray(bench.encode("BENCH_SPEED", {"PsSpeed": 99.0}))
    crc_bad[0] ^= 0x10
    dlc_bad = bench.encode("BENCH_SPEED", {"PsSpeed": 98.0})[:6]
    last = rx.monitor.counter("BENCH_SPEED")
    assert last is not None
    repeated = bench.encode("BENCH_SPEED", {"PsSpeed": 97.0}, counter=last)
    jumped = bench.encode("BENCH_SPEED", {"PsSpeed": 96.0}, counter=counter_of(last + 7))
    fid = codec.frame_id("BENCH_SPEED")
    for data, status in ((bytes(crc_bad), FrameStatus.BAD_CRC), (dlc_bad, FrameStatus.BAD_DLC), (repeated, FrameStatus.OK), (jumped, FrameStatus.OK)):
        dec = codec.decode(fid, data)
        assert dec.status is status
        assert not rx.update(dec, 5 * MS)
        assert rx.monitor.values("BENCH_SPEED")["PsSpeed"] < 30.0  # the stored values are untouched
    r = rx.evaluate(5 * MS)
    assert r.measurement is not None and r.measurement.w_ps_rad_s == good.w_ps_rad_s
    assert r.warn_bits & FaultBit.RX_CRC and r.warn_bits & FaultBit.RX_DLC_OR_UNKNOWN and r.warn_bits & FaultBit.RX_COUNTER
    s = rx.monitor.stats().messages["BENCH_SPEED"]
    assert (s.bad_crc, s.bad_dlc, s.bad_counter) == (1, 1, 2)


def test_leaky_window_faults_then_recovers_only_when_leaked(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params, hold_max_cycles=0)
    bench = Bench(codec, rx)
    run(bench, 0, 3)
    fid = codec.frame_id("BENCH_TORQUE")
    bad = bytearray(bench.encode("BENCH_TORQUE"))
    bad[-1] ^= 0xFF
    for _ in range(rx.e2e.bad_counter_limit):  # limit bad frames (fresh values keep arriving from the good ones)
        rx.update(codec.decode(fid, bytes(bad)), 3 * MS)
    r = rx.evaluate(3 * MS)
    assert not r.ok and r.fault_bits & FaultBit.RX_CRC and r.fault_bits & FaultBit.HOLD_LIMIT
    # good frames leak the window one level each: invalid until back at 0
    for k in range(3, 3 + rx.e2e.bad_counter_limit - 1):
        bench.cycle(k)
        assert not rx.evaluate(k * MS).ok
    bench.cycle(3 + rx.e2e.bad_counter_limit - 1)
    assert rx.evaluate((3 + rx.e2e.bad_counter_limit - 1) * MS).ok


# -- freshness and the hold-last-value bound ------------------------------------------------------


@pytest.mark.parametrize("name", ["BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE", "BENCH_STATUS"])
def test_missing_frame_is_held_at_most_n_cycles_then_faults(codec: BusCodec, params: SafetyParams, name: str) -> None:
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    run(bench, 0, 21)
    last_good_k = 20
    before = rx.evaluate(20 * MS).measurement
    hold_max = params.rx.hold_max_cycles
    cycle_s = codec.cycle_time_s(name)
    timeout_s = rx.e2e.timeout_factor * cycle_s
    stale_from = next(k for k in range(21, 100) if k * MS - last_good_k * MS > timeout_s)  # same float arithmetic
    results = run(bench, 21, stale_from + hold_max + 3, skip=(name,))
    by_k = dict(zip(range(21, stale_from + hold_max + 3), results))
    for k, r in by_k.items():
        if k < stale_from:
            assert r.ok and not r.held, (k, r)
        elif k < stale_from + hold_max:
            assert r.ok and r.held == (name,) and r.warn_bits & FaultBit.RX_TIMEOUT, (k, r)
            held_m = r.measurement
            assert held_m is not None
            if name == "BENCH_SPEED":  # the held values are the last usable ones
                assert held_m.w_ps_rad_s == before.w_ps_rad_s  # type: ignore[union-attr]
        else:
            assert not r.ok and r.fault_bits & FaultBit.RX_TIMEOUT and r.fault_bits & FaultBit.HOLD_LIMIT, (k, r)
    fault_k = stale_from + hold_max
    assert (fault_k - last_good_k) * MS <= rx.detect_bound_s(name) + 1e-12
    if name == "BENCH_STATUS":
        assert by_k[fault_k].fault_bits & FaultBit.BENCH_HEARTBEAT_LOST


def test_never_received_gives_no_measurement(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params)
    r = rx.evaluate(0.0)
    assert not r.ok and r.measurement is None and r.fault_bits & FaultBit.RX_TIMEOUT
    bench = Bench(codec, rx)
    bench.cycle(0, skip=("BENCH_ACTUATOR",))
    r = rx.evaluate(0.0)
    assert not r.ok and r.measurement is None and set(r.reasons) == {"BENCH_ACTUATOR"}


def test_supervisor_required_or_not(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    results = run(bench, 0, 5, skip=("SUPERVISOR_REQ",))
    assert not any(r.ok for r in results) and all(r.fault_bits & FaultBit.RX_TIMEOUT for r in results)
    rx2 = make_rx(codec, params, supervisor_required=False)
    assert all(r.ok for r in run(Bench(codec, rx2), 0, 5, skip=("SUPERVISOR_REQ",)))
    assert rx2.supervisor(0.004) is None
    assert rx.supervisor(0.004) is None
    run(bench, 100, 101)
    assert rx.supervisor(0.1) == {"ShiftRequest": 0.0, "ResetRequest": 0.0, "ModeRequest": 1.0}


# -- plausibility -----------------------------------------------------------------------------------


def _range_cases() -> list[tuple[str, float]]:
    """Every configured range x each side the DBC leaves room on: (key, an encodable implausible value)."""
    codec, ranges = BusCodec.default(), load_safety().plausibility.ranges
    cases = []
    for key, (lo, hi) in sorted(ranges.items()):
        dlo, dhi = codec.signal_range(*key.split("."))
        cases += [(key, v) for v in (dhi, hi + 0.5 * (dhi - hi), lo - 0.5 * (lo - dlo), dlo) if v > hi or v < lo]
    return cases


@pytest.mark.parametrize(("key", "value"), _range_cases())
def test_range_violation_is_held_then_faults(codec: BusCodec, params: SafetyParams, key: str, value: float) -> None:
    frame, signal = key.split(".")
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    run(bench, 0, 20)
    results = run(bench, 20, 40, **{frame: {signal: value}})
    first_bad = next(i for i, r in enumerate(results) if not r.ok)
    assert all(r.warn_bits & FaultBit.PLAUSIBILITY for r in results[:first_bad] if r.held)
    assert results[first_bad].fault_bits & FaultBit.PLAUSIBILITY and results[first_bad].fault_bits & FaultBit.HOLD_LIMIT
    assert first_bad <= (params.rx.hold_max_cycles + 1) + (10 if frame == "BENCH_STATUS" else 0)


def test_gradient_spike_is_held_but_a_noise_burst_faults(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    run(bench, 0, 20)
    spike = run(bench, 20, 21, BENCH_SPEED={"PsSpeed": W_PS + 3.0}) + run(bench, 21, 26)
    assert all(r.ok for r in spike) and spike[0].warn_bits & FaultBit.PLAUSIBILITY  # up and down: 2 held cycles
    rng = random.Random(5)
    burst = [run(bench, k, k + 1, BENCH_SPEED={"PsSpeed": W_PS + rng.gauss(0, 5.0)})[0] for k in range(26, 60)]
    assert any(r.fault_bits & FaultBit.PLAUSIBILITY and r.fault_bits & FaultBit.HOLD_LIMIT for r in burst)
    assert rx.plausibility_rejects["gradient"] >= 4


def test_speed_check_ratios(params: SafetyParams) -> None:
    pt = load_controller().powertrain
    sc = SpeedCheck(pt, params)
    w_out = W_PS / pt.ratio1
    w_c2 = pt.ratio2 * w_out
    assert sc.ratios(W_PS, W_PS, w_c2, None) is None  # first gear, consistent
    assert "differs" in (sc.ratios(W_PS, W_PS, w_c2 + 1.0, None) or "")  # clutch 1 locked, w_c2 wrong by 1 rad/s
    assert sc.ratios(W_PS + 5.0, W_PS, w_c2 + 1.0, None) is None  # no clutch locked (inertia phase): not checked
    assert "should be locked" in (sc.ratios(W_PS + 0.6, W_PS, w_c2, 1) or "")  # first gear while armed: slip 0.6
    assert sc.ratios(W_PS + 0.4, W_PS, w_c2, 1) is None
    assert sc.ratios(w_c2, W_PS, w_c2, 2) is None  # second gear: clutch 2 locked, consistent
    assert "should be locked" in (sc.slip2(w_c2 + 1.0, w_c2, 2) or "")
    assert "wheel" in (sc.wheel(w_c2, w_out + 3.5) or "")
    assert sc.wheel(w_c2, w_out + 2.5) is None


def test_ratio_inconsistency_faults_via_bench_status(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    run(bench, 0, 20)
    off = {"BENCH_STATUS": {"Clutch1Speed": W_PS + 2.0}}  # |w_ps - w_c1| = 2 rad/s: clutch 1 slips...
    assert all(r.ok for r in run(bench, 20, 60, **off))  # ...clutch 2 does not lock either: nothing to check (inertia phase)
    results = []
    for k in range(60, 100):  # armed in first gear: clutch 1 must be locked
        bench.cycle(k, **off)
        results.append(rx.evaluate(k * MS, expect_locked=1))
    first = next(i for i, r in enumerate(results) if not r.ok)
    assert results[first].fault_bits & FaultBit.PLAUSIBILITY and results[first].fault_bits & FaultBit.HOLD_LIMIT
    assert "should be locked" in results[first].reasons["BENCH_STATUS"]
    # the expectation applies from the next frame on: judged at the BENCH_STATUS of k = 70 and confirmed at the
    # ratio_confirm_checks-th one in a row (k = 80 with 2), then held 3 cycles
    confirm = params.plausibility.ratio_confirm_checks
    assert confirm == 2 and first == 10 * confirm + params.rx.hold_max_cycles
    assert rx.plausibility_rejects["ratios_unconfirmed"] == confirm - 1 and rx.plausibility_rejects["ratios"] == 1
    # clutch 1 locked (w_ps = w_c1) but the output shaft disagrees: w_c2 off by 2 rad/s
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    run(bench, 0, 20)
    results = run(bench, 20, 60, BENCH_SPEED={"Clutch2Speed": bench.values["BENCH_SPEED"]["Clutch2Speed"] + 2.0})
    assert any(r.fault_bits & FaultBit.PLAUSIBILITY for r in results)
    assert rx.plausibility_rejects["ratios"] >= 1


def _status_pattern(codec: BusCodec, params: SafetyParams, bad_checks: set[int], offset: float = 0.7,
                    n_checks: int = 12, **plaus: int) -> tuple[list[RxResult], RxChecks]:  # fmt: skip
    """Armed in first gear (clutch 1 must be locked); BENCH_STATUS check i (k = 20 + 10 i) off by ``offset``."""
    p = dataclasses.replace(params, plausibility=dataclasses.replace(params.plausibility, **plaus)) if plaus else params
    rx = make_rx(codec, p)
    bench = Bench(codec, rx)
    run(bench, 0, 20)
    results = []
    for k in range(20, 20 + 10 * n_checks):
        i, on_status = divmod(k - 20, 10)
        off = {"BENCH_STATUS": {"Clutch1Speed": W_PS + offset}} if on_status == 0 and i in bad_checks else {}
        bench.cycle(k, **off)
        results.append(rx.evaluate(k * MS, expect_locked=1))
    return results, rx


def test_one_implausible_status_sample_is_no_verdict_and_not_used(codec: BusCodec, params: SafetyParams) -> None:
    """A single BENCH_STATUS whose clutch-1 speed disagrees with the ratio (an encoder's noise tail near standstill) is
    no fault: its values are not used (the clutch-1 speed stays carried forward), it is counted and warned. With
    ratio_confirm_checks 1 the same sample trips."""
    assert (params.plausibility.ratio_confirm_checks, params.plausibility.ratio_confirm_window) == (2, 4)
    results, rx = _status_pattern(codec, params, {1})  # the status of k = 30
    assert all(r.ok and not r.fault_bits for r in results)
    assert rx.plausibility_rejects.get("ratios_unconfirmed") == 1 and "ratios" not in rx.plausibility_rejects
    w_c1 = [r.measurement.w_c1_rad_s for r in results]  # type: ignore[union-attr]
    assert all(abs(v - W_PS) < 0.1 for v in w_c1), max(w_c1)  # the +0.7 rad/s sample never reached the core
    assert results[10].warn_bits & FaultBit.PLAUSIBILITY and not results[11].warn_bits & FaultBit.PLAUSIBILITY
    assert any(r.fault_bits & FaultBit.PLAUSIBILITY for r in _status_pattern(codec, params, {1}, ratio_confirm_checks=1)[0])


def test_a_rejected_status_sample_keeps_the_clutch1_carry_forward(codec: BusCodec, params: SafetyParams) -> None:
    """First gear, speeds ramping at 20 rad/s^2; the BENCH_STATUS of k = 30 is an outlier (rejected, not used). The
    clutch-1 speed stays carried forward from the last used status with the clutch-2 speed's change since then (the
    rejected status used to restart the carry-forward while its value was dropped: 0.2 rad/s off for 10 ms)."""
    pt = load_controller().powertrain
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    worst = 0.0
    for k in range(0, 60):
        w = W_PS + 0.02 * k  # 20 rad/s^2
        bench.values["BENCH_SPEED"].update(PsSpeed=w, Clutch2Speed=pt.ratio2 * w / pt.ratio1, WheelSpeed=w / pt.ratio1)
        bench.values["BENCH_STATUS"]["Clutch1Speed"] = w
        off = {"BENCH_STATUS": {"Clutch1Speed": w + 0.7}} if k == 30 else {}
        bench.cycle(k, **off)
        r = rx.evaluate(k * MS, expect_locked=1 if k >= 20 else None)
        assert r.ok, (k, r.reasons)
        if k >= 20:
            worst = max(worst, abs(r.measurement.w_c1_rad_s - w))  # type: ignore[union-attr]
    assert rx.plausibility_rejects.get("ratios_unconfirmed") == 1
    assert worst < 0.1, worst  # 0.054 (0.039 without the outlier); 0.22 when the rejected status restarted it


@pytest.mark.parametrize("every", [1, 2, 3])
def test_an_intermittent_mismatch_trips_within_the_window(codec: BusCodec, params: SafetyParams, every: int) -> None:
    """A sensor that disagrees on every (2nd, 3rd) BENCH_STATUS check trips: 2 of the last 4 (never 2 in a row when
    alternating). None of its implausible values reaches the core before the verdict."""
    bad = set(range(1, 12, every))
    results, _ = _status_pattern(codec, params, bad, offset=3.0)
    first = next(i for i, r in enumerate(results) if not r.ok)
    assert results[first].fault_bits & FaultBit.PLAUSIBILITY and results[first].fault_bits & FaultBit.HOLD_LIMIT
    second_bad = sorted(bad)[1]
    assert first == 10 * second_bad + params.rx.hold_max_cycles  # judged at the second bad check, then held 3 cycles
    assert "of the last" in results[first].reasons["BENCH_STATUS"]
    assert all(abs(r.measurement.w_c1_rad_s - W_PS) < 0.1 for r in results[:first])  # type: ignore[union-attr]


def test_a_rare_glitch_is_warned_not_tripped(codec: BusCodec, params: SafetyParams) -> None:
    """One implausible check in every 4 never fills the window (2 of 4): no trip, but every one is warned and none
    of its values is used -- the price of not tripping on an encoder's noise tail."""
    results, rx = _status_pattern(codec, params, {1, 5, 9}, offset=3.0)
    assert all(r.ok for r in results)
    assert rx.plausibility_rejects.get("ratios_unconfirmed") == 3
    assert sum(bool(r.warn_bits & FaultBit.PLAUSIBILITY) for r in results) == 3
    assert all(abs(r.measurement.w_c1_rad_s - W_PS) < 0.1 for r in results)  # type: ignore[union-attr]


def test_a_recurring_glitch_trips_on_the_long_window(codec: BusCodec, params: SafetyParams) -> None:
    """One implausible check in every 4 never fills the short window (2 of 4), but the long one
    (ratio_longterm_checks 5 of the last ratio_longterm_window 50): it trips at the 5th, with the count in the reason.
    One in every 20 (at most 3 in any 50) only warns, for 100 checks (1 s)."""
    pl = params.plausibility
    assert (pl.ratio_longterm_checks, pl.ratio_longterm_window) == (5, 50)
    bad = set(range(1, 30, 4))
    results, rx = _status_pattern(codec, params, bad, offset=3.0, n_checks=30)
    first = next(i for i, r in enumerate(results) if not r.ok)
    fifth = sorted(bad)[4]
    assert first == 10 * fifth + params.rx.hold_max_cycles  # judged at the 5th bad check, then held 3 cycles
    assert "5 of the last" in results[first].reasons["BENCH_STATUS"], results[first].reasons
    assert all(abs(r.measurement.w_c1_rad_s - W_PS) < 0.1 for r in results[:first])  # type: ignore[union-attr]
    results, rx = _status_pattern(codec, params, set(range(1, 100, 20)), offset=3.0, n_checks=100)
    assert all(r.ok for r in results) and rx.plausibility_rejects.get("ratios_unconfirmed") == 5


def test_a_status_without_a_speed_snapshot_is_checked_against_the_next_speed_frame(codec: BusCodec, params: SafetyParams) -> None:
    """The BENCH_SPEED frames of k = 28, 29 are lost: the status of k = 30 finds no speed frame within
    speed_skew_max_s before it and waits for the next one (k = 30). Its clutch-1 speed is 3 rad/s off: that check finds
    it (one implausible check: not used, counted, warned). It used to be used unchecked: the +3 rad/s reached the core."""
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    run(bench, 0, 20)
    results = []
    for k in range(20, 60):
        skip = ("BENCH_SPEED",) if k in (28, 29) else ()
        if skip:  # sent and lost: its counter moved on
            bench.counters["BENCH_SPEED"] = next_counter(bench.counters["BENCH_SPEED"])
        off = {"BENCH_STATUS": {"Clutch1Speed": W_PS + 3.0}} if k == 30 else {}
        bench.cycle(k, skip=skip, **off)
        results.append(rx.evaluate(k * MS, expect_locked=1))
    assert all(r.ok for r in results), [r.reasons for r in results if not r.ok]
    assert rx.plausibility_rejects.get("ratios_unconfirmed") == 1 and "ratios_unchecked" not in rx.plausibility_rejects
    assert all(abs(r.measurement.w_c1_rad_s - W_PS) < 0.1 for r in results)  # type: ignore[union-attr]
    # (the speed frame of k = 30 is an E2E counter jump after the two lost: the check runs against k = 31's)
    assert any(r.warn_bits & FaultBit.PLAUSIBILITY for r in results[10:12])
    # the same status with its speed frames there: checked at once, the same verdict
    rx2 = make_rx(codec, params)
    bench2 = Bench(codec, rx2)
    run(bench2, 0, 20)
    for k in range(20, 40):
        bench2.cycle(k, **({"BENCH_STATUS": {"Clutch1Speed": W_PS + 3.0}} if k == 30 else {}))
        assert abs(rx2.evaluate(k * MS, expect_locked=1).measurement.w_c1_rad_s - W_PS) < 0.1  # type: ignore[union-attr]
    assert rx2.plausibility_rejects.get("ratios_unconfirmed") == 1


def test_statuses_that_cannot_be_checked_are_not_used_and_trip_as_implausible_ones(codec: BusCodec, params: SafetyParams) -> None:
    """Around the statuses of k = 30 and 40 every BENCH_SPEED is implausible (PsSpeed beyond its range): their clutch-1
    speeds, 3 rad/s off, cannot be checked. Not used (they were, unchecked), and for the verdict an unchecked status
    counts as an implausible check: the second one in the window trips, with the reason."""
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    run(bench, 0, 20)
    hi = codec.signal_range("BENCH_SPEED", "PsSpeed")[1]
    results = []
    for k in range(20, 60):
        over = {"BENCH_SPEED": {"PsSpeed": hi}} if k in (29, 30, 39, 40) else {}
        if k in (30, 40):
            over["BENCH_STATUS"] = {"Clutch1Speed": W_PS + 3.0}
        bench.cycle(k, **over)
        results.append(rx.evaluate(k * MS, expect_locked=1))
    assert rx.plausibility_rejects.get("ratios_unchecked") == 2
    first = next(i for i, r in enumerate(results) if not r.ok)
    assert first > 20, results[first].reasons  # the first unchecked status is no verdict
    assert results[first].fault_bits & FaultBit.PLAUSIBILITY
    assert any("could not be checked" in v for v in results[first].reasons.values()), results[first].reasons
    assert all(abs(r.measurement.w_c1_rad_s - W_PS) < 0.1 for r in results[:first])  # type: ignore[union-attr]


def test_sensor_set_skew_detects_a_delayed_frame(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    for k in range(0, 20):
        bench.cycle(k, skip=("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE"))
        for name in ("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE"):
            bench.send(name, k * MS, counter=counter_of(k))
        assert rx.evaluate(k * MS).ok
    results = []
    for k in range(20, 40):  # BENCH_TORQUE arrives intact and on time by arrival, but 3 frames behind
        bench.cycle(k, skip=("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE"))
        bench.send("BENCH_SPEED", k * MS, counter=counter_of(k))
        bench.send("BENCH_ACTUATOR", k * MS, counter=counter_of(k))
        bench.send("BENCH_TORQUE", k * MS, counter=counter_of(k - 3) if k > 20 else counter_of(k - 1))
        results.append(rx.evaluate(k * MS))
    assert not results[-1].ok and results[-1].fault_bits & FaultBit.PLAUSIBILITY
    assert "skewed by 3" in results[-1].reasons["sensor_set"]


# -- stuck-at ----------------------------------------------------------------------------------------


def test_stuck_detector_plain_exempt_and_excited(params: SafetyParams) -> None:
    rules = params.stuck.signals
    speed = StuckDetector("BENCH_SPEED.PsSpeed", rules["BENCH_SPEED.PsSpeed"])
    n = rules["BENCH_SPEED.PsSpeed"].frames
    assert not any(speed.feed(26.0, None) for _ in range(n - 1))
    assert speed.feed(26.0, None)  # the n-th identical value
    assert not speed.feed(26.01, None)  # moves again
    zero = StuckDetector("BENCH_SPEED.PsSpeed", rules["BENCH_SPEED.PsSpeed"])
    assert not any(zero.feed(0.0, None) for _ in range(10 * n))  # standstill at the DBC minimum: exempt
    force = StuckDetector("BENCH_ACTUATOR.Act2Force", rules["BENCH_ACTUATOR.Act2Force"])
    assert not any(force.feed(250.0, 250.0) for _ in range(10 * n))  # constant command: a constant force is fine
    assert not any(force.feed(250.0, None) for _ in range(n))  # command not live: no evidence
    verdicts = [force.feed(250.0, 250.0 + min(k, 20)) for k in range(n + 30)]  # command ramps 20 N, sensor frozen
    first = verdicts.index(True)
    assert all(verdicts[first:]) and first == n + 10 - 1  # counted from the frame the command had moved 10 N
    angle = StuckDetector("BENCH_ACTUATOR.Act1Angle", rules["BENCH_ACTUATOR.Act1Angle"])
    assert not any(angle.feed(0.0, f) for f in range(200))  # retracted end stop: exempt while the force changes
    assert any(angle.feed(0.05, 250.0 + f) for f in range(200))  # frozen mid-stroke while its force moved


def test_stuck_force_through_rx_checks(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    results = []
    for k in range(0, 200):
        f2 = 0.0 if k < 60 else min(5.0 * (k - 60), 200.0)  # commanded force ramps from k = 60
        bench.cycle(k, BENCH_ACTUATOR={"Act2Force": 50.0} if k >= 50 else {"Act2Force": f2})
        results.append(rx.evaluate(k * MS))
        rx.note_command(250.0, f2)
    first_fault = next(k for k, r in enumerate(results) if not r.ok)
    assert results[first_fault].fault_bits & FaultBit.PLAUSIBILITY
    assert "stuck" in results[first_fault].reasons["BENCH_ACTUATOR"]
    frames = params.stuck.signals["BENCH_ACTUATOR.Act2Force"].frames
    assert 62 + frames - 1 <= first_fault <= 62 + frames + params.rx.hold_max_cycles + 1


# -- bench state, unknown IDs ---------------------------------------------------------------------


def test_bench_safe_state_faults_at_once(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    run(bench, 0, 20)
    bench.values["BENCH_STATUS"]["BenchState"] = 1
    r = run(bench, 20, 21)[0]
    assert not r.ok and r.fault_bits == FaultBit.BENCH_SAFE_STATE
    bench.values["BENCH_STATUS"].update(BenchState=0, CtrlHeartbeatLost=1)
    r = run(bench, 30, 31)[0]
    assert r.fault_bits == FaultBit.BENCH_SAFE_STATE and "heartbeat" in r.reasons["BENCH_STATUS"]


def test_unknown_id_flood_faults_but_strays_do_not(codec: BusCodec, params: SafetyParams) -> None:
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    stray = DecodedFrame(None, 0x001, FrameStatus.UNKNOWN_ID, {}, None)
    for k in range(0, 1000):  # one stray unknown frame every 10 ms
        bench.cycle(k)
        if k % 10 == 0:
            rx.update(stray, k * MS)
        r = rx.evaluate(k * MS)
        assert r.ok
    flood_results = []
    for k in range(1000, 1030):  # 5 kHz babble
        bench.cycle(k)
        for i in range(5):
            rx.update(stray, (k + i / 5) * MS)
        flood_results.append(rx.evaluate(k * MS))
    first = next(i for i, r in enumerate(flood_results) if r.fault_bits & FaultBit.RX_DLC_OR_UNKNOWN)
    assert first <= 11
    assert rx.stats()["unknown_ids"] == {"0x001": 100 + 30 * 5}


@pytest.mark.parametrize(("wall_per_cycle_s", "per_cycle", "trips"), [
    (0.018, 18, False),   # a 1 kHz flood while the lockstep cycle takes 18 ms (emulated VM): 1000/s < 2000/s
    (0.018, 60, True),    # 3.3 kHz on the wall clock: a babbling node however slow the lockstep
    (0.0001, 5, True),    # lockstep 10x faster than real time: 5 frames per cycle is 5 kHz of bus time
    (0.0001, 1, False),   # ... 1 per cycle is within the per-cycle leak
], ids=["slow-1kHz", "slow-3kHz", "fast-5-per-cycle", "fast-1-per-cycle"])  # fmt: skip
def test_lockstep_unknown_id_rate_is_judged_on_the_longer_clock(codec: BusCodec, params: SafetyParams,
                                                                wall_per_cycle_s: float, per_cycle: int, trips: bool) -> None:
    """In lockstep the cycle clock (t_s) and the wall clock (the receive stamps) run at different
    speeds; the unknown-ID level leaks by the one that ran longer. Without the stamps a 1 kHz cangen
    flood in the TCG VM (18 ms per lockstep cycle) was 18 frames per cycle and tripped every shift."""
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    stray = DecodedFrame(None, 0x7E5, FrameStatus.UNKNOWN_ID, {}, None)
    wall0 = 1.7e9
    faulted = False
    for k in range(400):
        bench.cycle(k)
        for i in range(per_cycle):
            rx.update(stray, k * MS, wall0 + (k + i / per_cycle) * wall_per_cycle_s)
        faulted |= bool(rx.evaluate(k * MS).fault_bits & FaultBit.RX_DLC_OR_UNKNOWN)
    assert faulted is trips
    if wall_per_cycle_s > MS and not trips:  # the same traffic judged on the cycle clock alone: a babble
        rx2 = make_rx(codec, params)
        bench2 = Bench(codec, rx2)
        old_rule = False
        for k in range(400):
            bench2.cycle(k)
            for _ in range(per_cycle):
                rx2.update(stray, k * MS)
            old_rule |= bool(rx2.evaluate(k * MS).fault_bits & FaultBit.RX_DLC_OR_UNKNOWN)
        assert old_rule


def test_a_non_finite_receive_stamp_does_not_drain_the_unknown_id_level(codec: BusCodec, params: SafetyParams) -> None:
    """An infinite stamp would leak the level by an infinite wall time once: a babbling node on a bus whose
    stamps come from the sender (udp_multicast) could reset it. Non-finite stamps are ignored."""
    rx = make_rx(codec, params)
    bench = Bench(codec, rx)
    stray = DecodedFrame(None, 0x7E5, FrameStatus.UNKNOWN_ID, {}, None)
    faulted = False
    for k in range(100):
        bench.cycle(k)
        for i in range(10):  # 10 per cycle: a babble by either clock
            rx.update(stray, k * MS, math.inf if i == 9 else 1.7e9 + (k + i / 10) * MS)
        faulted |= bool(rx.evaluate(k * MS).fault_bits & FaultBit.RX_DLC_OR_UNKNOWN)
    assert faulted


# -- config against the DBC -------------------------------------------------------------------------


def test_config_names_checked_against_the_dbc(codec: BusCodec, params: SafetyParams) -> None:
    bad = dataclasses.replace(
        params,
        plausibility=dataclasses.replace(params.plausibility, ranges={**params.plausibility.ranges, "BENCH_SPEED.Nope": [0.0, 1.0], "NOFRAME.X": [0.0, 1.0]}),
        tx=dataclasses.replace(params.tx, allowed_frames=["CTRL_CMD", "CTRL_STAT"], force_max_n=5000.0),
    )
    with pytest.raises(ConfigError) as exc:
        check_against_codec(bad, codec, "config/safety.yaml")
    text = str(exc.value)
    assert "\n" not in text and text.startswith("config/safety.yaml: ")
    for part in ("plausibility.ranges.BENCH_SPEED.Nope", "NOFRAME", "tx.allowed_frames[1]", "tx.force_max_n: 5000"):
        assert part in text


def _each_edit_refused(tmp_path, name: str, loader, edits) -> None:  # type: ignore[no-untyped-def]
    """Each (old, new, expect) edit of the shipped config ``name`` is a ConfigError naming the file and ``expect``."""
    from brdct_hil.params import CONFIG_DIR

    text = (CONFIG_DIR / name).read_text()
    for old, new, expect in edits:
        assert old in text
        path = tmp_path / name
        path.write_text(text.replace(old, new, 1))
        with pytest.raises(ConfigError) as exc:
            loader(path)
        assert expect in str(exc.value) and str(path) in str(exc.value)


def test_safety_yaml_rules(tmp_path) -> None:  # type: ignore[no-untyped-def]
    _each_edit_refused(tmp_path, "safety.yaml", load_safety, (
        ("torque_ramp_nm_s: 1000.0", "torque_ramp_nm_s: 9000.0", "safe_state.torque_ramp_nm_s: must not exceed"),
        ("safe_force_n: 0.0", "safe_force_n: -900.0", "safe_state.safe_force_n: must lie within"),
        ("BENCH_SPEED.PsSpeed: [0.0, 600.0]", "BENCH_SPEED.PsSpeed: [600.0, 0.0]", "ranges.BENCH_SPEED.PsSpeed: needs [min, max]"),
        ("hold_max_cycles: 3", "hold_max_cycle: 3", "rx.hold_max_cycle: unknown key"),
        ("ratio_confirm_checks: 2", "ratio_confirm_checks: 5", "plausibility.ratio_confirm_checks: must be <= ratio_confirm_window (4)"),
    ))


def test_e2e_freshness_rules_have_one_home_the_node_config(tmp_path, codec: BusCodec) -> None:  # type: ignore[no-untyped-def]
    """timeout_factor / max_delta_counter / bad_counter_limit live in the node config's rx section
    (both nodes use them); the same rules as before, and a safety file that still sets one is refused
    with a pointer to where it belongs (it would otherwise be silently overridden)."""
    from brdct_hil.bus.interfaces import load_node_config
    from brdct_hil.params import CONFIG_DIR

    _each_edit_refused(tmp_path, "softhil.yaml", load_node_config, (
        ("timeout_factor: 10.0", "timeout_factor: 0.5", "rx.timeout_factor: must lie within [1, 10]"),
        ("timeout_factor: 10.0", "timeout_factor: 11.0", "rx.timeout_factor: must lie within [1, 10]"),
        ("max_delta_counter: 2", "max_delta_counter: 15", "rx.max_delta_counter: must be within 1..14"),
    ))
    safety = (CONFIG_DIR / "safety.yaml").read_text()
    path = tmp_path / "safety.yaml"
    path.write_text(safety.replace("  hold_max_cycles: 3", "  timeout_factor: 3.0\n  hold_max_cycles: 3", 1))
    with pytest.raises(ConfigError, match=r"rx\.timeout_factor: set in the node config's rx section") as exc2:
        load_safety(path)
    assert str(path) in str(exc2.value)
    # the node's values reach the controller's RX checks
    from brdct_hil.bus.interfaces import RxOptions

    params = load_safety()
    rx = RxChecks(codec, params, load_controller().powertrain, dt_s=MS, e2e=RxOptions(timeout_factor=7.0))
    assert rx.detect_bound_s("BENCH_SPEED") == pytest.approx(7.0 * 1e-3 + (params.rx.hold_max_cycles + 2) * MS)


def test_stuck_speed_near_standstill_is_exempt(params: SafetyParams) -> None:
    """A wheel near standstill (0.002 rad/s: one encoder edge per ~0.16 s) legitimately reads a constant:
    a 60 s realtime run braking to a stop tripped "WheelSpeed stuck at 0.002". |w| below exempt_within
    is exempt; a frozen reading above it still trips, negative speeds included."""
    rule = params.stuck.signals["BENCH_SPEED.WheelSpeed"]
    assert rule.exempt_within > 0.05  # above the speeds seen repeating (wheel 0.002, clutch 2 0.05 rad/s)
    n = rule.frames
    slow = StuckDetector("BENCH_SPEED.WheelSpeed", rule)
    assert not any(slow.feed(0.002, None) for _ in range(10 * n))
    assert not any(slow.feed(-0.002, None) for _ in range(10 * n))
    fast = StuckDetector("BENCH_SPEED.WheelSpeed", rule)
    assert any(fast.feed(-1.5, None) for _ in range(n))
