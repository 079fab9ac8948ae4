"""Scenario files (issue 11.5): validated like every config, applied over the defaults, the
same for ``simulate`` and ``softhil``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from brdct_hil import cli
from brdct_hil.errors import ConfigError
from brdct_hil.scenario import SENSOR_SETS, Scenario, apply_scenario, load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "sc.yaml"
    p.write_text(text)
    return p


def test_an_empty_scenario_leaves_both_configs_as_they_are(ctrl_cfg, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    c, p = apply_scenario(Scenario(name="x"), ctrl_cfg, plant_cfg)
    assert c == ctrl_cfg and p == plant_cfg
    c, p = apply_scenario(load_scenario(SCENARIOS / "default.yaml"), ctrl_cfg, plant_cfg)
    assert c == ctrl_cfg and p == plant_cfg


def test_each_knob_changes_its_fields_only(tmp_path: Path, ctrl_cfg, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    sc = load_scenario(write(tmp_path, """
name: knobs
operating_point: {t_ps_nm: 25.0, trigger_clutch1_rpm: 400.0, initial_clutch1_rpm: 350.0, duration_s: 3.0}
load: {rolling_nm: 40.0, brake_profile: [[0.0, 10.0], [5.0, 20.0]]}
mismatch: {inertia_scale: 1.15, mu_slip_gain_scale: 1.2}
"""))
    c, p = apply_scenario(sc, ctrl_cfg, plant_cfg)
    assert (c.shift.t_ps_nm, c.shift.trigger_clutch1_rpm) == (25.0, 400.0)
    assert c.powertrain == ctrl_cfg.powertrain and c.observer == ctrl_cfg.observer  # the nominal model is the controller's
    assert (p.initial_clutch1_rpm, p.duration_s) == (350.0, 3.0)
    assert p.road.rolling_nm == 40.0 and p.road.brake_profile == [[0.0, 10.0], [5.0, 20.0]]
    assert p.road.aero_nm_s2_rad2 == plant_cfg.road.aero_nm_s2_rad2
    for key in ("j_ps_kg_m2", "j_eq2_kg_m2", "j_v_kg_m2"):
        assert getattr(p.powertrain, key) == pytest.approx(1.15 * getattr(plant_cfg.powertrain, key))
    assert p.powertrain.k_d_nm_rad == plant_cfg.powertrain.k_d_nm_rad
    assert p.friction.mu_slip_gain == pytest.approx(1.2 * plant_cfg.friction.mu_slip_gain)
    assert p.friction.mu_base == plant_cfg.friction.mu_base and p.sensors == plant_cfg.sensors


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name: x\noperating_pont: {t_ps_nm: 3}\n", "sc.yaml: operating_pont: unknown key (did you mean operating_point?)"),
        ("name: x\nload: {brake: 3}\n", "sc.yaml: load.brake: unknown key"),
        ("name: x\nmismatch: {inertia_scale: -1}\n", "sc.yaml: mismatch.inertia_scale: must be > 0, got -1.0"),
        ("name: x\nsensor_set: realistic_x9\n", "sc.yaml: sensor_set: unknown sensor set 'realistic_x9' (known: "),
        ("name: x\nbounds: {max: {rms_slip: 1.0}}\n", "sc.yaml: bounds.max.rms_slip: not a bounded metric"),
        ("name: x\nbounds: {drop: [diverged, skill_tv]}\n", "sc.yaml: bounds.drop: cannot drop diverged: a diverged shift or one that never locked up always fails --check"),
        ("description: no name\n", "sc.yaml: name: missing key"),
        ("name: x\nload: {brake_profile: [[0.0, 60.0], [0.0, 80.0]]}\n",
         "sc.yaml (scenario 'x' applied to the plant truth): road.brake_profile: times must increase"),
        # a review's hostile cases: values that ran (or failed on a derived key) are refused naming the user's key
        ("name: x\noperating_point: {t_ps_nm: 9999.0}\n",
         "shift.t_ps_nm: 9999 N m is outside the law's own limits [-50, 100] N m (limits.t_ps_*_nm) [the scenario sets "
         "operating_point.t_ps_nm=9999.0]"),
        ("name: x\nmismatch: {inertia_scale: 1.0e+300}\n", "sc.yaml: mismatch.inertia_scale: must lie within [0.1, 10]"),
        ("name: x\nmismatch: {mu_slip_gain_scale: 12.0}\n", "sc.yaml: mismatch.mu_slip_gain_scale: must lie within [0, 5]"),
        ("name: x\nmismatch: {mu_slip_gain_scale: 5.0}\n", "self-locking ramp: R_b tan(alpha) = 0.06 m must exceed mu R_c"
         " = 0.726 * 0.11 m = 0.07986 m [the scenario sets mismatch.mu_slip_gain_scale=5.0]"),
        ('name: "x\\ny\\x1b[31mRED"\n', "sc.yaml: name: must be printable text of at most 120 characters"),
        ("name: " + "n" * 121 + "\n", "sc.yaml: name: must be printable text of at most 120 characters"),
    ],
)
def test_a_bad_scenario_is_one_line_naming_file_and_key(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str) -> None:
    path = write(tmp_path, text)
    code = cli.main(["simulate", "--scenario", str(path), "--no-plot", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_every_file_of_the_matrix_is_valid_or_names_a_sensor_set_not_registered_yet() -> None:
    files = sorted(SCENARIOS.glob("*.yaml"))
    assert len(files) >= 14
    names = set()
    for f in files:
        try:
            sc = load_scenario(f)
        except ConfigError as exc:
            assert "sensor_set: unknown sensor set" in str(exc), exc
            continue
        assert sc.name == f.stem and sc.description
        names.add(sc.name)
        assert sc.sensor_set is None or sc.sensor_set in SENSOR_SETS
    assert {"default", "tps_12", "tps_25", "tps_8_at_295rpm", "shift_250rpm", "shift_400rpm", "load_constant", "load_step",
            "inertia_minus_10", "inertia_plus_15", "mu_steeper_20"} <= names  # fmt: skip


@pytest.mark.slow
def test_softhil_applies_the_scenario_to_both_nodes_and_checks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """T_ps 25 N m reaches the shift point sooner: the bench (preload, plant) and the controller
    (trigger, T_ps) both use the scenario; --compare-offline runs the same scenario offline."""
    metrics_cfg = tmp_path / "metrics.yaml"
    src = (SCENARIOS.parent / "metrics.yaml").read_text()
    metrics_cfg.write_text(src.replace("rms_slip_error_rad_s: 0.15", "rms_slip_error_rad_s: 0.0"))  # cannot be met
    out = tmp_path / "sh"
    code = cli.main(["softhil", "--scenario", str(SCENARIOS / "tps_25.yaml"), "--no-plot", "--out", str(out), "--check",
                     "--metrics-config", str(metrics_cfg), "--compare-offline"])  # fmt: skip
    text = capsys.readouterr().out
    assert code == 1 and "check MISS rms_slip_error_rad_s" in text
    m = json.loads((out / "metrics.json").read_text())
    off = json.loads((out / "offline_metrics.json").read_text())
    assert m["scenario"] == off["scenario"] == "tps_25" and m["sensor_set"] == "realistic"  # the plant config's set
    assert m["shift_started"] and m["locked_up"] and not m["diverged"]
    # default: 1.81 s; both nodes run the scenario. Bus vs offline differ by up to ~40 ms with the realistic
    # sensors (the 10 ms clutch-1 speed frame, carried forward with the noisy clutch-2 speed, moves the shift start)
    assert m["lockup_time_s"] < 1.7 and off["lockup_time_s"] < 1.7
    assert m["lockup_time_s"] == pytest.approx(off["lockup_time_s"], abs=0.05)
    assert (out / "scenario_controller.yaml").is_file() and (out / "scenario_plant.yaml").is_file()
    with open(out / "trace.csv", encoding="utf-8") as f:
        head = next(f).strip().split(",")
        first = dict(zip(head, next(f).strip().split(",")))
    assert float(first["t_ps_nm"]) == pytest.approx(25.0, abs=0.1)  # the bench was preloaded to the scenario's T_ps


def test_softhil_cannot_shift_is_one_line_and_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A 0.4 s run ends before clutch 1 reaches the shift point, with no fault: exit 1 with the
    reason (tests/test_inject.py: the same short run with a fault that trips the safety layer is
    that defined reaction and exits 0)."""
    sc = write(tmp_path, "name: too_short\noperating_point: {duration_s: 0.4}\n")
    code = cli.main(["softhil", "--scenario", str(sc), "--no-plot", "--out", str(tmp_path / "o")])
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "error" in ln]
    assert code == 1
    assert len(err) == 1 and err[0].startswith("brdct-hil softhil: error: scenario 'too_short' cannot shift: clutch-1 speed peaked at ")
    assert err[0].endswith(" rpm < 300 rpm shift point")


def test_sensor_set_label_from_the_scenario_else_the_plant_config_else_default(plant_cfg) -> None:  # type: ignore[no-untyped-def]
    from types import SimpleNamespace

    from brdct_hil.scenario import sensor_set_name

    assert sensor_set_name(plant_cfg) == plant_cfg.sensors.set == "realistic"
    assert sensor_set_name(SimpleNamespace(sensor_set="realistic")) == "realistic"
    assert sensor_set_name(SimpleNamespace(sensors=SimpleNamespace(name="ideal"))) == "ideal"
    assert sensor_set_name(SimpleNamespace(sensor_set="realistic"), Scenario(name="x", sensor_set="default")) == "default"
    assert sensor_set_name(SimpleNamespace(sensor_set="realistic"), Scenario(name="x")) == "realistic"


def test_a_step_that_does_not_divide_the_sample_time_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A review: --step 0.0004, 0.0005 and 0.0006 gave byte-identical traces (all ran at 0.5 ms)."""
    code = cli.main(["simulate", "--step", "0.0004", "--no-plot", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--step: 0.0004 s does not divide the 0.001 s period (nearest: 0.0005 s" in err[0], err
    from sim_ecu.plant_params import substeps

    assert substeps(1e-3, 1e-4) == 10 and substeps(1e-3, 2.5e-4) == 4 and substeps(1e-3, 1e-3) == 1
