"""Per-step time of the control core (estimator update + composite law), printed as JSON.

Runs the default offline up-shift once to record the measurements the controller sees, then
replays the inertia-phase samples through a fresh controller, timing each ``step`` (observer +
eq. 14 + phase logic + law + kinematics inversion) and, separately, the observer update and
the law alone. Target: p99 <= 30 us for observer + law.

    python benchmarks/control_step.py [--repeat N]
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import time

from brdct_hil.control.controller import ShiftController
from brdct_hil.control.shift import Phase
from brdct_hil.params import load_controller
from sim_ecu.plant import BrdctPlant, PlantCommand, SensorModel
from sim_ecu.plant_params import load_plant


def record_measurements(cfg, plant_cfg):  # type: ignore[no-untyped-def]
    ctrl = ShiftController(cfg)
    plant = BrdctPlant(plant_cfg)
    noise = SensorModel(plant_cfg)
    s = cfg.shift
    plant.preload(PlantCommand(s.t_ps_nm, s.clamp_force_n, s.open_force_n))
    ctrl.request_shift()
    n_sub = round(cfg.sample_time_s / plant_cfg.integration_step_s)
    out = []
    for _ in range(int(plant_cfg.duration_s / cfg.sample_time_s)):
        m = noise(plant.sensors())
        cmd = ctrl.step(m)
        out.append((m, cmd.phase))
        plant.set_command(PlantCommand(cmd.t_ps_nm, cmd.force1_n, cmd.force2_n))
        for _ in range(n_sub):
            plant.step()
    return out


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(q * len(v)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="passes over the recorded shift")
    ap.add_argument("--controller-config", default=None, help="controller YAML (e.g. observer.kind: ehdob)")
    args = ap.parse_args()
    cfg, plant_cfg = load_controller(args.controller_config), load_plant()
    samples = record_measurements(cfg, plant_cfg)
    full: list[float] = []
    obs_only: list[float] = []
    ip_full: list[float] = []
    clock = time.perf_counter_ns
    gc.disable()
    for _ in range(args.repeat):
        ctrl = ShiftController(cfg)
        ctrl.request_shift()
        obs = ctrl.observer
        for m, _phase in samples:
            t0 = clock()
            cmd = ctrl.step(m)
            dt_us = (clock() - t0) / 1e3
            full.append(dt_us)
            if cmd.phase == Phase.INERTIA_PHASE:
                ip_full.append(dt_us)
        # observer update alone on the same data
        x = ctrl.observer_state(samples[0][0])
        obs.reset(x, 0.43)
        for m, _ in samples:
            obs.set_inputs(m.t_ps_nm, 20.0, 0.0)
            x = ctrl.observer_state(m)
            t0 = clock()
            obs.update(x, 0.43, 0)
            obs_only.append((clock() - t0) / 1e3)
    ref_full: list[float] = []
    for _ in range(max(1, args.repeat // 2)):  # the reference path (plain Python: no numba installed)
        ctrl_ref = ShiftController(cfg, compiled=False)
        ctrl_ref.request_shift()
        for m, _phase in samples:
            t0 = clock()
            ctrl_ref.step(m)
            ref_full.append((clock() - t0) / 1e3)
    gc.enable()
    res = {
        "benchmark": "control_step",
        "samples": len(full),
        "step_us": {"p50": pct(full, 0.5), "p99": pct(full, 0.99), "mean": statistics.fmean(full)},
        "inertia_phase_step_us": {"p50": pct(ip_full, 0.5), "p99": pct(ip_full, 0.99), "n": len(ip_full)},
        "observer_update_us": {"p50": pct(obs_only, 0.5), "p99": pct(obs_only, 0.99)},
        "reference_step_us": {"p50": pct(ref_full, 0.5), "p99": pct(ref_full, 0.99), "mean": statistics.fmean(ref_full)},
        "compiled": ctrl.compiled,
        "target_p99_us": 30.0,
        "meets_target": pct(ip_full, 0.99) <= 30.0,
        "observer": cfg.observer.kind,
        "note": "step = estimator (observer.kind) + eq. 14 + phase logic + composite law + kinematics inversion; "
        "compiled: the whole sample is one numba call (core_kernel.step_kalman); observer_update_us: the "
        "estimator object's own update (its methods run the kernel's functions interpreted); "
        "reference_step_us: compiled=False",
    }
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
