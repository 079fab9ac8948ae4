"""The bench sensor chain as one kernel (sim_ecu/sensor_kernel.py) and the estimator's compiled
product (brdct_hil/control/kernel.py): the compiled and reference paths give the values of the
chain and the filter as they were before the kernels, bit for bit (tolerance 0: the same IEEE
operations in the same order; numba fuses no multiply-add without fastmath)."""

from __future__ import annotations

import dataclasses
import math
import random
import sys
from pathlib import Path

import numpy as np
import pytest

from brdct_hil.control import kernel as control_kernel
from brdct_hil.model.sensors import SensorSet
from sim_ecu import sensor_kernel as SK
from sim_ecu.plant_params import load_plant
from sim_ecu.sensors import _NOISE_SCALE, BenchSensors, QuantisedSensor, with_sensor_set

ROOT = Path(__file__).resolve().parents[1]
needs_numba = pytest.mark.skipif(SK.compiled() is None, reason="numba not installed (extra [fast])")


def _frozen_sensors():  # type: ignore[no-untyped-def]
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import frozen_sensors
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return frozen_sensors


def _hostile_inputs(n: int = 4000, seed: int = 7) -> list[SensorSet]:
    """Speeds that wander, stop, reverse and jump; analog values across many converter steps."""
    rng = random.Random(seed)
    w = [30.0, 20.0, 15.0, 2.0]
    out = []
    for k in range(n):
        w = [v + rng.gauss(0.0, 0.3) for v in w]
        if 1500 < k < 1600:
            w[3] = 0.0  # a stopped wheel: the M/T estimate decays to the one-count bound
        if 2500 < k < 2550:
            w[1] = -abs(w[1])  # a reversing shaft
        if k == 3000:
            w[0] += 40.0  # a speed step
        out.append(SensorSet(k * 1e-3, *w, 0.01 + 1e-4 * rng.random(), 100 * rng.random(), 0.02 + 1e-3 * rng.random(),
                             200 + rng.gauss(0, 30), 17 + rng.gauss(0, 1), 150 + rng.gauss(0, 5)))  # fmt: skip
    return out


def _variant_plants():  # type: ignore[no-untyped-def]
    base = load_plant()
    r = base.sensors.realistic
    latent = dataclasses.replace(
        r,
        ps_speed=dataclasses.replace(r.ps_speed, latency_samples=2, method="count_difference"),
        wheel_speed=dataclasses.replace(r.wheel_speed, edge_error_counts=0.7, latency_samples=1),
        actuator_angle=dataclasses.replace(r.actuator_angle, latency_samples=3, noise=0.0),
        drive_torque=dataclasses.replace(r.drive_torque, resolution=0.0),
    )
    return {
        "realistic": with_sensor_set(base, "realistic"),
        "realistic_x3": with_sensor_set(base, "realistic_x3"),
        "variant": dataclasses.replace(base, sensors=dataclasses.replace(base.sensors, realistic=latent, seed=99)),
    }


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=needs_numba)], ids=["reference", "compiled"])
@pytest.mark.parametrize("case", ["realistic", "realistic_x3", "variant"])
def test_sensor_chain_reproduces_the_frozen_chain_bit_for_bit(case: str, compiled: bool) -> None:
    cfg = _variant_plants()[case]
    scale = _NOISE_SCALE.get(cfg.sensors.set, 1.0)
    old = _frozen_sensors().BenchSensors(cfg, scale)
    new = BenchSensors(cfg, scale, compiled=compiled)
    assert new.compiled is compiled
    xs = _hostile_inputs()
    pairs = [(old(x), new(x)) for x in xs]
    diff = [k for k, (a, b) in enumerate(pairs) if a != b]
    assert not diff, f"first difference at cycle {diff[0]}: {pairs[diff[0]][0]} vs {pairs[diff[0]][1]}"
    # not a constant: the chain publishes noisy, quantised, moving values past the 1024-cycle noise block
    assert len({b.force2_n for _, b in pairs}) > 50 and len({b.w_c2_rad_s for _, b in pairs}) > 1000


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=needs_numba)], ids=["reference", "compiled"])
def test_a_non_finite_truth_reads_nan_on_an_encoder_and_the_chain_recovers(compiled: bool) -> None:
    cfg = load_plant()
    chain = BenchSensors(cfg, compiled=compiled)
    xs = _hostile_inputs(60)
    for x in xs[:20]:
        chain(x)
    bad = dataclasses.replace(xs[20], w_c1_rad_s=math.nan, force2_n=math.inf, t_s=xs[20].t_s)
    y = chain(bad)
    assert math.isnan(y.w_c1_rad_s)  # nothing to count: NaN, not a plausible number
    assert math.isfinite(y.w_ps_rad_s)  # the other channels are unaffected
    after = [chain(x) for x in xs[21:40]]
    assert all(math.isfinite(v.w_c1_rad_s) for v in after[1:])  # the encoder kept its state
    assert any(math.isinf(v.force2_n) for v in after[:2])  # the load cell's latency carries the inf through
    assert all(math.isfinite(v.force2_n) for v in after[2:])


@needs_numba
def test_compiled_and_reference_chains_agree_on_non_finite_input() -> None:
    cfg = load_plant()
    a, b = BenchSensors(cfg, compiled=False), BenchSensors(cfg, compiled=True)
    xs = _hostile_inputs(200)
    xs[50] = dataclasses.replace(xs[50], w_v_rad_s=math.nan, t_d_nm=math.nan, theta2_rad=-math.inf)
    for x in xs:
        ya, yb = a(x), b(x)
        assert all(u == v or (math.isnan(u) and math.isnan(v)) for u, v in zip(dataclasses.astuple(ya), dataclasses.astuple(yb)))


def test_round_half_even_is_pythons_round() -> None:
    rng = random.Random(3)
    values = [k + 0.5 for k in range(-6, 7)] + [rng.uniform(-1e6, 1e6) for _ in range(2000)]
    values += [0.49999999999999994, -0.49999999999999994, 2.5000000000000004, 1e15 + 0.5, -0.0]
    for v in values:
        assert SK.round_half_even(v) == float(round(v)), v


@needs_numba
@pytest.mark.parametrize("sigma", [0.03, 1e-5, 2.0])
def test_compiled_noise_is_the_random_gauss_sequence(sigma: float) -> None:
    p = dataclasses.replace(load_plant().sensors.realistic.actuator_force, noise=sigma)
    draw = QuantisedSensor(p, random.Random(11)).compiled_draw(SK.compiled()["gauss_block"])
    ref = random.Random(11)
    got = np.concatenate([draw(1024) for _ in range(20)]).tolist()
    assert got == [ref.gauss(0.0, sigma) for _ in range(len(got))]


def test_compiled_noise_refuses_a_generator_mid_pair() -> None:
    rng = random.Random(1)
    rng.gauss(0.0, 1.0)  # one value taken: the sine half of the pair is pending
    s = QuantisedSensor(load_plant().sensors.realistic.actuator_force, rng)
    with pytest.raises(ValueError, match="pending"):
        s.compiled_draw(lambda raw, sigma, out: None)


def test_compiled_chain_without_numba_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BRDCT_HIL_JIT", "0")
    monkeypatch.setattr(SK, "_compiled", None)
    with pytest.raises(RuntimeError, match="numba"):
        BenchSensors(load_plant(), compiled=True)
    assert not BenchSensors(load_plant(), compiled=None).compiled


def test_matvec_reference_is_the_row_sum_of_the_filter() -> None:
    from operator import mul

    rng = random.Random(5)
    for _ in range(200):
        m = [[rng.uniform(-2, 2) * 10 ** rng.randint(-8, 8) for _ in range(16)] for _ in range(9)]
        v = [rng.uniform(-1e3, 1e3) for _ in range(16)]
        out = [0.0] * 9
        control_kernel.matvec(m, v, out)
        assert out == [control_kernel.plain_sum(map(mul, row, v)) for row in m]


def test_plain_sum_adds_left_to_right_on_every_python() -> None:
    """From CPython 3.12 ``sum`` of floats compensates; the filter's reference product must not
    (its compiled twin adds plainly): 1e16 + 1 rounds away before - 1e16."""
    assert control_kernel.plain_sum([1e16, 1.0, -1e16]) == 0.0
    assert control_kernel.plain_sum([]) == 0 and math.copysign(1.0, control_kernel.plain_sum([-0.0])) == 1.0  # as sum: 0 + -0.0


@needs_numba
@pytest.mark.parametrize(
    "case",
    ["speed_1e18", "force_1e20", "time_1e13"],
)
def test_extreme_magnitudes_agree_and_never_hang(case: str) -> None:
    """Every floor is taken in floats: the compiled path once converted to int64 and wrapped (a count past
    2^63 stepped 2^63 times -- a hang SIGINT could not stop; a converter value of 1e20 read -9e18)."""
    import time as _time

    cfg = load_plant()
    ref, fast = BenchSensors(cfg, compiled=False), BenchSensors(cfg, compiled=True)
    xs = _hostile_inputs(50)
    if case == "speed_1e18":
        xs = [dataclasses.replace(x, w_ps_rad_s=1e18) for x in xs]
    elif case == "force_1e20":
        xs = [dataclasses.replace(x, force2_n=1e20) for x in xs]
    else:
        xs = [dataclasses.replace(x, t_s=1e13 + x.t_s) for x in xs]
    t0 = _time.monotonic()
    for x in xs:
        a, b = ref(x), fast(x)
        assert all(u == v or (math.isnan(u) and math.isnan(v)) for u, v in zip(dataclasses.astuple(a), dataclasses.astuple(b))), (a, b)
    assert _time.monotonic() - t0 < 5.0
    if case == "speed_1e18":
        assert math.isnan(b.w_ps_rad_s) and math.isfinite(b.w_c2_rad_s)  # past 2^52 counts: nothing to publish
    if case == "force_1e20":
        assert b.force2_n == pytest.approx(1e20, rel=1e-9)


@needs_numba
def test_a_corrupted_kernel_cache_is_a_slower_run_not_a_failed_one(tmp_path: Path) -> None:
    """numba compiles (or loads its cache) at the first call, in each constructor's warm-up: a truncated
    cache file there (it raised UnpicklingError out of BenchSensors) now logs a warning and the object runs
    its reference path with the same values."""
    import os
    import subprocess

    script = (
        "import logging; logging.basicConfig(level=logging.WARNING)\n"
        "from sim_ecu.plant_params import load_plant\nfrom sim_ecu.sensors import BenchSensors\n"
        "from brdct_hil.params import load_controller\nfrom brdct_hil.control.controller import ShiftController\n"
        "b = BenchSensors(load_plant()); c = ShiftController(load_controller())\n"
        "print('compiled', b.compiled, c.observer._matvec is not None, c.compiled)\n"
    )
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT), "BRDCT_HIL_JIT": "1"}

    def run() -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300)

    first = run()
    assert first.returncode == 0 and "compiled True True True" in first.stdout, first.stderr[-2000:]
    cached = list((tmp_path / "cache").rglob("*.nbc"))
    assert cached, "numba wrote no cache"
    for f in cached:
        f.write_bytes(f.read_bytes()[:7])  # truncated
    second = run()
    assert second.returncode == 0, second.stderr[-2000:]
    assert "compiled False False False" in second.stdout and "using the reference path" in second.stderr, second.stderr[-2000:]
