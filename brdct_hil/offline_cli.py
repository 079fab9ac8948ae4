"""Front: ``brdct-hil simulate`` (offline closed loop) and ``brdct-hil design`` (feedback design report)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from brdct_hil.outdir import out_dir_arg, prepare_out_dir
from brdct_hil.params import LAWS, ControllerConfig, load_controller, with_overrides

if TYPE_CHECKING:
    from brdct_hil.metrics import CheckBounds, MetricsParams
    from sim_ecu.plant_params import PlantConfig


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "simulate",
        help="offline closed-loop up-shift (no bus): controller against the plant truth",
        description="Run the default 1->2 up-shift (or a --scenario) offline and write metrics.json, trace.csv and a plot. "
        "Exit 1 when the scenario cannot shift or, with --check, when a bound is missed.",
    )
    p.add_argument("--law", choices=LAWS, default=None, help="composite law (default: from the controller config)")
    p.add_argument("--out", type=out_dir_arg, default=Path("out/simulate"), help="output folder (default out/simulate)")
    p.add_argument("--controller-config", type=Path, default=None, help="controller YAML (default config/controller.yaml)")
    p.add_argument("--plant-config", type=Path, default=None, help="plant truth YAML (default config/plant.yaml)")
    p.add_argument("--step", type=float, default=None, help="plant integration step [s] (default from the plant config)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    add_scenario_arguments(p)
    p.set_defaults(func=_simulate)

    d = sub.add_parser(
        "design",
        help="print the loop-shaping design (gamma, epsilon, poles) and write a Fig. 12-style plot",
        description="Synthesise the Glover-McFarlane feedback law and report its figures.",
    )
    d.add_argument("--controller-config", type=Path, default=None, help="controller YAML")
    d.add_argument("--out", type=out_dir_arg, default=Path("out/design"), help="output folder for design.json and sensitivity.png")
    d.add_argument("--json", action="store_true", help="print JSON instead of a table")
    d.set_defaults(func=_design)


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """``--scenario``, ``--check``, ``--metrics-config`` (shared by ``simulate`` and ``softhil``)."""
    p.add_argument("--scenario", type=Path, default=None, metavar="FILE",
                   help="scenario YAML applied over the configs (operating point, load, plant mismatch, sensor set), "
                   "e.g. config/scenarios/tps_25.yaml")
    p.add_argument("--check", action="store_true",
                   help="print the bounds of the metrics config (and the scenario's changes) and exit 1 when one is missed")
    p.add_argument("--metrics-config", type=Path, default=None, metavar="FILE",
                   help="how a shift is measured and the --check bounds (default config/metrics.yaml)")


def scenario_setup(args: argparse.Namespace, cfg: ControllerConfig, plant: PlantConfig) -> tuple[ControllerConfig, PlantConfig, dict[str, str], MetricsParams, CheckBounds | None]:
    """Apply ``--scenario``; return the configs, the metrics labels, the metrics params and the bounds."""
    from brdct_hil.metrics import load_metrics_config
    from brdct_hil.scenario import apply_scenario, load_scenario, sensor_set_name

    params = load_metrics_config(args.metrics_config)
    sc = None
    if args.scenario is not None:
        sc = load_scenario(args.scenario)
        cfg, plant = apply_scenario(sc, cfg, plant, str(args.scenario))
    labels = {"scenario": sc.name if sc else "default", "sensor_set": sensor_set_name(plant, sc)}
    bounds = params.bounds.merged(sc.bounds if sc else None) if args.check else None
    return cfg, plant, labels, params, bounds


def _simulate(args: argparse.Namespace) -> int:
    from brdct_hil.metrics import compute_metrics, print_metrics_table, run_verdict, write_trace_csv
    from brdct_hil.simulate import run_offline
    from sim_ecu.plant_params import load_plant, substeps

    plant = with_overrides(load_plant(args.plant_config), {"integration_step_s": args.step}, f"--step {args.step!r}")
    cfg, plant, labels, params, bounds = scenario_setup(args, load_controller(args.controller_config), plant)
    if args.step is not None:
        substeps(cfg.sample_time_s, args.step, "--step")  # (run_offline would name the config key)
    law = args.law or cfg.law
    out = prepare_out_dir(args.out)
    tty = sys.stderr.isatty()

    def progress(k: int, n: int) -> None:
        if tty:
            print(f"\rsimulate: {100 * k / n:5.1f} %", end="", file=sys.stderr, flush=True)

    trace = run_offline(cfg, plant, law=law, progress=progress)
    if tty:
        print("\r", end="", file=sys.stderr)
    metrics = compute_metrics(trace.data, cfg, law, params=params, sensor_tare=trace.tare, **labels)
    if trace.core_fault is not None:  # the core aborted the shift: the one reason that matters (a review: it was nowhere)
        metrics["core_fault"] = trace.core_fault
        if not metrics["shift_started"]:
            metrics["no_shift_reason"] = f"the controller core faulted ({trace.core_fault}); {metrics['no_shift_reason']}"
        print(f"brdct-hil simulate: warning: controller core fault: {trace.core_fault}", file=sys.stderr)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    write_trace_csv(trace.data, out / "trace.csv")
    if not args.no_plot:
        from brdct_hil.plots import plot_shift

        plot_shift(trace.data, out / "shift.png", f"offline up-shift ({labels['scenario']}), law = {law}")
    print_metrics_table(metrics)
    print(f"wrote {out / 'metrics.json'}, {out / 'trace.csv'}" + ("" if args.no_plot else f", {out / 'shift.png'}"))
    return run_verdict(metrics, bounds, "simulate")


def design_report(cfg_path: Path | None = None) -> dict[str, object]:
    """Figures of the feedback design (used by ``brdct-hil design``)."""
    from brdct_hil.control.design import design_feedback, max_disturbance_sensitivity_db

    cfg = load_controller(cfg_path)
    fb = design_feedback(cfg)
    poles_c = fb.design.closed_loop().poles()
    return {
        "gamma_min": fb.gamma_min,
        "gamma": fb.gamma,
        "epsilon": fb.epsilon,
        "epsilon_max": 1.0 / fb.gamma_min,
        "controller_states": int(fb.controller_d.n_states),
        "closed_loop_poles_continuous": [[float(p.real), float(p.imag)] for p in sorted(poles_c, key=lambda z: z.real)],
        "discrete_closed_loop_stable": fb.stable_d,
        "discrete_spectral_radius": float(np.max(np.abs(fb.closed_loop_poles_d))),
        "sample_time_s": cfg.sample_time_s,
        "max_sensitivity_db": {law: max_disturbance_sensitivity_db(cfg, law) for law in LAWS},
        "estimator": estimator_report(cfg),
    }


def estimator_report(cfg) -> dict[str, object]:  # type: ignore[no-untyped-def]
    """The disturbance estimator's error poles in the inertia phase (continuous magnitudes, rad/s)."""
    from brdct_hil.model.powertrain import LinearPowertrain

    model = LinearPowertrain.from_params(cfg.powertrain)
    if cfg.observer.kind == "kalman":
        from brdct_hil.control.estimator import design

        z = design(model, cfg.observer.kalman, cfg.sample_time_s).error_poles
        z = z[np.abs(z) > 1e-12]  # the T_d delay states sit at z = 0
        poles = sorted(float(abs(np.log(complex(p)) / cfg.sample_time_s)) for p in z)
    else:
        poles = [float(w) for w in cfg.observer.poles_rad_s]  # eq. 55: all q+1 poles of a channel at -w
    return {"kind": cfg.observer.kind, "error_pole_magnitudes_rad_s": poles}


def _design(args: argparse.Namespace) -> int:
    from brdct_hil.control.design import disturbance_sensitivity

    out = prepare_out_dir(args.out)
    rep = design_report(args.controller_config)
    (out / "design.json").write_text(json.dumps(rep, indent=2) + "\n")
    cfg = load_controller(args.controller_config)
    w = np.logspace(-1, 3, 400)
    from brdct_hil.plots import plot_sensitivity

    plot_sensitivity(w, {law: disturbance_sensitivity(cfg, law, w) for law in ("proposed", "none")}, out / "sensitivity.png")
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0
    print(f"gamma_min = {rep['gamma_min']:.4f}   gamma = {rep['gamma']:.4f}   epsilon = {rep['epsilon']:.4f}")
    print(f"controller states: {rep['controller_states']}, discrete loop stable: {rep['discrete_closed_loop_stable']}"
          f" (spectral radius {rep['discrete_spectral_radius']:.5f} at {rep['sample_time_s'] * 1e3:g} ms)")
    print("continuous closed-loop poles:")
    for re, im in rep["closed_loop_poles_continuous"]:  # type: ignore[union-attr]
        print(f"  {re:10.3f} {im:+10.3f}j")
    for law, db in rep["max_sensitivity_db"].items():  # type: ignore[union-attr]
        print(f"max |e/D| ({law}): {db:+.2f} dB")
    est = rep["estimator"]
    print(f"estimator {est['kind']}: error poles |s| = "  # type: ignore[index]
          + ", ".join(f"{p:.1f}" for p in est["error_pole_magnitudes_rad_s"]) + " rad/s")  # type: ignore[index]
    print(f"wrote {out / 'design.json'}, {out / 'sensitivity.png'}")
    return 0
