"""What the sensors' zero-point errors do to the estimates and to the shift, printed as JSON.

    python benchmarks/sensor_offsets.py [--scenario FILE] [--law L] [--seeds 1 2 ...] [--tare config|on|off]

The ``realistic`` set gives the load cell a zero-point error of +2 N and the ramp-angle encoder one
of +1e-4 rad (config/plant.yaml, each from its datasheet class: temperature drift of the load cell's
zero over 10 K, the homing reference error of the encoder). Either may have either sign on a real
bench. This runs the offline shift (default case unless ``--scenario``) with each of the two at
-1, 0 and +1 times its configured value (3 x 3 runs per seed) and reports per run the estimation
figures (``rms_d_error_n`` and its split ``d_error_mean_n`` / ``d_error_std_n``, the % of the peak)
and the tracking ones (slip, T_d RMS).

What it shows: ``d_hat`` is the clutch-2 torque error of eq. 15 evaluated at the *measured* angle and
force, so a load-cell zero error moves it one for one (``T_c2 = f2 - f1 (F_a + d)`` only sees
``F_a + d``) and an angle zero error by ``d(f2/f1 - F_a)/d theta`` of the nominal model; the law
compensates what ``d_hat`` holds, so slip and T_d hardly move. The physical ``d`` is therefore known
only to the sensors' calibration. ``summary`` gives the slopes fitted over the runs (``d_mean``
per N of load-cell error, per mrad of angle error), the RMS d error's range over the signs, and the
std's range (the estimator's own error, which the offsets do not change).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

KEYS = ("rms_d_error_n", "d_error_mean_n", "d_error_std_n", "d_error_pct_of_peak", "d_error_std_pct_of_peak",
        "rms_slip_error_rad_s", "rms_drive_torque_error_nm", "rms_tv_error_nm", "locked_up", "diverged")  # fmt: skip


def with_offsets(plant: Any, force_bias_n: float, angle_bias_rad: float, seed: int) -> Any:
    """``plant`` with the realistic load cell's and angle encoder's zero-point errors and the noise seed set."""
    s = plant.sensors
    r = dataclasses.replace(
        s.realistic,
        actuator_force=dataclasses.replace(s.realistic.actuator_force, bias=force_bias_n),
        actuator_angle=dataclasses.replace(s.realistic.actuator_angle, bias=angle_bias_rad),
    )
    return dataclasses.replace(plant, sensors=dataclasses.replace(s, realistic=r, seed=seed))


def with_tare(ctrl: Any, tare: str) -> Any:
    """``ctrl`` with the first-gear tare (design decision 17) as configured, forced on or forced off."""
    from brdct_hil.params import TareParams

    if tare == "config":
        return ctrl
    return dataclasses.replace(ctrl, tare=dataclasses.replace(ctrl.tare or TareParams(), enabled=tare == "on"))


def run(scenario: str | None, law: str, seeds: list[int], tare: str = "config") -> dict[str, Any]:
    from brdct_hil.metrics import compute_metrics
    from brdct_hil.params import load_controller
    from brdct_hil.scenario import apply_scenario, load_scenario, sensor_set_name
    from brdct_hil.simulate import run_offline
    from sim_ecu.plant_params import load_plant

    ctrl, plant = load_controller(), load_plant()
    name = "default"
    if scenario:
        sc = load_scenario(scenario)
        ctrl, plant = apply_scenario(sc, ctrl, plant, scenario)
        name = sc.name
    ctrl = with_tare(ctrl, tare)
    if sensor_set_name(plant) != "realistic":
        raise SystemExit(f"sensor_offsets: the scenario uses the {sensor_set_name(plant)!r} sensor set; the offsets are the realistic set's")
    f0 = plant.sensors.realistic.actuator_force.bias
    a0 = plant.sensors.realistic.actuator_angle.bias
    runs = []
    total = 9 * len(seeds)
    for seed in seeds:
        for kf in (-1.0, 0.0, 1.0):
            for ka in (-1.0, 0.0, 1.0):
                p = with_offsets(plant, kf * f0, ka * a0, seed)
                tr = run_offline(ctrl, p, law=law)
                m = compute_metrics(tr.data, ctrl, law, max_sensitivity_db=None, scenario=name, sensor_set="realistic")
                runs.append({"seed": seed, "force_bias_n": kf * f0, "angle_bias_rad": ka * a0, **{k: m[k] for k in KEYS}})
                print(f"sensor_offsets: {len(runs)}/{total} runs", file=sys.stderr, flush=True)
    return {"scenario": name, "law": law, "seeds": seeds, "tare": bool(ctrl.tare and ctrl.tare.enabled), "configured": {"force_bias_n": f0, "angle_bias_rad": a0},
            "runs": runs, "summary": summary(runs)}  # fmt: skip


def summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Least-squares slopes of ``d_error_mean_n`` over the two offsets (per seed intercept), ranges."""
    ok = [r for r in runs if r["d_error_mean_n"] is not None]
    if not ok:
        return {}
    seeds = sorted({r["seed"] for r in ok})
    a = np.array([[r["force_bias_n"], r["angle_bias_rad"] * 1e3] + [1.0 if r["seed"] == s else 0.0 for s in seeds] for r in ok])
    y = np.array([r["d_error_mean_n"] for r in ok])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    resid = y - a @ coef

    def rng(key: str) -> list[float]:
        v = [float(r[key]) for r in ok if r[key] is not None]
        return [min(v), max(v)]

    return {
        "d_mean_per_force_bias_n_per_n": float(coef[0]),
        "d_mean_per_angle_bias_n_per_mrad": float(coef[1]),
        "fit_residual_rms_n": float(np.sqrt(np.mean(resid**2))),
        "d_error_pct_of_peak_range": rng("d_error_pct_of_peak"),
        "d_error_std_pct_of_peak_range": rng("d_error_std_pct_of_peak"),
        "rms_slip_error_rad_s_range": rng("rms_slip_error_rad_s"),
        "rms_drive_torque_error_nm_range": rng("rms_drive_torque_error_nm"),
        "all_locked_up": all(bool(r["locked_up"]) for r in runs),
        "any_diverged": any(bool(r["diverged"]) for r in runs),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", help="scenario YAML (default: the default case)")
    ap.add_argument("--law", default="proposed", choices=("proposed", "matched", "conventional", "none"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[1], help="sensor noise seeds (default 1)")
    ap.add_argument("--tare", default="config", choices=("config", "on", "off"),
                    help="the first-gear sensor tare: as config/controller.yaml has it (default), forced on or off")
    a = ap.parse_args(argv)
    print(json.dumps(run(a.scenario, a.law, a.seeds, a.tare), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
