"""Campaign specs: load, validate and expand into runs (pure, no run is started here).

A spec (YAML) names the base configs, fixed overrides, a grid of operating points, Monte-Carlo
samples, the laws to compare and the pass bounds::

    base: {controller: null, plant: null}     # null = the shipped defaults; paths relative to the spec
    set: {plant.duration_s: 2.6}              # fixed overrides, any config key
    grid: {controller.shift.t_ps_nm: [12, 17, 25]}   # or scenario: [../scenarios/a.yaml, ...]
    montecarlo:
      n: 1000
      seed: 2026
      params:
        plant.powertrain.j_ps_kg_m2: {relative_pct: 20}       # uniform in base * (1 +- 20 %)
        mu: {keys: [plant.friction.mu_base, plant.friction.mu_slip_gain], relative_pct: 30}
        plant.sensors.seed: {integers: [1, 1000000]}
    laws: [proposed, none]
    bounds: ["rms_slip_error_rad_s <= 0.15", "diverged == false"]
    check_bounds: false        # true: also the --check bounds of config/metrics.yaml (with each
                               # scenario's changes), as `simulate --scenario F --check` applies them

Config keys are ``controller.<dotted key>`` or ``plant.<dotted key>``. Every run is expanded and
its configs validated before the first run starts, so a bad spec is one error line, never a
half-finished campaign. Sample ``i`` draws from ``numpy.random.default_rng([seed, i])``: the same
sample whatever the order, the worker, or how many runs were done before (resume, Dask).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import logging
import math
import operator
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from brdct_hil.errors import PLAIN_NAME_RULE, ConfigError, plain_name_ok

LOG = logging.getLogger(__name__)

#: Top-level keys of a spec.
SPEC_KEYS = ("name", "base", "set", "grid", "montecarlo", "laws", "bounds", "check_bounds")
#: Most runs one spec may expand to (grid points x samples x laws).
MAX_RUNS = 100_000
#: Grid key whose values are scenario files (relative to the spec), applied before the other keys.
SCENARIO_KEY = "scenario"
#: Config roots an override may address.
CONFIG_ROOTS = ("controller", "plant")
#: Distribution name -> number of parameters (a list, or a mapping with these names).
DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "relative_pct": ("pct",),
    "integers": ("low", "high"),
}
#: Bound operators.
OPERATORS: dict[str, Callable[[Any, Any], bool]] = {
    "<=": operator.le,
    "<": operator.lt,
    ">=": operator.ge,
    ">": operator.gt,
    "==": operator.eq,
    "!=": operator.ne,
}
_BOUND_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|==|!=|<|>)\s*(\S+)\s*$")
#: Longest value shown in an error message.
_SHOW = 60


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= _SHOW else text[: _SHOW - 3] + "..."


@dataclass(frozen=True)
class Bound:
    """One pass criterion ``metric OP value`` (e.g. ``rms_slip_error_rad_s <= 0.15``)."""

    metric: str
    op: str
    value: float | bool
    text: str

    def passes(self, metrics: Mapping[str, Any]) -> bool:
        """True when the metric exists, is not None and satisfies the bound."""
        v = metrics.get(self.metric)
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return False
        if not isinstance(v, (bool, int, float)):
            return False  # a value of another type (a hand-edited row: "abc", a dict) fails, never a TypeError
        return bool(OPERATORS[self.op](v, self.value))

    def excess(self, metrics: Mapping[str, Any]) -> float:
        """How far a numeric metric is past an upper/lower bound, relative to the bound (0 = passes)."""
        v = metrics.get(self.metric)
        if self.passes(metrics):
            return 0.0
        if not isinstance(v, (int, float)) or isinstance(v, bool) or isinstance(self.value, bool):
            return math.inf
        scale = abs(float(self.value)) or 1.0
        return abs(float(v) - float(self.value)) / scale


@dataclass(frozen=True)
class Distribution:
    """A Monte-Carlo parameter: one draw applied to every key in ``keys``."""

    label: str
    keys: tuple[str, ...]
    kind: str
    args: tuple[float, ...]

    def draw(self, rng: np.random.Generator, base: float) -> float | int:
        """One sample; ``base`` is the value in the base config (for ``relative_pct``)."""
        if self.kind == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == "normal":
            return float(rng.normal(self.args[0], self.args[1]))
        if self.kind == "integers":
            return int(rng.integers(int(self.args[0]), int(self.args[1]) + 1))
        factor = 1.0 + float(rng.uniform(-1.0, 1.0)) * self.args[0] / 100.0
        return float(base) * factor


@dataclass(frozen=True)
class RunInput:
    """Everything one run depends on: a pure function of this gives its row."""

    run_id: str
    index: int
    law: str
    controller: dict[str, Any]
    plant: dict[str, Any]
    point: dict[str, Any]
    sample: dict[str, Any]
    bounds: tuple[Bound, ...]
    code_version: str
    scenario: str = "default"  # the scenario's name (metrics.json ``scenario``)
    sensor_set: str = "default"  # the run's sensor set (metrics.json ``sensor_set``)


@dataclass
class CampaignSpec:
    """A validated spec."""

    path: Path
    name: str
    controller: dict[str, Any]
    plant: dict[str, Any]
    fixed: dict[str, Any]
    grid: dict[str, list[Any]]
    n_samples: int
    seed: int
    distributions: list[Distribution]
    laws: list[str]
    bounds: list[Bound]
    base_paths: dict[str, Path] = field(default_factory=dict)
    check_bounds: bool = False

    @property
    def grid_keys(self) -> list[str]:
        return list(self.grid)

    @property
    def sampled_keys(self) -> list[str]:
        return [d.label for d in self.distributions]

    def n_points(self) -> int:
        """Grid points (1 without a grid)."""
        return math.prod(len(v) for v in self.grid.values()) if self.grid else 1

    def n_runs(self) -> int:
        return self.n_points() * max(1, self.n_samples) * len(self.laws)


# --------------------------------------------------------------------------- parsing


def _err(path: Path, where: str, rule: str) -> ConfigError:
    return ConfigError(f"{path}: {where}: {rule}")


def _check_key(path: Path, where: str, key: Any) -> str:
    if not isinstance(key, str) or "." not in key or key.split(".", 1)[0] not in CONFIG_ROOTS:
        raise _err(path, where, f"{_show(key)} is not a config key (controller.<key> or plant.<key>)")
    if any(not part for part in key.split(".")):
        raise _err(path, where, f"{_show(key)} has an empty part")
    return key


def _mapping(path: Path, where: str, value: Any) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise _err(path, where, f"must be a mapping, got {type(value).__name__}")
    return value


def _number(path: Path, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise _err(path, where, f"must be a finite number, got {_show(value)}")
    return float(value)


def parse_bound(path: Path, text: Any, metric_keys: Sequence[str]) -> Bound:
    """``"metric OP value"`` -> :class:`Bound`; unknown metrics and operators are errors."""
    if not isinstance(text, str):
        raise _err(path, "bounds", f"each bound is a string 'metric <= value', got {_show(text)}")
    m = _BOUND_RE.match(text)
    if not m:
        raise _err(path, "bounds", f"{_show(text)} is not 'metric OP value' (OP one of {' '.join(OPERATORS)})")
    metric, op, raw = m.groups()
    if metric not in metric_keys:
        raise _err(path, "bounds", f"unknown metric {metric!r} (known: {', '.join(metric_keys)})")
    if raw.lower() in ("true", "false"):
        if op not in ("==", "!="):
            raise _err(path, "bounds", f"{_show(text)}: a true/false bound needs == or !=")
        return Bound(metric, op, raw.lower() == "true", text.strip())
    try:
        value = float(raw)
    except ValueError:
        raise _err(path, "bounds", f"{_show(text)}: {raw!r} is not a number") from None
    if not math.isfinite(value):
        raise _err(path, "bounds", f"{_show(text)}: the limit must be finite")
    return Bound(metric, op, value, text.strip())


def _distribution(path: Path, label: str, value: Any) -> Distribution:
    where = f"montecarlo.params.{label}"
    body = dict(_mapping(path, where, value))
    keys: Sequence[Any] = body.pop("keys", [label])
    if isinstance(keys, str) or not isinstance(keys, Sequence) or not keys:
        raise _err(path, where + ".keys", "must be a non-empty list of config keys")
    keys = tuple(_check_key(path, where + ".keys", k) for k in keys)
    if len(body) != 1:
        raise _err(path, where, f"needs exactly one distribution of {', '.join(DISTRIBUTIONS)}, got {_show(sorted(body))}")
    kind, raw = next(iter(body.items()))
    if kind not in DISTRIBUTIONS:
        raise _err(path, where, f"unknown distribution {_show(kind)} (one of {', '.join(DISTRIBUTIONS)})")
    names = DISTRIBUTIONS[kind]
    if isinstance(raw, Mapping):
        if set(raw) != set(names):
            raise _err(path, f"{where}.{kind}", f"needs keys {', '.join(names)}")
        raw = [raw[n] for n in names]
    elif not isinstance(raw, (list, tuple)):
        raw = [raw]
    if len(raw) != len(names):
        raise _err(path, f"{where}.{kind}", f"needs {len(names)} value(s): {', '.join(names)}")
    args = tuple(_number(path, f"{where}.{kind}", a) for a in raw)
    if kind in ("uniform", "integers") and args[1] < args[0]:
        raise _err(path, f"{where}.{kind}", f"high {args[1]:g} is below low {args[0]:g}")
    if kind == "integers" and any(a != int(a) for a in args):
        raise _err(path, f"{where}.{kind}", "bounds must be integers")
    if kind == "normal" and args[1] < 0:
        raise _err(path, f"{where}.{kind}", f"std must be >= 0, got {args[1]:g}")
    if kind == "relative_pct" and not 0.0 <= args[0] < 100.0:
        raise _err(path, f"{where}.{kind}", f"must be in [0, 100) percent, got {args[0]:g}")
    return Distribution(str(label), keys, kind, args)


def _base_config(spec_path: Path, raw: Any, root: str) -> tuple[dict[str, Any], Path]:
    from brdct_hil.params import CONFIG_DIR, read_yaml

    if raw is None:
        cfg_path = CONFIG_DIR / f"{root}.yaml"
    elif isinstance(raw, str):
        cfg_path = (spec_path.parent / raw).resolve()
    else:
        raise _err(spec_path, f"base.{root}", f"must be a file path or null, got {_show(raw)}")
    data = read_yaml(cfg_path)
    if not isinstance(data, Mapping):
        raise ConfigError(f"{cfg_path}: top level must be a mapping")
    return dict(data), cfg_path


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign spec; every run's configs are checked by :func:`expand`."""
    from brdct_hil.metrics import METRIC_KEYS
    from brdct_hil.params import LAWS, read_yaml

    p = Path(path)
    raw = read_yaml(p)
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{p}: top level must be a mapping")
    for key in raw:
        if key not in SPEC_KEYS:
            raise _err(p, _show(key), f"unknown key (known: {', '.join(SPEC_KEYS)})")
    base = _mapping(p, "base", raw.get("base"))
    for key in base:
        if key not in CONFIG_ROOTS:
            raise _err(p, f"base.{_show(key)}", f"unknown key (known: {', '.join(CONFIG_ROOTS)})")
    ctrl, ctrl_path = _base_config(p, base.get("controller"), "controller")
    plant, plant_path = _base_config(p, base.get("plant"), "plant")
    fixed = {_check_key(p, "set", k): v for k, v in _mapping(p, "set", raw.get("set")).items()}
    grid: dict[str, list[Any]] = {}
    for k, values in _mapping(p, "grid", raw.get("grid")).items():
        if k != SCENARIO_KEY:
            _check_key(p, "grid", k)
        if not isinstance(values, list) or not values:
            raise _err(p, f"grid.{k}", "must be a non-empty list of values")
        if k == SCENARIO_KEY:
            for v in values:
                if not isinstance(v, str):
                    raise _err(p, "grid.scenario", f"each value is a scenario file path, got {_show(v)}")
                _load_scenario(p, v)  # a bad scenario file is an error before any run
        grid[k] = values
    mc = dict(_mapping(p, "montecarlo", raw.get("montecarlo")))
    for key in mc:
        if key not in ("n", "seed", "params"):
            raise _err(p, f"montecarlo.{_show(key)}", "unknown key (known: n, seed, params)")
    n = mc.get("n", 0)
    if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 10_000_000:
        raise _err(p, "montecarlo.n", f"must be an integer in [0, 10 000 000], got {_show(n)}")
    seed = mc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err(p, "montecarlo.seed", f"must be a non-negative integer, got {_show(seed)}")
    dists = [_distribution(p, str(label), body) for label, body in _mapping(p, "montecarlo.params", mc.get("params")).items()]
    if dists and n == 0:
        raise _err(p, "montecarlo.n", "params are given but n is 0")
    laws = raw.get("laws", ["proposed"])
    if isinstance(laws, str):
        laws = [laws]
    if not isinstance(laws, list) or not laws:
        raise _err(p, "laws", "must be a non-empty list")
    for law in laws:
        if law not in LAWS:
            raise _err(p, "laws", f"unknown law {_show(law)} (one of {', '.join(LAWS)})")
    if len(set(laws)) != len(laws):
        raise _err(p, "laws", "a law is listed twice")
    bounds_raw = raw.get("bounds", [])
    if not isinstance(bounds_raw, list):
        raise _err(p, "bounds", "must be a list of 'metric OP value' strings")
    bounds = [parse_bound(p, b, METRIC_KEYS) for b in bounds_raw]
    check_bounds = raw.get("check_bounds", False)
    if not isinstance(check_bounds, bool):
        raise _err(p, "check_bounds", f"must be true or false, got {_show(check_bounds)}")
    name = raw.get("name", p.stem)
    if not isinstance(name, str) or not name:
        raise _err(p, "name", "must be a non-empty string")
    # the default output folder is out/campaign/NAME (a review: "../../x" and "/abs" wrote outside it)
    if not plain_name_ok(name):
        raise _err(p, "name", f"must be {PLAIN_NAME_RULE} (it names the output folder), got {_show(name)}")
    spec = CampaignSpec(
        path=p, name=name, controller=ctrl, plant=plant, fixed=fixed, grid=grid, n_samples=n, seed=seed,
        distributions=dists, laws=list(laws), bounds=bounds,
        base_paths={"controller": ctrl_path, "plant": plant_path}, check_bounds=check_bounds,
    )
    total = spec.n_runs()
    if total > MAX_RUNS:  # expanding validates every run's configs (~3 ms, ~13 kB each): 10^6 runs held 13 GB, silently
        raise _err(p, "grid x montecarlo.n x laws",
                   f"{spec.n_points():,} grid point(s) x {max(1, n):,} sample(s) x {len(laws)} law(s) = {total:,} runs, more than "
                   f"{MAX_RUNS:,}: split the campaign into several specs (each with its own --out)")
    return spec


def _load_scenario(spec_path: Path, value: str) -> Any:
    from brdct_hil.scenario import load_scenario

    return load_scenario((spec_path.parent / value).resolve())


def check_bounds_for(scenario: Any) -> list[Bound]:
    """The ``--check`` bounds of ``config/metrics.yaml`` with a scenario's changes, as :class:`Bound`."""
    from brdct_hil.metrics import load_metrics_config

    cb = load_metrics_config().bounds.merged(scenario.bounds if scenario is not None else None)
    out = [Bound(k, "<=", float(v), f"{k} <= {v:g}") for k, v in cb.max.items()]
    out += [Bound(k, ">=", float(v), f"{k} >= {v:g}") for k, v in cb.min.items()]
    out += [Bound(k, "==", bool(v), f"{k} == {'true' if v else 'false'}") for k, v in cb.equal.items()]
    return out


# --------------------------------------------------------------------------- expansion


def get_key(configs: Mapping[str, Any], key: str) -> Any:
    """Value of ``controller.a.b`` in ``{"controller": {...}, "plant": {...}}``."""
    node: Any = configs
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise KeyError(key)
        node = node[part]
    return node


def set_key(configs: dict[str, Any], key: str, value: Any) -> None:
    """Set ``controller.a.b``; every level but the last must exist (the loader rejects new leaves)."""
    parts = key.split(".")
    node: Any = configs
    for depth, part in enumerate(parts[:-1]):
        if not isinstance(node, dict) or part not in node or not isinstance(node[part], dict):
            raise KeyError(".".join(parts[: depth + 1]))
        node = node[part]
    node[parts[-1]] = value


def code_version() -> str:
    """Package version plus a digest of the source of ``brdct_hil`` and ``sim_ecu``.

    Part of every run id: a changed controller or plant re-runs, an unchanged one resumes.
    """
    import brdct_hil
    import sim_ecu

    h = hashlib.sha256()
    for pkg in (brdct_hil, sim_ecu):
        root = Path(pkg.__file__).parent
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root.parent)).encode())
            h.update(f.read_bytes())
    try:
        from importlib.metadata import version

        ver = version("brdct-hil")
    except Exception:  # noqa: BLE001 - not installed: source digest alone
        ver = "0+unknown"
    return f"{ver}+{h.hexdigest()[:12]}"


def run_id(controller: Mapping[str, Any], plant: Mapping[str, Any], law: str, code: str) -> str:
    """Hash of a run's inputs and the code version (16 hex digits)."""
    blob = json.dumps({"controller": controller, "plant": plant, "law": law, "code": code}, sort_keys=True, default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def expand(spec: CampaignSpec, code: str | None = None, progress: Callable[[int], object] | None = None) -> list[RunInput]:
    """Every run of the campaign, its configs validated (one ConfigError naming run and key); ``progress(k)`` is
    called with the number of runs each sample added (the CLI's bar: a large spec takes ~3 ms per run here)."""
    from brdct_hil.params import ControllerConfig, from_mapping
    from brdct_hil.scenario import sensor_set_name
    from sim_ecu.plant_params import PlantConfig

    code = code or code_version()
    base = {"controller": copy.deepcopy(spec.controller), "plant": copy.deepcopy(spec.plant)}
    for key, value in spec.fixed.items():
        _apply(spec.path, base, key, value, "set")
    points = [dict(zip(spec.grid, combo)) for combo in itertools.product(*spec.grid.values())] or [{}]
    n_samples = max(1, spec.n_samples)
    runs: list[RunInput] = []
    index = 0
    for point in points:
        with_point = copy.deepcopy(base)
        scenario = None
        if SCENARIO_KEY in point:
            scenario = _load_scenario(spec.path, point[SCENARIO_KEY])
            with_point = _with_scenario(spec.path, with_point, scenario, point[SCENARIO_KEY])
        for key, value in point.items():
            if key != SCENARIO_KEY:
                _apply(spec.path, with_point, key, value, "grid")
        bounds = tuple(spec.bounds) + (tuple(check_bounds_for(scenario)) if spec.check_bounds else ())
        sc_name = scenario.name if scenario is not None else "default"
        for i in range(n_samples):
            configs = copy.deepcopy(with_point)
            sample: dict[str, Any] = {}
            if spec.distributions:
                rng = np.random.default_rng([spec.seed, i])
                for dist in spec.distributions:
                    first = _base_value(spec.path, configs, dist.keys[0])
                    draw = _plain(dist.draw(rng, first))
                    sample[dist.label] = draw
                    for key in dist.keys:
                        val = draw if dist.kind != "relative_pct" else _base_value(spec.path, configs, key) * draw / first if first else draw
                        _apply(spec.path, configs, key, _plain(val), f"montecarlo.params.{dist.label}")
            where = f"run {index} ({_describe(point, sample)})"
            from_mapping(ControllerConfig, configs["controller"], f"{spec.path}: {where}: controller")
            plant_cfg = from_mapping(PlantConfig, configs["plant"], f"{spec.path}: {where}: plant")
            sensor_set = sensor_set_name(plant_cfg, scenario)
            for law in spec.laws:
                rid = run_id(configs["controller"], configs["plant"], law, code)
                runs.append(RunInput(rid, index, law, configs["controller"], configs["plant"], dict(point), sample, bounds, code,
                                     scenario=sc_name, sensor_set=sensor_set))
            index += 1
            if progress is not None:
                progress(len(spec.laws))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        LOG.warning("%s: %d runs have identical inputs (same id); each is run once", spec.path, len(ids) - len(set(ids)))
    return runs


def _with_scenario(path: Path, configs: dict[str, Any], scenario: Any, source: str) -> dict[str, Any]:
    """``configs`` with a scenario file applied (as ``simulate --scenario`` applies it)."""
    import dataclasses

    from brdct_hil.params import ControllerConfig, from_mapping
    from brdct_hil.scenario import apply_scenario
    from sim_ecu.plant_params import PlantConfig

    ctrl = from_mapping(ControllerConfig, configs["controller"], f"{path}: base controller")
    plant = from_mapping(PlantConfig, configs["plant"], f"{path}: base plant")
    ctrl, plant = apply_scenario(scenario, ctrl, plant, source)
    return {"controller": dataclasses.asdict(ctrl), "plant": dataclasses.asdict(plant)}


def _describe(point: Mapping[str, Any], sample: Mapping[str, Any]) -> str:
    items = [f"{k}={_show(v)}" for k, v in {**point, **sample}.items()]
    return ", ".join(items) if items else "base"


def _base_value(path: Path, configs: Mapping[str, Any], key: str) -> float:
    try:
        value = get_key(configs, key)
    except KeyError:
        raise _err(path, "montecarlo.params", f"{key}: no such key in the base config") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(path, "montecarlo.params", f"{key}: base value {_show(value)} is not a number")
    return float(value)


def _apply(path: Path, configs: dict[str, Any], key: str, value: Any, where: str) -> None:
    try:
        set_key(configs, key, value)
    except KeyError as exc:
        raise _err(path, where, f"{key}: no such section {exc.args[0]!r} in the base config") from None
