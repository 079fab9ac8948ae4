"""Config validation: one clear error naming the file, the key and the rule."""

from pathlib import Path

import pytest
import yaml

from brdct_hil.errors import ConfigError
from brdct_hil.params import CONFIG_DIR, ControllerConfig, load_controller, load_yaml


def _write(tmp_path: Path, data) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


@pytest.fixture()
def base():
    return yaml.safe_load((CONFIG_DIR / "controller.yaml").read_text())


def test_default_configs_load():
    cfg = load_controller()
    assert cfg.powertrain.j_ps_kg_m2 == 0.22
    from sim_ecu.plant_params import load_plant

    assert load_plant().integration_step_s == 1e-4


def _err(tmp_path, data) -> str:
    with pytest.raises(ConfigError) as ei:
        load_yaml(ControllerConfig, _write(tmp_path, data))
    return str(ei.value)


def test_unknown_key(tmp_path, base):
    base["powertrain"]["j_pss_kg_m2"] = 1.0
    msg = _err(tmp_path, base)
    assert "c.yaml" in msg and "powertrain.j_pss_kg_m2: unknown key" in msg


def test_error_paths_of_nested_and_optional_blocks(tmp_path, base):
    """Every key path is dotted, also inside an optional block (observer.kalman), and a block that is
    not a mapping is named without a trailing dot."""
    base["observer"]["kalman"]["t_c2_rate_psd"] = -1.0
    base["observer"]["kalman"]["bogus"] = 1
    msg = _err(tmp_path, base)
    assert "observer.kalman.t_c2_rate_psd: must be > 0, got -1.0" in msg and "observer.kalman.bogus: unknown key" in msg
    base["observer"]["kalman"] = 5
    assert "observer.kalman: expected a mapping for KalmanParams, got int" in _err(tmp_path, base)
    base["observer"] = 5
    msg = _err(tmp_path, base)
    assert "observer: expected a mapping for ObserverParams, got int" in msg and "observer.:" not in msg


def test_missing_key(tmp_path, base):
    del base["ballramp"]["r_c_m"]
    assert "ballramp.r_c_m: missing key" in _err(tmp_path, base)


def test_wrong_type(tmp_path, base):
    base["sample_time_s"] = "fast"
    assert "sample_time_s: expected a number, got str 'fast'" in _err(tmp_path, base)
    base["sample_time_s"] = 0.001
    base["observer"]["order_q"] = 3.5
    assert "observer.order_q: expected an integer" in _err(tmp_path, base)


def test_negative_inertia(tmp_path, base):
    base["powertrain"]["j_v_kg_m2"] = -135.0
    assert "powertrain.j_v_kg_m2: must be > 0, got -135.0" in _err(tmp_path, base)


def test_self_locking_ramp(tmp_path, base):
    base["ballramp"]["ramp_angle_deg"] = 25.0  # R_b tan(25 deg) = 0.028 < 0.3 * 0.11
    msg = _err(tmp_path, base)
    assert "ballramp.r_b_m: self-locking ramp" in msg and "must exceed mu R_c" in msg


def test_several_errors_at_once_and_nothing_half_applied(tmp_path, base):
    base["powertrain"]["j_v_kg_m2"] = -1.0
    base["shift"]["bogus"] = 1
    msg = _err(tmp_path, base)
    assert "j_v_kg_m2" in msg and "shift.bogus: unknown key" in msg


def test_yaml_syntax_error_names_the_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("sample_time_s: 0.001\npowertrain: [\n  j_ps: 1\n")
    with pytest.raises(ConfigError) as ei:
        load_controller(p)
    assert "bad.yaml" in str(ei.value) and "line" in str(ei.value)


def test_yaml_11_exponent_hint(tmp_path, base):
    text = (CONFIG_DIR / "controller.yaml").read_text().replace("2.0e+5", "2.0e5")
    msg = _err(tmp_path, text)
    assert "write 2.0e+5" in msg


def test_missing_file():
    with pytest.raises(ConfigError, match="file not found"):
        load_controller("/nonexistent/c.yaml")


def test_law_and_observer_rules(tmp_path, base):
    base["law"] = "magic"
    assert "law: must be one of proposed, matched, conventional, none" in _err(tmp_path, base)
    base["law"] = "proposed"
    base["observer"]["poles_rad_s"] = [50.0]
    assert "observer.poles_rad_s" in _err(tmp_path, base)


def test_plant_friction_must_be_passive(tmp_path):
    from sim_ecu.plant_params import PlantConfig

    data = yaml.safe_load((CONFIG_DIR / "plant.yaml").read_text())
    data["actuator"]["friction_presliding_ratio"] = 1.0
    p = _write(tmp_path, data)
    with pytest.raises(ConfigError, match="actuator.friction_presliding_ratio"):
        load_yaml(PlantConfig, p)


def test_a_check_error_on_a_key_with_a_newline_stays_one_line(tmp_path: Path) -> None:
    """Found by tests/test_fuzz.py: a plausibility.ranges key holding a newline broke the one-line error."""
    import yaml

    from brdct_hil.safety.config import load_safety

    doc = yaml.safe_load((CONFIG_DIR / "safety.yaml").read_text())
    doc["plausibility"]["ranges"]["\n_x"] = [0.0, 1.0]
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as err:
        load_safety(p)
    assert "\n" not in str(err.value) and "key must be FRAME.Signal" in str(err.value)
