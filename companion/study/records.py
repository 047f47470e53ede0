"""The values a batch produces: one record per run, its timing, and their JSON forms.

A :class:`RunRecord` is a row of ``runs.csv`` and holds only what the seed determines; the
wall-clock figures of the same run are a :class:`RunTiming`, kept apart so that the CSV is
byte-identical from one batch to the next. Both travel through the results file of a batch
(``runs.jsonl``) as JSON, where a non-finite float is written as ``null`` (JSON has no NaN)
and read back as NaN; every other float round-trips exactly (``repr``).
"""

from __future__ import annotations

import math
import typing
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from companion.maths.density import AxisDensity, Density2D
from companion.study.figures import FigureRun


@dataclass(frozen=True, slots=True)
class RunRecord:
    """The outcome of one run: a row of ``runs.csv``. Deterministic (no wall-clock values).

    ``variant`` is the name of the study's row that flew the run (``fim``/``nofim`` in the
    paper's study); the column keeps the paper's name so that ``runs.csv`` keeps its header.
    """

    scenario: str
    variant: str
    index: int
    target_north_m: float
    target_east_m: float
    sigma_m: float
    sim_seed: int
    localized: bool
    t_f_s: float
    eloc_tf_m: float
    eloc20_m: float
    bound_s: float
    estimate_north_m: float
    estimate_east_m: float
    estimate_sigma_m: float
    replans: int
    planner_failures: int
    ipopt_iterations: int
    error: str = ""
    beacons: int = 1
    """Beacons searched for; with more than one, ``localized`` is "all localized", ``t_f_s`` the
    time the last one was, ``eloc_tf_m`` the largest error of the final estimates, the target
    and the estimate beacon 0's, ``eloc20_m`` NaN, and ``first_s`` when the first was localized."""
    first_s: float | None = None  # None: one beacon, or none localized (not NaN: records compare equal)
    outside_area_m: float = math.nan  # farthest any estimate was beyond the area + its margin (0: never)
    draws: tuple[tuple[str, float], ...] = ()  # the run's draws of config keys (its scenario's ``draws``)


@dataclass(frozen=True, slots=True)
class RunTiming:
    """Wall-clock figures of one run (kept apart: they differ from one batch to the next)."""

    scenario: str
    variant: str
    index: int
    wall_s: float
    solve_times_s: tuple[float, ...]


_RECORD_FLOATS = frozenset(k for k, t in typing.get_type_hints(RunRecord).items() if t is float)
_OPTIONAL = frozenset({"outside_area_m", "draws"})  # absent from the results files of older batches
MULTI_FIELDS = ("beacons", "first_s")
"""The fields of a multi-beacon run, left out of the JSON and CSV forms of a one-beacon record
(one-beacon batches write what they wrote before)."""

BASE_COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(RunRecord)
                                      if f.name not in _OPTIONAL and f.name not in MULTI_FIELDS)
"""The columns of ``runs.csv`` of a one-beacon study with the default table (the paper's runs.csv)."""


def csv_columns(table: str, records: Sequence[RunRecord]) -> tuple[str, ...]:
    """The columns of ``runs.csv``: :data:`BASE_COLUMNS`, the multi-beacon fields when a record has
    several beacons, and for the ``rss`` table ``outside_area_m`` and one column per drawn config
    key (in the order first seen)."""
    base = BASE_COLUMNS + (MULTI_FIELDS if any(r.beacons != 1 for r in records) else ())
    if table == "default":
        return base
    keys: dict[str, None] = {}
    for r in records:
        keys.update((k, None) for k, _ in r.draws)
    return base + ("outside_area_m", *keys)


def csv_row(r: RunRecord, columns: Sequence[str]) -> dict[str, Any]:
    """A record as a ``runs.csv`` line: floats as ``repr`` (exact), a draw under its key."""
    values = {f.name: getattr(r, f.name) for f in fields(RunRecord)}
    values.update(r.draws)
    return {c: (repr(v) if isinstance(v, float) else v) for c, v in ((c, values.get(c, "")) for c in columns)}


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _nan_if_none(x: float | None) -> float:
    return math.nan if x is None else float(x)


def record_to_json(r: RunRecord) -> dict[str, Any]:
    d = asdict(r)
    if r.beacons == 1:
        for k in MULTI_FIELDS:
            d.pop(k)
    out = {k: (_finite_or_none(v) if k in _RECORD_FLOATS else v) for k, v in d.items()}
    out["draws"] = [[k, v] for k, v in r.draws]
    return out


def record_from_json(d: dict[str, Any]) -> RunRecord:
    names = {f.name for f in fields(RunRecord)}
    if not names - _OPTIONAL - set(MULTI_FIELDS) <= set(d) <= names:
        raise ValueError(f"a run record has the keys {', '.join(sorted(names))}, got {', '.join(sorted(d))}")
    values: dict[str, Any] = {k: (_nan_if_none(v) if k in _RECORD_FLOATS else v) for k, v in d.items()}
    if "draws" in values:
        values["draws"] = tuple((str(k), float(v)) for k, v in values["draws"])
    return RunRecord(**values)


def timing_to_json(t: RunTiming) -> dict[str, Any]:
    return {"wall_s": t.wall_s, "solve_times_s": list(t.solve_times_s)}


def timing_from_json(rec: RunRecord, d: dict[str, Any]) -> RunTiming:
    return RunTiming(rec.scenario, rec.variant, rec.index, float(d["wall_s"]),
                     tuple(float(x) for x in d["solve_times_s"]))


def _array_to_json(a: Any) -> Any:
    """An array as nested lists, NaN as null."""
    x = np.asarray(a, dtype=float)
    if x.ndim == 0:
        return _finite_or_none(float(x))
    return [_array_to_json(v) for v in x]


def _array_from_json(v: Any) -> np.ndarray:
    return np.array(v, dtype=float)  # None -> NaN


def _axis_to_json(d: AxisDensity) -> dict[str, Any]:
    return {"lo_m": d.lo_m, "hi_m": d.hi_m, "cdf_cp": _array_to_json(d.cdf_cp),
            "pdf_cp": _array_to_json(d.pdf_cp)}


def _axis_from_json(d: dict[str, Any]) -> AxisDensity:
    return AxisDensity(float(d["lo_m"]), float(d["hi_m"]), _array_from_json(d["cdf_cp"]),
                       _array_from_json(d["pdf_cp"]))


def figure_to_json(f: FigureRun) -> dict[str, Any]:
    """The time series of a figure run (the figures are drawn from them, also after a resume)."""
    dens = f.last_density
    return {
        "variant": f.variant, "target_ne_m": list(f.target_ne_m), "sigma_m": f.sigma_m,
        "localized": f.localized, "t_f_s": f.t_f_s, "times_s": _array_to_json(f.times_s),
        "path_ne_m": _array_to_json(f.path_ne_m), "estimates_ne_m": _array_to_json(f.estimates_ne_m),
        "errors_m": _array_to_json(f.errors_m),
        "last_density": None if dens is None else {
            "north": _axis_to_json(dens.north), "east": _axis_to_json(dens.east),
            "n_estimates": dens.n_estimates, "order": dens.order},
        "last_replan_s": _finite_or_none(f.last_replan_s),
    }


def figure_from_json(d: dict[str, Any]) -> FigureRun:
    dens = d["last_density"]
    n, e = d["target_ne_m"]
    return FigureRun(
        d["variant"], (float(n), float(e)), float(d["sigma_m"]), bool(d["localized"]), float(d["t_f_s"]),
        _array_from_json(d["times_s"]), _array_from_json(d["path_ne_m"]).reshape(-1, 2),
        _array_from_json(d["estimates_ne_m"]).reshape(-1, 2), _array_from_json(d["errors_m"]),
        None if dens is None else Density2D(_axis_from_json(dens["north"]), _axis_from_json(dens["east"]),
                                            int(dens["n_estimates"]), int(dens["order"])),
        _nan_if_none(d["last_replan_s"]))
