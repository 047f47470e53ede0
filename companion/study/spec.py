"""A study as data: a base configuration, rows of overrides, scenarios of draws, runs and a seed.

A spec file (YAML) says what to fly; :func:`load_study` reads it, checks every part of it
against the configuration before anything runs, and returns a :class:`Study`, which the batch
engine (:mod:`companion.study.engine`) runs. The keys of a spec::

    study: sweep_example          # a name (default: the file's stem)
    description: ...              # free text
    config: paper.yaml            # the base configuration, relative to the spec's directory
    runs: 20                      # runs per scenario (the command's --runs overrides it)
    seed: 1                       # the command's --seed overrides it
    overrides:                    # applied to every row: any config key, dotted
      termination.max_time_s: 120
    grid:                         # rows: the product of the values, first key slowest ...
      planner.weights.fim: [0.5, 1, 2]
      vehicle.search_altitude_m: [6, 10]
    rows:                         # ... or rows by name (or a list of override mappings)
      nofim: {planner.fim: false}
      fim: {planner.fim: true}
    table: default                # the statistics of results.json: default | rss
    scenarios:                    # what each run draws; the rows of a scenario fly the same draws
      - name: A
        target: area              # uniform in the search area | [north, east] | {north: v, east: v}
        sigma_m: 0.1              # a number | {uniform: [lo, hi], floor: f}; absent: the config's
        draws:                    # per run, any numeric config key: a number or {uniform: [lo, hi]}
          sim.truth_p0_dbm: {uniform: [-50, -30]}
        overrides:                # applied to every row of the scenario; {same_as: KEY} is the
          measurement.rss.p0_dbm: {same_as: sim.truth_p0_dbm}   # run's draw of KEY
      - name: B
        paired_with: A            # the same draws as A, run for run (give the same target, sigma, draws)
        target: area
        sigma_m: 0.1
        draws: {sim.truth_p0_dbm: {uniform: [-50, -30]}}
      - name: F
        target: [-25, 15]
        runs: 1                   # a fixed number of runs, whatever --runs
        figures: true             # kept out of the table; its time series are kept for the figures

A value given to a config key is checked with :func:`companion.config.replace_path` on the
base configuration, so a spec the configuration refuses is refused here, with the path of the
key in the spec (``grid.planner.weights.fim[2]: must be >= 0.0, got -1``).

A run's configuration is its row's, then its scenario's ``overrides`` and ``draws``, then its
sigma. Seeding: run ``i`` of the ``k``-th scenario (0-based, in file order; a scenario
``paired_with`` another uses the other's ``k``) draws its target (north, then east), its sigma
and its ``draws`` (in the spec's order) from ``SeedSequence(seed, spawn_key=(k, i, 0))`` and its
simulation seed from ``spawn_key=(k, i, 1)``: never from the row, so the rows of a scenario are a paired
comparison, never from the worker or the number of runs, so a batch gives the same runs however
it is spread and however far it is extended. A draw consumes the generator only where it is
random (a fixed target draws nothing).

:func:`spec_hash` names what the runs of a study are (the row configurations, the scenarios,
the seed; not the number of runs, so that a batch can be extended): the results file of a
batch is keyed by it.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from companion.config import Config, as_dict, config_from_dict, replace_path
from companion.config.loader import load_config
from companion.errors import ConfigError

SPECS_DIR = Path(__file__).resolve().parent / "specs"
"""The built-in studies, shipped with the package (``companion study paper``)."""

_TOP_KEYS = ("study", "description", "config", "runs", "seed", "overrides", "grid", "rows", "scenarios",
             "table")
_SCENARIO_KEYS = ("name", "target", "sigma_m", "runs", "figures", "draws", "overrides", "paired_with",
                  "beacons")
MAX_BEACONS = 10
TABLES = ("default", "rss")
"""The statistics a study's ``results.json`` holds (:mod:`companion.study.summary`)."""
BASE_ROW = "base"
"""The name of the one row of a spec that has neither ``rows`` nor ``grid``."""


class SpecError(ConfigError):
    """The spec is invalid. ``path`` is where in the spec (``rows.fast.planner.order``), ``reason`` why."""


# ------------------------------------------------------------------------------ values


@dataclass(frozen=True, slots=True)
class Uniform:
    """A value drawn uniformly in [lo, hi] for each run, raised to ``floor`` if below it."""

    lo: float
    hi: float
    floor: float | None = None

    def draw(self, rng: np.random.Generator) -> float:
        x = float(rng.uniform(self.lo, self.hi))
        return x if self.floor is None else max(x, self.floor)

    def extremes(self) -> tuple[float, float]:
        """The least and the greatest value a draw can take."""
        lo = self.lo if self.floor is None else max(self.lo, self.floor)
        return lo, max(self.hi, lo)


Value = float | Uniform


@dataclass(frozen=True, slots=True)
class SameAs:
    """A scenario override whose value is the run's draw of another config key."""

    key: str


def _draw(v: Value, rng: np.random.Generator) -> float:
    return v.draw(rng) if isinstance(v, Uniform) else v


def _value_json(v: Value | None) -> Any:
    if isinstance(v, Uniform):
        return {"uniform": [v.lo, v.hi], "floor": v.floor}
    return v


# ------------------------------------------------------------------------------ the study


@dataclass(frozen=True, slots=True)
class Scenario:
    """What the runs of a scenario draw, and how many there are."""

    name: str
    code: int  # the scenario's position in the spec: the first element of its runs' spawn keys
    north_m: Value
    east_m: Value
    sigma_m: Value | None  # None: the row's measurement.sigma_m
    runs: int | None = None  # a fixed number of runs, whatever the study's
    figures: bool = False  # flown for the figures: not in the table; time series kept
    draws: tuple[tuple[str, Value], ...] = ()  # config keys drawn per run, in the spec's order
    overrides: tuple[tuple[str, Any], ...] = ()  # applied to its runs; a value may be SameAs(key)
    paired_with: str | None = None  # the scenario whose draws it flies (the same code)
    beacons: int = 1  # targets a run draws (each from ``target``); > 1: a multi-beacon search

    def sets(self, drawn: Sequence[tuple[str, float]]) -> tuple[tuple[str, Any], ...]:
        """The config keys a run of this scenario sets: its overrides (SameAs resolved), its draws."""
        values = dict(drawn)
        fixed = tuple((k, values[v.key] if isinstance(v, SameAs) else v) for k, v in self.overrides)
        return fixed + tuple(drawn)


@dataclass(frozen=True, slots=True)
class Row:
    """One row of the table: overrides of the base configuration, and the result."""

    name: str
    overrides: tuple[tuple[str, Any], ...]  # (dotted key, value), in the spec's order
    config: Config


@dataclass(frozen=True, slots=True)
class Run:
    """One mission of a batch: a scenario's draw, flown by a row."""

    scenario: str
    row: str
    index: int
    target_ne_m: tuple[float, float]
    sigma_m: float | None  # None: the row's measurement.sigma_m
    sim_seed: int
    figures: bool = False
    more_targets_ne_m: tuple[tuple[float, float], ...] = ()  # beacons 1, 2, ... beside target_ne_m
    draws: tuple[tuple[str, float], ...] = ()  # the scenario's draws for this run
    sets: tuple[tuple[str, Any], ...] = ()  # every config key the run sets over its row's (draws included)

    @property
    def key(self) -> tuple[str, str, int]:
        return self.scenario, self.row, self.index


@dataclass(frozen=True, slots=True)
class Study:
    """A validated study: everything a batch needs to know what to fly."""

    name: str
    description: str
    source: Path | None  # the spec file
    config_path: Path | None  # the base configuration's file, if it came from one
    source_config: Config  # the base configuration as loaded, before the study's overrides
    base: Config  # with the study's overrides
    overrides: tuple[tuple[str, Any], ...]
    rows: tuple[Row, ...]
    scenarios: tuple[Scenario, ...]
    runs: int
    seed: int
    table: str = "default"

    def runs_of(self, scenario: Scenario) -> int:
        return scenario.runs if scenario.runs is not None else self.runs

    @property
    def table_scenarios(self) -> tuple[Scenario, ...]:
        return tuple(s for s in self.scenarios if not s.figures)

    @property
    def missions(self) -> int:
        """How many runs a batch of this study flies."""
        return len(self.rows) * sum(self.runs_of(s) for s in self.scenarios)

    def row(self, name: str) -> Row:
        for r in self.rows:
            if r.name == name:
                return r
        raise KeyError(name)

    def run_list(self) -> list[Run]:
        """Every run, in table order: scenario, then row, then index."""
        out: list[Run] = []
        for sc in self.scenarios:
            draws = [_scenario_draw(sc, self.seed, i) for i in range(self.runs_of(sc))]
            more = [_more_targets(sc, self.seed, i) for i in range(self.runs_of(sc))]
            for row in self.rows:
                out.extend(Run(sc.name, row.name, i, target, sigma, sim_seed, sc.figures,
                               more_targets_ne_m=more[i], draws=drawn, sets=sc.sets(drawn))
                           for i, (target, sigma, sim_seed, drawn) in enumerate(draws))
        return out

    def run_config(self, run: Run) -> Config:
        """The configuration a run flies: its row's, its scenario's overrides and draws, its sigma."""
        return apply_run(self.row(run.row).config, run)

    def with_(self, *, runs: int | None = None, seed: int | None = None) -> Study:
        """The same study with another number of runs or seed (checked like the spec's)."""
        out = self
        if runs is not None:
            out = replace(out, runs=_check_int(runs, "runs", 1))
        if seed is not None:
            out = replace(out, seed=_check_int(seed, "seed", 0))
        return out


def apply_run(row_cfg: Config, run: Run) -> Config:
    """A row's configuration with what the run sets (its scenario's overrides and draws) and its sigma."""
    cfg = row_cfg
    for key, value in run.sets:
        cfg = replace_path(cfg, key, value)
    return cfg if run.sigma_m is None else replace_path(cfg, "measurement.sigma_m", run.sigma_m)


def _scenario_draw(sc: Scenario, seed: int, index: int
                   ) -> tuple[tuple[float, float], float | None, int, tuple[tuple[str, float], ...]]:
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(sc.code, index, 0)))
    north = _draw(sc.north_m, rng)
    east = _draw(sc.east_m, rng)
    sigma = None if sc.sigma_m is None else _draw(sc.sigma_m, rng)
    drawn = tuple((k, _draw(v, rng)) for k, v in sc.draws)
    seq = np.random.SeedSequence(seed, spawn_key=(sc.code, index, 1))
    sim_seed = int(seq.generate_state(1, np.uint64)[0])
    return (north, east), sigma, sim_seed, drawn


def _scenario_json(s: Scenario) -> dict[str, Any]:
    d: dict[str, Any] = {"name": s.name, "code": s.code, "north_m": _value_json(s.north_m),
                         "east_m": _value_json(s.east_m), "sigma_m": _value_json(s.sigma_m), "runs": s.runs,
                         "figures": s.figures}
    if s.draws:
        d["draws"] = [[k, _value_json(v)] for k, v in s.draws]
    if s.overrides:
        d["overrides"] = [[k, {"same_as": v.key} if isinstance(v, SameAs) else v] for k, v in s.overrides]
    if s.beacons != 1:
        d["beacons"] = s.beacons
    return d


def _more_targets(sc: Scenario, seed: int, index: int) -> tuple[tuple[float, float], ...]:
    """Beacons 1 .. K-1 of a run: drawn like beacon 0, from a stream of their own (beacon 0's
    draw, the sigma and the simulation seed are those of a one-beacon scenario)."""
    if sc.beacons <= 1:
        return ()
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(sc.code, index, 2)))
    return tuple((_draw(sc.north_m, rng), _draw(sc.east_m, rng)) for _ in range(sc.beacons - 1))


def spec_hash(study: Study) -> str:
    """What the runs of the study are, as 16 hex digits: the rows' configurations, the scenarios, the seed."""
    data = {
        "seed": study.seed,
        "rows": [[r.name, as_dict(r.config)] for r in study.rows],
        "scenarios": [_scenario_json(s) for s in study.scenarios],
    }
    if study.table != "default":
        data["table"] = study.table
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


# ------------------------------------------------------------------------------ loading


def builtin_studies() -> list[str]:
    """The names of the studies shipped with the package."""
    return sorted(p.stem for p in SPECS_DIR.glob("*.yaml"))


def resolve_spec(name_or_path: str | Path) -> Path:
    """A spec file's path: the path itself if it exists, else a built-in study of that name."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    builtin = SPECS_DIR / f"{name_or_path}.yaml"
    if isinstance(name_or_path, str) and "/" not in name_or_path and builtin.is_file():
        return builtin
    raise SpecError("", f"no spec file {str(name_or_path)!r} "
                        f"(built-in studies: {', '.join(builtin_studies())})")


class _StrictLoader(yaml.SafeLoader):
    """A SafeLoader that refuses a key given twice in one mapping (a second row would hide the first)."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in seen:
            raise SpecError(str(key), f"duplicate key (line {key_node.start_mark.line + 1})")
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def read_spec(path: Path) -> dict[str, Any]:
    """The spec file's mapping, or :class:`SpecError` (unreadable, not YAML, not a mapping)."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError("", f"cannot read spec file {path}: {exc}") from exc
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = "" if mark is None else f" at line {mark.line + 1}"
        raise SpecError("", f"not valid YAML{where}: {getattr(exc, 'problem', None) or exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SpecError("", f"a spec is a mapping, got {type(data).__name__}")
    return data


def load_study(spec: str | Path, *, base: Config | None = None, config: str | Path | None = None,
               default_config: Path | None = None, runs: int | None = None, seed: int | None = None,
               extra_overrides: Sequence[tuple[str, Any]] = ()) -> Study:
    """Read and check a spec file (a path, or the name of a built-in study).

    The base configuration is ``base`` if given, else the file ``config``, else the spec's
    ``config`` (relative to the spec's directory), else ``default_config``, else the defaults.
    ``runs`` and ``seed`` override the spec's; ``extra_overrides`` follow the spec's
    ``overrides`` (e.g. the paper's ``--faithful``).
    """
    path = resolve_spec(spec)
    data = read_spec(path)
    return study_from_dict(data, source=path, base=base, config=config, default_config=default_config,
                           runs=runs, seed=seed, extra_overrides=extra_overrides)


def study_from_dict(data: Mapping[str, Any], *, source: Path | None = None, base: Config | None = None,
                    config: str | Path | None = None, default_config: Path | None = None,
                    runs: int | None = None, seed: int | None = None,
                    extra_overrides: Sequence[tuple[str, Any]] = ()) -> Study:
    """:func:`load_study` from the spec's mapping (``source``: the file it came from, if any)."""
    for key in data:
        if key not in _TOP_KEYS:
            raise SpecError(str(key), f"unknown key (known keys: {', '.join(sorted(_TOP_KEYS))})")
    name = data.get("study", source.stem if source is not None else "study")
    if not isinstance(name, str) or not name:
        raise SpecError("study", f"must be a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SpecError("description", f"must be a string, got {description!r}")
    config_path, source_cfg = _base_config(data, source, base, config, default_config)
    overrides = _overrides(data.get("overrides", {}), "overrides") + tuple(extra_overrides)
    study_base = _apply(source_cfg, overrides, "overrides")
    rows = _rows(data, study_base)
    scenarios = _scenarios(data.get("scenarios"), study_base, rows)
    n_runs = _check_int(data.get("runs", 10) if runs is None else runs, "runs", 1)
    n_seed = _check_int(data.get("seed", 1) if seed is None else seed, "seed", 0)
    table = data.get("table", "default")
    if table not in TABLES:
        raise SpecError("table", f"must be one of {', '.join(TABLES)}, got {table!r}")
    return Study(name, description, source, config_path, source_cfg, study_base, overrides, rows, scenarios,
                 n_runs, n_seed, table)


def _check_int(v: Any, path: str, least: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise SpecError(path, f"must be an integer, got {v!r}")
    if v < least:
        raise SpecError(path, f"must be >= {least}, got {v}")
    return v


def _base_config(data: Mapping[str, Any], source: Path | None, base: Config | None, config: str | Path | None,
                 default_config: Path | None) -> tuple[Path | None, Config]:
    if base is not None:
        return (Path(config) if config is not None else None), base
    if config is not None:
        return Path(config), load_config(config)
    spec_cfg = data.get("config")
    if spec_cfg is not None:
        if not isinstance(spec_cfg, str) or not spec_cfg:
            raise SpecError("config", f"must be a path, got {spec_cfg!r}")
        p = Path(spec_cfg)
        if not p.is_absolute():
            p = (source.parent if source is not None else Path.cwd()) / p
        p = p.resolve()
        try:
            return p, load_config(p)
        except ConfigError as exc:
            raise SpecError("config", str(exc)) from exc
    if default_config is not None and default_config.exists():
        return default_config, load_config(default_config)
    return None, config_from_dict({})


def _overrides(raw: Any, path: str, *, same_as: bool = False) -> tuple[tuple[str, Any], ...]:
    """A mapping of config keys to values as (dotted key, value); a mapping value merges into a section.

    With ``same_as`` (a scenario's overrides), ``{same_as: KEY}`` is a value: :class:`SameAs`.
    """
    if raw is None:
        return ()
    if not isinstance(raw, Mapping):
        raise SpecError(path, f"must be a mapping of config keys to values, got {type(raw).__name__}")
    out: list[tuple[str, Any]] = []
    for k, v in raw.items():
        if not isinstance(k, str) or not k:
            raise SpecError(f"{path}.{k}", "a config key is a dotted name")
        if isinstance(v, Mapping) and set(v) == {"same_as"}:
            if not same_as:
                raise SpecError(f"{path}.{k}", "{same_as: KEY} is a value of a scenario's overrides only")
            if not isinstance(v["same_as"], str) or not v["same_as"]:
                raise SpecError(f"{path}.{k}.same_as", f"must be a config key, got {v['same_as']!r}")
            out.append((k, SameAs(v["same_as"])))
        elif isinstance(v, Mapping):
            out.extend((f"{k}.{k2}", v2) for k2, v2 in _overrides(v, f"{path}.{k}", same_as=same_as))
        else:
            out.append((k, v))
    return tuple(out)


def _apply(cfg: Config, overrides: Sequence[tuple[str, Any]], path: str, index: int | None = None) -> Config:
    """``cfg`` with the overrides, each checked by the configuration (errors name the spec's key)."""
    for key, value in overrides:
        try:
            cfg = replace_path(cfg, key, value)
        except ConfigError as exc:
            value_error = index is not None and not exc.reason.startswith(("unknown key", "is not a section"))
            where = f"{path}.{exc.path or key}" + (f"[{index}]" if value_error else "")
            raise SpecError(where, exc.reason) from None
    return cfg


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def _row_name(overrides: Sequence[tuple[str, Any]]) -> str:
    return " ".join(f"{k}={_fmt(v)}" for k, v in overrides) or BASE_ROW


def _rows(data: Mapping[str, Any], base: Config) -> tuple[Row, ...]:
    if "rows" in data and "grid" in data:
        raise SpecError("grid", "give rows or grid, not both")
    rows: list[Row] = []
    if "grid" in data:
        grid = data["grid"]
        if not isinstance(grid, Mapping) or not grid:
            raise SpecError("grid", "must be a non-empty mapping of config keys to lists of values")
        axes: list[list[tuple[tuple[str, Any], tuple[tuple[str, Any], ...]]]] = []
        for key, values in grid.items():
            if not isinstance(values, list) or not values:
                raise SpecError(f"grid.{key}", f"must be a non-empty list of values, got {values!r}")
            axis = []
            for i, v in enumerate(values):  # each value alone first: the error names it
                ov = _overrides({str(key): v}, "grid")  # a mapping value merges into the section
                _apply(base, ov, "grid", i)
                axis.append(((str(key), v), ov))
            axes.append(axis)
        for combo in itertools.product(*axes):
            overrides = tuple(kv for _, ov in combo for kv in ov)
            name = _row_name([named for named, _ in combo])
            rows.append(Row(name, overrides, _apply(base, overrides, "grid")))
    elif "rows" in data:
        raw = data["rows"]
        if isinstance(raw, Mapping):
            items = [(str(k), v, f"rows.{k}") for k, v in raw.items()]
        elif isinstance(raw, list):
            items = [("", v, f"rows[{i}]") for i, v in enumerate(raw)]
        else:
            raise SpecError("rows", "must be a mapping of names to overrides, or a list of overrides, "
                                    f"got {raw!r}")
        if not items:
            raise SpecError("rows", "must not be empty")
        for name, ov, path in items:
            overrides = _overrides(ov, path)
            rows.append(Row(name or _row_name(overrides), overrides,
                            _apply(base, overrides, path)))
    else:
        rows.append(Row(BASE_ROW, (), base))
    names = [r.name for r in rows]
    for n in names:
        if not n or names.count(n) > 1:
            raise SpecError("rows", f"row names must be unique and non-empty, got {n!r} twice" if n
                            else "row names must be non-empty")
    return tuple(rows)


def _value(raw: Any, path: str) -> Value:
    if isinstance(raw, bool) or raw is None:
        raise SpecError(path, f"must be a number or {{uniform: [lo, hi]}}, got {raw!r}")
    if isinstance(raw, int | float):
        v = float(raw)
        if not math.isfinite(v):
            raise SpecError(path, f"must be finite, got {raw!r}")
        return v
    if isinstance(raw, Mapping):
        extra = set(raw) - {"uniform", "floor"}
        if extra or "uniform" not in raw:
            raise SpecError(path, f"a drawn value is {{uniform: [lo, hi], floor: f}}, got {dict(raw)!r}")
        u = raw["uniform"]
        if (not isinstance(u, list) or len(u) != 2
                or not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                           for x in u)):
            raise SpecError(f"{path}.uniform", f"must be [lo, hi], two finite numbers, got {u!r}")
        lo, hi = float(u[0]), float(u[1])
        if hi < lo:
            raise SpecError(f"{path}.uniform", f"must have lo <= hi, got [{lo:g}, {hi:g}]")
        floor = raw.get("floor")
        if floor is not None and (isinstance(floor, bool) or not isinstance(floor, int | float)
                                  or not math.isfinite(floor)):
            raise SpecError(f"{path}.floor", f"must be a finite number, got {floor!r}")
        return Uniform(lo, hi, None if floor is None else float(floor))
    raise SpecError(path, f"must be a number or {{uniform: [lo, hi]}}, got {raw!r}")


def _target(raw: Any, path: str, base: Config) -> tuple[Value, Value]:
    if raw == "area":  # the search area of the study's base configuration
        a = base.area
        return Uniform(a.north_min_m, a.north_max_m), Uniform(a.east_min_m, a.east_max_m)
    if isinstance(raw, list):
        if len(raw) != 2:
            raise SpecError(path, f"a fixed target is [north, east], got {raw!r}")
        return _value(raw[0], f"{path}[0]"), _value(raw[1], f"{path}[1]")
    if isinstance(raw, Mapping):
        extra = set(raw) - {"north", "east"}
        if extra or len(raw) != 2:
            raise SpecError(path, f"a target is {{north: v, east: v}}, got {dict(raw)!r}")
        return _value(raw["north"], f"{path}.north"), _value(raw["east"], f"{path}.east")
    raise SpecError(path, f"must be area, [north, east] or {{north: v, east: v}}, got {raw!r}")


def _draws(raw: Any, path: str) -> tuple[tuple[str, Value], ...]:
    if raw is None:
        return ()
    if not isinstance(raw, Mapping) or not raw:
        raise SpecError(path, "must be a non-empty mapping of config keys to a number or {uniform: [lo, hi]}")
    out = []
    for k, v in raw.items():
        if not isinstance(k, str) or not k:
            raise SpecError(f"{path}.{k}", "a config key is a dotted name")
        out.append((k, _value(v, f"{path}.{k}")))
    return tuple(out)


def _check_scenario_sets(sc: Scenario, rows: Sequence[Row], path: str) -> None:
    """Refuse a scenario whose overrides or draws a row's configuration would refuse, at every
    combination of the draws' extremes, with the path of the key."""
    drawn_keys = [k for k, _ in sc.draws]
    for k, v in sc.overrides:
        if isinstance(v, SameAs) and v.key not in drawn_keys:
            known = ", ".join(drawn_keys) or "it has none"
            raise SpecError(f"{path}.overrides.{k}.same_as",
                            f"must name one of the scenario's draws ({known}), got {v.key!r}")
        if k in drawn_keys:
            raise SpecError(f"{path}.overrides.{k}", "is drawn too (draws): give it in one place")
    if not sc.draws and not sc.overrides:
        return
    extremes = [v.extremes() if isinstance(v, Uniform) else (v,) for _, v in sc.draws]
    where = {k: f"{path}.overrides.{k}" for k, _ in sc.overrides}
    where.update({k: f"{path}.draws.{k}" for k in drawn_keys})
    for combo in itertools.product(*extremes):
        sets = sc.sets(tuple(zip(drawn_keys, combo, strict=True)))
        for row in rows:
            cfg = row.config
            for key, value in sets:
                try:
                    cfg = replace_path(cfg, key, value)
                except ConfigError as exc:
                    raise SpecError(where[key], f"{exc} (row {row.name})") from None


def _scenarios(raw: Any, base: Config, rows: Sequence[Row]) -> tuple[Scenario, ...]:
    if not isinstance(raw, list) or not raw:
        raise SpecError("scenarios", "must be a non-empty list of scenarios")
    out: list[Scenario] = []
    for k, sc in enumerate(raw):
        path = f"scenarios[{k}]"
        if not isinstance(sc, Mapping):
            raise SpecError(path, f"must be a mapping, got {sc!r}")
        for key in sc:
            if key not in _SCENARIO_KEYS:
                raise SpecError(f"{path}.{key}",
                                f"unknown key (known keys: {', '.join(sorted(_SCENARIO_KEYS))})")
        name = sc.get("name")
        if not isinstance(name, str) or not name:
            raise SpecError(f"{path}.name", f"must be a non-empty string, got {name!r}")
        if any(s.name == name for s in out):
            raise SpecError(f"{path}.name", f"scenario {name!r} is given twice")
        path = f"scenarios.{name}"
        if "target" not in sc:
            raise SpecError(f"{path}.target", "missing (area, [north, east] or {north: v, east: v})")
        north, east = _target(sc["target"], f"{path}.target", base)
        sigma = None if sc.get("sigma_m") is None else _value(sc["sigma_m"], f"{path}.sigma_m")
        if sigma is not None:
            values = sigma.extremes() if isinstance(sigma, Uniform) else (sigma,)
            for row in rows:
                for v in values:
                    try:
                        replace_path(row.config, "measurement.sigma_m", v)
                    except ConfigError as exc:
                        raise SpecError(f"{path}.sigma_m", f"{exc} (row {row.name})") from None
        n = sc.get("runs")
        figures = sc.get("figures", False)
        if not isinstance(figures, bool):
            raise SpecError(f"{path}.figures", f"must be true or false, got {figures!r}")
        n_runs = None if n is None else _check_int(n, f"{path}.runs", 1)
        beacons = _check_int(sc.get("beacons", 1), f"{path}.beacons", 1)
        if beacons > MAX_BEACONS:
            raise SpecError(f"{path}.beacons", f"must be <= {MAX_BEACONS} (beacon ids 0..9), got {beacons}")
        if beacons > 1 and figures:
            raise SpecError(f"{path}.figures", "the figures are drawn for one-beacon scenarios only")
        draws = _draws(sc.get("draws"), f"{path}.draws")
        ov = _overrides(sc.get("overrides"), f"{path}.overrides", same_as=True)
        scenario = Scenario(name, k, north, east, sigma, n_runs, figures, draws, ov, beacons=beacons)
        _check_scenario_sets(scenario, rows, path)
        partner = sc.get("paired_with")
        if partner is not None:
            mate = next((s for s in out if s.name == partner), None)
            if mate is None:
                raise SpecError(f"{path}.paired_with",
                                f"must name a scenario given before it, got {partner!r}")
            if (mate.north_m, mate.east_m, mate.sigma_m, mate.draws, mate.beacons) != \
                    (north, east, sigma, draws, beacons):
                raise SpecError(f"{path}.paired_with",
                                f"a scenario paired with {partner!r} flies its draws: "
                                "give it the same target, sigma_m and draws (and beacons)")
            scenario = replace(scenario, code=mate.code, paired_with=mate.name)
        out.append(scenario)
    if all(s.figures for s in out):
        raise SpecError("scenarios", "at least one scenario must be in the table (figures: false)")
    return tuple(out)
