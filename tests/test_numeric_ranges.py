"""Numeric extremes in configs and CLI overrides: one line naming the key and its range, never a traceback."""

from __future__ import annotations

import dataclasses
import time
import typing
from pathlib import Path

import pytest

from brdct_hil import cli
from brdct_hil.errors import ConfigError
from brdct_hil.params import CONFIG_DIR, ControllerConfig, load_controller
from sim_ecu.plant_params import PlantConfig, load_plant


def _one_line_error(capsys, argv: list[str]) -> str:
    t0 = time.perf_counter()
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert time.perf_counter() - t0 < 30.0
    return err


@pytest.mark.parametrize("step", ["0", "nan", "1e-300", "-1", "inf", "-inf", "0.0011", "1e300"])
def test_issue9_7_simulate_step_goes_through_the_config_rules(tmp_path, capsys, step) -> None:
    err = _one_line_error(capsys, ["simulate", "--no-plot", f"--step={step}", "--out", str(tmp_path)])
    assert f"--step {float(step)!r}: integration_step_s: " in err
    assert any(rule in err for rule in ("must be > 0", "must be finite", "must lie within [1e-06, 0.001]"))


def _edit(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = (CONFIG_DIR / name).read_text(encoding="utf-8")
    assert old in text
    p = tmp_path / name
    p.write_text(text.replace(old, new, 1), encoding="utf-8")
    return p


@pytest.mark.parametrize(("old", "new", "key"), [
    ("sample_time_s: 0.001", "sample_time_s: 1.0e-300", "sample_time_s"),
    ("j_ps_kg_m2: 0.22", "j_ps_kg_m2: 1.0e+308", "powertrain.j_ps_kg_m2"),
    ("j_ps_kg_m2: 0.22", "j_ps_kg_m2: 1.0e-308", "powertrain.j_ps_kg_m2"),
    ("poles_rad_s: [10.0, 50.0]", "poles_rad_s: [1.0e+300, 50.0]", "observer.poles_rad_s"),
    ("w1_gain: [8.0, 8.0]", "w1_gain: [1.0e+300, 8.0]", "loopshaping.w1_gain"),
    ("k_d_nm_rad: 10000.0", "k_d_nm_rad: 1.0e+300", "powertrain.k_d_nm_rad"),
    ("output_scale: [1.0, 0.033333333]", "output_scale: [1.0e-300, 0.033333333]", "loopshaping.output_scale"),
    ("c_d_nm_s_rad: 100.0", "c_d_nm_s_rad: 0.0", "powertrain.c_d_nm_s_rad"),
], ids=["sample_time", "j_ps_big", "j_ps_tiny", "poles", "w1_gain", "k_d", "output_scale", "no_damping"])  # fmt: skip
def test_issue9_7_controller_extremes_are_refused_by_design(tmp_path, capsys, old, new, key) -> None:
    cfg = _edit(tmp_path, "controller.yaml", old, new)
    err = _one_line_error(capsys, ["design", "--controller-config", str(cfg), "--out", str(tmp_path / "o")])
    assert f"{cfg}: {key}: must " in err and ("must lie within [" in err or "must be > 0" in err)
    # the same file through simulate: refused before any step (C b_u singular without damping, eq. 32)
    _one_line_error(capsys, ["simulate", "--no-plot", "--controller-config", str(cfg), "--out", str(tmp_path / "o")])


@pytest.mark.parametrize(("old", "new", "key"), [
    ("integration_step_s: 0.0001", "integration_step_s: 1.0e-300", "integration_step_s"),
    ("duration_s: 2.6", "duration_s: 1.0e+300", "duration_s"),
    ("j_ps_kg_m2: 0.2376", "j_ps_kg_m2: 1.0e-308", "powertrain.j_ps_kg_m2"),
    ("force_lag_s: 0.005", "force_lag_s: 1.0e-300", "actuator.force_lag_s"),
    ("command_delay_s: 0.001      # one sample", "command_delay_s: 1.0e+300   # one sample", "actuator.command_delay_s"),
], ids=["step", "duration", "j_ps", "force_lag", "delay"])  # fmt: skip
def test_issue9_7_plant_extremes_are_refused_before_any_run(tmp_path, capsys, old, new, key) -> None:
    plant = _edit(tmp_path, "plant.yaml", old, new)
    err = _one_line_error(capsys, ["simulate", "--no-plot", "--plant-config", str(plant), "--out", str(tmp_path / "o")])
    assert f"{plant}: {key}: must lie within [" in err


@pytest.mark.parametrize(("old", "new", "key"), [
    ("  duration_s: null ", "  duration_s: 1.0e+300 ", "ecu.duration_s"),
    ("  safe_force_n: 0.0 ", "  safe_force_n: 1.0e+300 ", "ecu.safe_force_n"),
    ("  preload_force1_n: 250.0 ", "  preload_force1_n: -1.0e+300 ", "ecu.preload_force1_n"),
    ("  timeout_factor: 10.0 ", "  timeout_factor: 1.0e+300 ", "rx.timeout_factor"),
    ("  timeout_factor: 10.0 ", "  timeout_factor: 1.0e-300 ", "rx.timeout_factor"),
    ("  end_grace_s: 0.05 ", "  end_grace_s: -1.0 ", "timeouts.end_grace_s"),
    ("  start_s: 10.0 ", "  start_s: 1.0e+300 ", "timeouts.start_s"),
], ids=["ecu_duration", "safe_force", "preload", "rx_timeout_big", "rx_timeout_tiny", "end_grace", "start"])  # fmt: skip
def test_node_config_numbers_are_bounded(tmp_path, old, new, key) -> None:
    from brdct_hil.bus.interfaces import load_node_config

    node = _edit(tmp_path, "softhil.yaml", old, new)
    with pytest.raises(ConfigError, match=rf"{key.replace('.', '[.]')}: must (lie within \[|be >= 0)"):
        load_node_config(node)


def test_design_failure_is_a_config_error_naming_the_keys(ctrl_cfg) -> None:
    from brdct_hil.control.design import design_feedback

    bad = dataclasses.replace(ctrl_cfg, loopshaping=dataclasses.replace(ctrl_cfg.loopshaping, w1_gain=[1e300, 1e300]))
    with pytest.raises(ConfigError, match=r"loop-shaping design fails numerically .*loopshaping\.w1_gain"):
        design_feedback(bad)


def _float_fields(cls: type, prefix: str = "") -> list[tuple[str, dict]]:
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out += _float_fields(tp, f"{prefix}{f.name}.")
        elif tp in (float, list[float]):
            out.append((prefix + f.name, dict(f.metadata)))
    return out


@pytest.mark.parametrize("cls", [ControllerConfig, PlantConfig])
def test_every_physical_number_has_a_documented_range(cls) -> None:
    fields = _float_fields(cls)
    assert len(fields) > 20
    ranged = ("unit",)  # [0, 1] is a range already; ramp_angle_deg has its (0, 90) deg check
    missing = [name for name, meta in fields if meta.get("within") is None and meta.get("rule") not in ranged and name != "ballramp.ramp_angle_deg"]
    assert missing == []
    assert all(meta.get("why") for _, meta in fields if meta.get("within") is not None)


def test_default_configs_lie_inside_their_ranges_and_are_unchanged(ctrl_cfg, plant_cfg) -> None:
    assert load_controller() == ctrl_cfg
    assert (ctrl_cfg.sample_time_s, plant_cfg.integration_step_s, plant_cfg.duration_s) == (0.001, 1e-4, 2.6)


@pytest.mark.parametrize(("old", "new", "key"), [
    ("  hold_max_cycles: 3 ", "  hold_max_cycles: 1000000000 ", "rx.hold_max_cycles"),
    ("  lock_detect_rad_s: 0.2 ", "  lock_detect_rad_s: 1.0e+300 ", "plausibility.lock_detect_rad_s"),
    ("  t_ps_rate_nm_s: 5000.0 ", "  t_ps_rate_nm_s: 1.0e+300 ", "tx.t_ps_rate_nm_s"),
    ("    mu: 0.30 ", "    mu: 1.0e+300 ", "tx.tie_up.mu"),
    ("  torque_ramp_nm_s: 1000.0 ", "  torque_ramp_nm_s: 1.0e-300 ", "safe_state.torque_ramp_nm_s"),
    ("  error_frame_limit: 20.0 ", "  error_frame_limit: 1.0e+300 ", "bus.error_frame_limit"),
], ids=["hold", "lock_detect", "rate", "tie_up_mu", "safe_ramp", "error_frames"])  # fmt: skip
def test_safety_numbers_that_would_disable_a_check_are_refused(tmp_path, old, new, key) -> None:
    """A tolerance of 1e300, a rate limit of 1e300 or a safe-state ramp of 1e-300 silently switches a
    safety mechanism off; each is refused naming the key."""
    from brdct_hil.safety.config import load_safety

    cfg = _edit(tmp_path, "safety.yaml", old, new)
    with pytest.raises(ConfigError, match=rf"{key.replace('.', '[.]')}: must lie within \["):
        load_safety(cfg)


@pytest.mark.parametrize(("old", "new", "key"), [
    ("      resolution: 2.397e-5 ", "      resolution: 5.0e-324 ", "actuator_angle.resolution"),
    ("    - [0.9, 60.0]", "    - [0.9, 1.0e+300]", "brake_profile"),
], ids=["denormal_resolution", "brake_1e300"])  # fmt: skip
def test_fuzz_found_plant_values_are_refused(tmp_path, old, new, key) -> None:
    """Found by benchmarks/fuzz.py after the bench sensor models landed: a 5e-324 converter step made
    round(y / res) overflow, a 1e300 N m brake torque made the encoder counts NaN (tracebacks)."""
    text = (CONFIG_DIR / "plant.yaml").read_text()
    assert old in text
    path = tmp_path / "plant.yaml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError, match=key.replace(".", "[.]")):
        load_plant(path)


def test_a_kalman_design_that_fails_numerically_is_a_config_error(ctrl_cfg) -> None:
    import dataclasses

    from brdct_hil.control import estimator
    from brdct_hil.model.powertrain import LinearPowertrain

    k = ctrl_cfg.observer.kalman
    assert k is not None
    bad = dataclasses.replace(k, model_psd=[0.0, 0.0, 0.0, 0.0], t_v_jerk_psd=1e-9, t_c2_jerk_psd=1e-9, speed_noise_rad_s=[1e-9, 1e-9, 1e-9])
    model = LinearPowertrain.from_params(ctrl_cfg.powertrain)
    try:
        estimator.design(model, bad, ctrl_cfg.sample_time_s)
    except ConfigError as exc:
        assert "Kalman filter design fails numerically" in str(exc)
    with pytest.raises(ConfigError, match="Kalman filter design fails numerically"):
        estimator.design(model, dataclasses.replace(k, model_psd=[0.16, 0.0144, float("inf"), 1e-4]), ctrl_cfg.sample_time_s)
