"""The statistics of a batch, per scenario and row, and the table printed at its end.

Per row (:func:`summarize`): ``mean_tf_s`` averages t_f over *all* runs, a run that is not
localized counting as t_max (so it is a lower bound on the true mean if some runs fail;
``localized`` says how many did not). ``eloc20`` is the estimate's error at t = 20 s, or its
final error if the mission ended before 20 s. ``mean_bound_s`` is the mean of
:func:`~companion.study.bound.lower_bound_s`, an omniscient straight-line bound on t_f.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from companion.study.records import RunRecord

OUTLIER_M = 5.0
"""An e_loc(20 s) above this counts as a 20-second outlier (typically the mirror branch)."""

RESULT_KEYS: tuple[str, ...] = (
    "runs", "localized", "mean_tf_s", "median_tf_s", "mean_eloc_tf_m", "mean_eloc20_m",
    "median_eloc20_m", "eloc20_over_5m", "mean_bound_s",
)
"""The keys every row of ``results.json`` has (more follow them, see :func:`summarize`)."""


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def summarize(records: Iterable[RunRecord]) -> dict[str, Any]:
    """The statistics of one row (see the module docstring for what each averages)."""
    recs = list(records)
    if not recs:
        raise ValueError("no runs to summarize")
    tf = np.array([r.t_f_s for r in recs])
    loc = np.array([r.localized for r in recs])
    etf = np.array([r.eloc_tf_m for r in recs])
    e20 = np.array([r.eloc20_m for r in recs])
    bound = np.array([r.bound_s for r in recs])
    mean_tf = float(np.mean(tf))
    mean_bound = float(np.mean(bound))
    return {
        "runs": len(recs),
        "localized": int(np.sum(loc)),
        "mean_tf_s": mean_tf,
        "median_tf_s": float(np.median(tf)),
        "mean_eloc_tf_m": _finite_or_none(float(np.mean(etf))),
        "mean_eloc20_m": _finite_or_none(float(np.mean(e20))),
        "median_eloc20_m": _finite_or_none(float(np.median(e20))),
        "eloc20_over_5m": int(np.sum(e20 > OUTLIER_M)),
        "mean_bound_s": mean_bound,
        "ratio_mean_tf_over_bound": _finite_or_none(mean_tf / mean_bound) if mean_bound > 0 else None,
        "mean_tf_localized_s": _finite_or_none(float(np.mean(tf[loc]))) if loc.any() else None,
        "max_tf_s": float(np.max(tf)),
        "median_eloc_tf_m": _finite_or_none(float(np.median(etf))),
        "max_eloc_tf_m": _finite_or_none(float(np.max(etf))),
        "max_eloc20_m": _finite_or_none(float(np.max(e20))),
        "replans": int(sum(r.replans for r in recs)),
        "planner_failures": int(sum(r.planner_failures for r in recs)),
        "errors": int(sum(bool(r.error) for r in recs)),
        "not_localized_runs": [r.index for r in recs if not r.localized],
        "eloc20_over_5m_runs": [r.index for r in recs if r.eloc20_m > OUTLIER_M],
    }


def summarize_all(records: Iterable[RunRecord]) -> dict[str, dict[str, dict[str, Any]]]:
    """``{scenario: {row: summarize(its runs)}}``, names in sorted order (``results.json``)."""
    groups: dict[str, dict[str, list[RunRecord]]] = {}
    for r in records:
        groups.setdefault(r.scenario, {}).setdefault(r.variant, []).append(r)
    return {s: {v: summarize(groups[s][v]) for v in sorted(groups[s])} for s in sorted(groups)}


def fmt(x: Any, digits: int = 1) -> str:
    """A number for a table; n/a for None or non-finite."""
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


def format_rows(order: Sequence[tuple[str, str]], results: dict[str, dict[str, dict[str, Any]]]) -> str:
    """The table of a study: one line per (scenario, row) in ``order``, aligned columns."""
    cols = ("scenario", "row", "runs", "localized", "errors", "mean t_f [s]", "median t_f", "e_loc(t_f) [m]",
            "mean e_loc(20) [m]", "median e_loc(20)", "e_loc(20)>5m", "bound [s]", "t_f/bound")
    lines: list[list[str]] = [list(cols)]
    for s, v in order:
        row = results.get(s, {}).get(v)
        if row is None:
            continue
        lines.append([s, v, str(row["runs"]), f"{row['localized']}/{row['runs']}", str(row["errors"]),
                      f"{row['mean_tf_s']:.1f}", f"{row['median_tf_s']:.1f}", fmt(row["mean_eloc_tf_m"], 2),
                      fmt(row["mean_eloc20_m"], 2), fmt(row["median_eloc20_m"], 2),
                      str(row["eloc20_over_5m"]), f"{row['mean_bound_s']:.1f}",
                      fmt(row["ratio_mean_tf_over_bound"], 2)])
    widths = [max(len(r[i]) for r in lines) for i in range(len(cols))]
    text = []
    for k, r in enumerate(lines):
        text.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w)
                              for i, (c, w) in enumerate(zip(r, widths, strict=True))).rstrip())
        if k == 0:
            text.append("  ".join("-" * w for w in widths))
    return "\n".join(text)


OUTSIDE_TOLERANCE_M = 1e-3
"""An estimate counts as outside the area + margin when it is beyond it by more than this (an
estimate held on the boundary by the area prior is inside)."""

RSS_RESULT_KEYS: tuple[str, ...] = (
    "runs", "localized", "within_rt", "mean_tf_s", "median_tf_s", "p90_tf_s", "mean_eloc_tf_m",
    "max_eloc_tf_m", "error_over_3sigma", "outside_area", "mean_bound_s",
)
"""The keys every row of an ``rss`` table's ``results.json`` has (more follow them)."""


def summarize_rss(records: Iterable[RunRecord], radius_m: Callable[[RunRecord], float]) -> dict[str, Any]:
    """The statistics of one row of the RSS study (``table: rss``).

    ``mean_tf_s`` and its percentiles count a run that is not localized as t_max; ``within_rt``:
    runs whose final estimate is within r_t (``radius_m`` of the run) of the truth;
    ``error_over_3sigma``: runs whose final error exceeds 3 times the reported 1-sigma (a run
    without an estimate counts); ``outside_area``: runs with any estimate beyond the search area
    plus ``estimator.area_margin_m``; ``mean_bound_s``: the mean of the runs' information
    bounds (:func:`~companion.study.bound.rss_bound_s`).
    """
    recs = list(records)
    if not recs:
        raise ValueError("no runs to summarize")
    tf = np.array([r.t_f_s for r in recs])
    loc = np.array([r.localized for r in recs])
    etf = np.array([r.eloc_tf_m for r in recs])
    sig = np.array([r.estimate_sigma_m for r in recs])
    bound = np.array([r.bound_s for r in recs])
    radius = np.array([radius_m(r) for r in recs])
    within = np.isfinite(etf) & (etf <= radius)
    over3 = ~(np.isfinite(etf) & np.isfinite(sig)) | (etf > 3.0 * sig)
    outside = np.array([r.outside_area_m > OUTSIDE_TOLERANCE_M for r in recs])  # NaN (not recorded): no
    mean_tf, mean_bound = float(np.mean(tf)), float(np.mean(bound))
    return {
        "runs": len(recs),
        "localized": int(np.sum(loc)),
        "within_rt": int(np.sum(within)),
        "mean_tf_s": mean_tf,
        "median_tf_s": float(np.median(tf)),
        "p90_tf_s": float(np.percentile(tf, 90)),
        "mean_eloc_tf_m": _finite_or_none(float(np.mean(etf))),
        "max_eloc_tf_m": _finite_or_none(float(np.max(etf))),
        "error_over_3sigma": int(np.sum(over3)),
        "outside_area": int(np.sum(outside)),
        "mean_bound_s": mean_bound,
        "ratio_mean_tf_over_bound": _finite_or_none(mean_tf / mean_bound) if mean_bound > 0 else None,
        "max_tf_s": float(np.max(tf)),
        "median_eloc_tf_m": _finite_or_none(float(np.median(etf))),
        "replans": int(sum(r.replans for r in recs)),
        "planner_failures": int(sum(r.planner_failures for r in recs)),
        "errors": int(sum(bool(r.error) for r in recs)),
        "not_localized_runs": [r.index for r in recs if not r.localized],
        "not_within_rt_runs": [r.index for r, w in zip(recs, within, strict=True) if not w],
        "error_over_3sigma_runs": [r.index for r, o in zip(recs, over3, strict=True) if o],
        "outside_area_runs": [r.index for r, o in zip(recs, outside, strict=True) if o],
    }


Results = dict[str, dict[str, dict[str, Any]]]


def summarize_table(table: str, records: Iterable[RunRecord],
                    radius_m: Callable[[RunRecord], float] | None = None) -> Results:
    """``{scenario: {row: statistics}}`` of a study's table (``default``: :func:`summarize`,
    ``rss``: :func:`summarize_rss` with the runs' r_t), names in sorted order."""
    if table == "default":
        return summarize_all(records)
    if radius_m is None:
        raise ValueError("the rss table needs each run's r_t")
    groups: dict[str, dict[str, list[RunRecord]]] = {}
    for r in records:
        groups.setdefault(r.scenario, {}).setdefault(r.variant, []).append(r)
    return {s: {v: summarize_rss(groups[s][v], radius_m) for v in sorted(groups[s])} for s in sorted(groups)}


def format_rss_rows(order: Sequence[tuple[str, str]], results: dict[str, dict[str, dict[str, Any]]]) -> str:
    """The table of an ``rss`` study: one line per (scenario, row) in ``order``."""
    cols = ("scenario", "row", "runs", "localized", "within r_t", "errors", "mean t_f [s]", "median t_f",
            "p90 t_f", "mean e_loc(t_f) [m]", "max e_loc", "err>3sigma", "outside area", "bound [s]",
            "t_f/bound")
    lines: list[list[str]] = [list(cols)]
    for s, v in order:
        row = results.get(s, {}).get(v)
        if row is None:
            continue
        lines.append([s, v, str(row["runs"]), f"{row['localized']}/{row['runs']}",
                      f"{row['within_rt']}/{row['runs']}", str(row["errors"]), f"{row['mean_tf_s']:.1f}",
                      f"{row['median_tf_s']:.1f}", f"{row['p90_tf_s']:.1f}", fmt(row["mean_eloc_tf_m"], 2),
                      fmt(row["max_eloc_tf_m"], 2), str(row["error_over_3sigma"]), str(row["outside_area"]),
                      f"{row['mean_bound_s']:.1f}", fmt(row["ratio_mean_tf_over_bound"], 2)])
    return _align(lines)


def _align(lines: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in lines) for i in range(len(lines[0]))]
    text = []
    for k, r in enumerate(lines):
        text.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w)
                              for i, (c, w) in enumerate(zip(r, widths, strict=True))).rstrip())
        if k == 0:
            text.append("  ".join("-" * w for w in widths))
    return "\n".join(text)
