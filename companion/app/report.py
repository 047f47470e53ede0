"""Mission summary JSON and plot (path, estimates, error against time).

matplotlib is imported lazily (Agg backend), so nothing else pays for it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.app.mission import MissionResult
from companion.app.supervisor import Event
from companion.config import Config


def _stats_ms(values_s: list[float]) -> dict[str, float] | None:
    if not values_s:
        return None
    a = np.asarray(values_s) * 1e3
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(np.max(a))}


def build_report(res: MissionResult, cfg: Config, *, truth_ne_m: tuple[float, float] | None = None,
                 lat_lon: tuple[float | None, float | None] = (None, None),
                 truths: list[tuple[float, float]] | None = None) -> dict[str, Any]:
    """The machine-readable summary (``report.json``). ``truths``: every beacon's true position
    by id, when known (the demo); ``truth_ne_m`` is beacon 0's."""
    est = res.estimate
    estimate: dict[str, Any] | None = None
    error = None
    if est is not None:
        estimate = {"north_m": est.north_m, "east_m": est.east_m, "sigma_m": est.sigma_m,
                    "lat": lat_lon[0], "lon": lat_lon[1], "ambiguous": est.ambiguous,
                    "n_measurements": est.n_measurements}
        if truth_ne_m is not None:
            error = math.hypot(est.north_m - truth_ne_m[0], est.east_m - truth_ne_m[1])
    start = search_start_s(res)
    return {
        "localized": res.localized,
        "time_to_localize_s": res.time_to_localize_s,  # from the search's start
        "search_start_s": start,  # mission time, the status line's t
        "localized_at_s": (None if res.time_to_localize_s is None or start is None
                           else start + res.time_to_localize_s),  # mission time
        "estimate_error_m": error,
        "estimate": estimate,
        "truth": None if truth_ne_m is None else {"north_m": truth_ne_m[0], "east_m": truth_ne_m[1]},
        "flavour": res.flavour,
        "final_state": res.final_state,
        "reason": res.reason,
        "stopped_by": res.stopped_by,
        "causes": res.causes,
        "origin_lla": res.origin_lla,
        "counters": vars(res.counters),
        "solve_time_ms": _stats_ms(res.solve_times_s),
        "link": res.endpoint_stats,
        "transitions": [{"t_s": round(t.time_s, 3), "from": t.old.value, "event": t.event.value,
                         "to": t.new.value, "reason": t.reason} for t in res.transitions],
        "termination": {"radius_m": cfg.termination.radius_m, "max_sigma_m": cfg.termination.max_sigma_m,
                        "max_time_s": cfg.termination.max_time_s},
        "log_dir": str(res.log_dir),
        "beacons": _beacons(res, truths if truths is not None else
                            ([truth_ne_m] if truth_ne_m is not None else [])),
    }


def _beacons(res: MissionResult, truths: list[tuple[float, float]]) -> list[dict[str, Any]]:
    """Each beacon's outcome with ``error_m`` (None when its truth or estimate is not known)."""
    out = []
    for b in res.beacons:
        est, i = b["estimate"], b["id"]
        err = None
        if est is not None and 0 <= i < len(truths):
            err = math.hypot(est["north_m"] - truths[i][0], est["east_m"] - truths[i][1])
        out.append({**b, "error_m": err})
    return out


def write_report(report: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2, allow_nan=False, default=_jsonable) + "\n", encoding="utf-8")


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def search_start_s(res: MissionResult) -> float | None:
    """Mission time at which the search started (the supervisor's first ENGAGED), or None."""
    for t in res.transitions:
        if t.event is Event.ENGAGED:
            return t.time_s
    return None


def plot_mission(res: MissionResult, cfg: Config, path: Path, *,
                 truth_ne_m: tuple[float, float] | None = None,
                 truths: list[tuple[float, float]] | None = None) -> bool:
    """Path and estimates in the (east, north) plane, and estimate error and 1-sigma against
    mission time (the status line's and report.json's clock), with the search's start, the
    localization and the stopping thresholds (r_t, the 1-sigma bound) drawn. Nothing is written
    (False) when the mission flew no path and made no estimate: an empty plot says nothing."""
    if not res.path and not res.estimates:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5.5))
    a = cfg.area
    ax1.add_patch(plt.Rectangle((a.east_min_m, a.north_min_m), a.east_max_m - a.east_min_m,
                                a.north_max_m - a.north_min_m, fill=False, ls="--", color="0.6",
                                label="search area"))
    for o in a.obstacles:
        ax1.add_patch(plt.Circle((o.east_m, o.north_m), o.radius_m, color="0.4", alpha=0.5))
    if res.path:
        p = np.array(res.path)
        ax1.plot(p[:, 2], p[:, 1], "-", color="tab:blue", lw=1.5, label="vehicle path")
        ax1.plot(p[0, 2], p[0, 1], "o", color="tab:blue", label="start")
    if res.estimates:
        e = np.array(res.estimates)
        ax1.plot(e[:, 2], e[:, 1], ".", color="tab:orange", ms=3, alpha=0.6, label="estimates")
        ax1.plot(e[-1, 2], e[-1, 1], "x", color="tab:orange", ms=10, mew=2, label="final estimate")
    if len(res.beacon_estimates) > 1 or (truths is not None and len(truths) > 1):
        _plot_beacons(ax1, res, truths or [])
    elif truth_ne_m is not None:
        ax1.plot(truth_ne_m[1], truth_ne_m[0], "*", color="red", ms=14, label="true target")
    ax1.set_xlabel("east [m]")
    ax1.set_ylabel("north [m]")
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.grid(True, alpha=0.3)
    ax1.legend(loc="best", fontsize=8)
    start = search_start_s(res)
    state = "localized" if res.localized else f"not localized ({res.reason})"
    tt = ""
    if res.time_to_localize_s is not None and start is not None:
        tt = f" at t = {start + res.time_to_localize_s:.1f} s, {res.time_to_localize_s:.1f} s into the search"
    ax1.set_title(f"Mission: {state}{tt}", fontsize=10)
    if res.estimates:
        e = np.array(res.estimates)
        t = e[:, 0]
        ax2.semilogy(t, np.maximum(e[:, 3], 1e-3), color="tab:orange", label="estimate 1-sigma")
        if len(res.beacon_estimates) > 1 and truths:
            for i, rows in sorted(res.beacon_estimates.items()):
                if i < len(truths):
                    b = np.array(rows)
                    ax2.semilogy(b[:, 0], np.maximum(np.hypot(b[:, 1] - truths[i][0],
                                                                       b[:, 2] - truths[i][1]), 1e-3),
                                 lw=1, label=f"beacon {i} error")
        elif truth_ne_m is not None:
            err = np.hypot(e[:, 1] - truth_ne_m[0], e[:, 2] - truth_ne_m[1])
            ax2.semilogy(t, np.maximum(err, 1e-3), color="tab:red", label="estimate error")
        ax2.axhline(cfg.termination.max_sigma_m, color="tab:orange", ls="--", lw=1,
                    label=f"1-sigma bound to stop ({cfg.termination.max_sigma_m:g} m)")
        ax2.axhline(cfg.termination.radius_m, color="0.5", ls=":",
                    label=f"r_t, distance to stop ({cfg.termination.radius_m:g} m)")
    if start is not None:
        ax2.axvline(start, color="tab:green", lw=1, label=f"search starts (t = {start:.1f} s)")
        if res.time_to_localize_s is not None:
            ax2.axvline(start + res.time_to_localize_s, color="tab:green", ls="--", lw=1, label="localized")
    ax2.set_xlabel("mission time [s]")
    ax2.set_ylabel("metres")
    ax2.grid(True, which="both", alpha=0.3)
    if res.estimates or start is not None:
        ax2.legend(loc="best", fontsize=8)
    if not res.estimates:
        ax2.text(0.5, 0.5, "no estimate", transform=ax2.transAxes, ha="center", va="center", color="0.4")
    ax2.set_title("Estimate error and uncertainty", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _plot_beacons(ax: Any, res: MissionResult, truths: list[tuple[float, float]]) -> None:
    """Several beacons: each one's final estimate (x, with its id; filled when localized) and
    its true position (star) when known."""
    found = {b["id"]: b["localized"] for b in res.beacons}
    for i, rows in sorted(res.beacon_estimates.items()):
        e = np.array(rows)
        ax.plot(e[-1, 2], e[-1, 1], "P" if found.get(i) else "x", color="tab:green", ms=10, mew=2)
        ax.annotate(f"{i}" + ("" if found.get(i) else " (not localized)"), (e[-1, 2], e[-1, 1]),
                    textcoords="offset points", xytext=(6, 6), fontsize=8, color="tab:green")
    for tn, te in truths:
        ax.plot(te, tn, "*", color="red", ms=12)
    ax.plot([], [], "P", color="tab:green", label="beacon estimates (localized)")
    if truths:
        ax.plot([], [], "*", color="red", label="true beacons")
