"""The one safe YAML loader: alias bombs, recursion, depth, size, duplicate keys, bounded messages."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml

from brdct_hil import cli
from brdct_hil.errors import ConfigError, UserError, shown
from brdct_hil.params import CONFIG_DIR, read_yaml
from brdct_hil.safe_yaml import MAX_ALIAS_EXTRA_NODES, MAX_CONFIG_BYTES, MAX_DEPTH


def _bomb(levels: int = 9) -> str:
    lines = ['l0: &l0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [" + ",".join([f"*l{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def _write(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_issue9_6_alias_bomb_is_refused_fast_with_one_short_line(tmp_path, capsys) -> None:
    p = _write(tmp_path, _bomb())
    assert p.stat().st_size < 6000
    t0 = time.perf_counter()
    code = cli.main(["design", "--controller-config", str(p), "--out", str(tmp_path / "o")])
    elapsed = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert code == 2 and elapsed < 5.0
    assert err.count("\n") == 1 and len(err) < 300
    assert f"{p}: line 5: aliases expand the document by more than {MAX_ALIAS_EXTRA_NODES} nodes" in err  # 9^5 > 10^4


def test_small_alias_use_is_still_allowed(tmp_path) -> None:
    p = _write(tmp_path, "a: &a {x: 1, y: [1, 2]}\nb: *a\nc:\n  <<: *a\n  x: 3\n")
    assert read_yaml(p) == {"a": {"x": 1, "y": [1, 2]}, "b": {"x": 1, "y": [1, 2]}, "c": {"x": 3, "y": [1, 2]}}


def test_recursive_alias_is_refused(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"c\.yaml: line 1: alias \*'a' refers to a node that contains it"):
        read_yaml(_write(tmp_path, "a: &a [1, *a]\n"))


def test_deep_nesting_is_refused_not_a_recursion_error(tmp_path) -> None:
    with pytest.raises(ConfigError, match=f"nested deeper than {MAX_DEPTH} levels"):
        read_yaml(_write(tmp_path, "a: " + "[" * 100_000 + "]" * 100_000 + "\n"))


def test_file_above_the_size_cap_is_refused(tmp_path) -> None:
    p = _write(tmp_path, "a: 1\n" + "#" * MAX_CONFIG_BYTES)
    with pytest.raises(ConfigError, match=f"{p}: larger than 1024 KiB, the limit for a config file"):
        read_yaml(p)


@pytest.mark.parametrize(("text", "problem"), [
    ("a: " + "9" * 5000 + "\n", "cannot read the value: Exceeds the limit"),
    ("a: 2020-13-45\n", "cannot read the value: month must be in 1..12"),
    ("a: !!float x\n", "cannot read the value: could not convert string to float"),
], ids=["int_digits", "date", "float_tag"])  # fmt: skip
def test_values_the_constructor_cannot_build_name_the_line(tmp_path, text, problem) -> None:
    with pytest.raises(ConfigError, match=f"c.yaml: line 1: {problem}"):
        read_yaml(_write(tmp_path, text))


def _controller_with(old: str, new: str) -> str:
    text = (CONFIG_DIR / "controller.yaml").read_text(encoding="utf-8")
    assert old in text
    return text.replace(old, new, 1)


def test_issue9_6_messages_truncate_values_and_list_a_bounded_number_of_problems(tmp_path, capsys) -> None:
    huge = _controller_with("law: proposed", 'law: "' + "x" * 500_000 + '"')
    many = _controller_with("sample_time_s: 0.001", "sample_time_s: 0.001\n" + "".join(f"k{i}: 1\n" for i in range(20_000)))
    long_key = _controller_with("sample_time_s: 0.001", "sample_time_s: 0.001\n" + "k" * 300_000 + ": 1")
    big_list = _controller_with("poles_rad_s: [10.0, 50.0]", "poles_rad_s: [" + ",".join(['"' + "p" * 40 + '"'] * 5000) + "]")
    for name, text in {"huge": huge, "many": many, "long_key": long_key, "big_list": big_list}.items():
        p = _write(tmp_path, text, f"{name}.yaml")
        assert cli.main(["simulate", "--no-plot", "--controller-config", str(p), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and len(err) < 2000, (name, len(err))
        assert str(p) in err
    assert "and 19990 more problems" in _err_of(tmp_path / "many.yaml")


def _err_of(path: Path) -> str:
    from brdct_hil.params import load_controller

    with pytest.raises(ConfigError) as ei:
        load_controller(path)
    return str(ei.value)


def test_shown_bounds_any_value() -> None:
    cyclic: list[object] = [1]
    cyclic.append(cyclic)
    for value in ("x" * 10**6, list(range(10**6)), [[[[[[1]]]]]] * 1000, cyclic, 10**5000, {str(i): i for i in range(10**4)}):
        assert len(shown(value)) < 100
    assert shown(0.5) == "0.5" and shown("ok") == "'ok'" and shown([1, 2]) == "[1, 2]"
    assert "(1000000 chars)" in shown("x" * 10**6)


# -- duplicate keys, through every loader ---------------------------------------------------------


def test_issue9_11_duplicate_key_is_refused_with_file_key_and_lines(tmp_path) -> None:
    p = _write(tmp_path, _controller_with("sample_time_s: 0.001", "sample_time_s: 0.001\nsample_time_s: 0.002"))
    line = next(n for n, ln in enumerate(p.read_text().splitlines(), 1) if ln.startswith("sample_time_s: 0.002"))
    msg = _err_of(p)
    assert msg == f"{p}: line {line}: duplicate key 'sample_time_s' (first on line {line - 1})"


def test_duplicate_nested_key_is_refused(tmp_path) -> None:
    p = _write(tmp_path, _controller_with("  j_ps_kg_m2: 0.22", "  j_ps_kg_m2: 0.22\n  j_ps_kg_m2: 0.3"))
    assert "duplicate key 'j_ps_kg_m2'" in _err_of(p)


def _dup_of(path: Path, key: str) -> str:
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    i = next(n for n, ln in enumerate(lines) if ln.split(":")[0].strip() == key)
    lines.insert(i + 1, lines[i])
    return "\n".join(lines) + "\n"


def _load_node(p: Path) -> object:
    from brdct_hil.bus.interfaces import load_node_config

    return load_node_config(p)


def _load_safety(p: Path) -> object:
    from brdct_hil.safety.config import load_safety

    return load_safety(p)


def _load_plant(p: Path) -> object:
    from sim_ecu.plant_params import load_plant

    return load_plant(p)


def _load_inject(p: Path) -> object:
    from sim_ecu.inject import load_specs

    return load_specs(p)


def _load_rerun(p: Path) -> object:
    from brdct_hil.replay.engine import load_rerun_config

    return load_rerun_config(p)


@pytest.mark.parametrize(("loader", "source", "key"), [
    (_load_node, "softhil.yaml", "out_dir"),
    (_load_safety, "safety.yaml", "hold_max_cycles"),
    (_load_plant, "plant.yaml", "duration_s"),
    (_load_rerun, "softhil.yaml", "law"),
    (_load_inject, None, "inject"),
])  # fmt: skip
def test_every_config_loader_refuses_duplicate_keys_and_alias_bombs(tmp_path, loader, source, key) -> None:
    if source is None:
        src = _write(tmp_path, "inject:\n  - drop:BENCH_SPEED@1s+1s\n", "inject.yaml")
    else:
        src = CONFIG_DIR / source
    loader(src)  # the file itself loads
    dup = _write(tmp_path, _dup_of(src, key), "dup.yaml")
    with pytest.raises(UserError, match=f"dup.yaml: line [0-9]+: duplicate key '{key}'"):
        loader(dup)
    bomb = _write(tmp_path, src.read_text(encoding="utf-8") + _bomb(), "bomb.yaml")
    with pytest.raises(UserError, match="aliases expand the document"):
        loader(bomb)


def test_no_other_yaml_parser_in_the_tree() -> None:
    root = Path(__file__).resolve().parents[1]
    offenders = []
    for folder in ("brdct_hil", "sim_ecu", "benchmarks"):
        for f in (root / folder).rglob("*.py"):
            text = f.read_text(encoding="utf-8")
            if f.name != "safe_yaml.py" and any(s in text for s in ("yaml.safe_load", "yaml.load(", "yaml.full_load", "yaml.unsafe_load", "yaml.compose")):
                offenders.append(str(f.relative_to(root)))
    assert offenders == []
    assert yaml.__version__  # the project loader builds on PyYAML's SafeLoader
