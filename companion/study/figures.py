"""The paper's three figures for one with/without-FIM pair of runs (PNG, matplotlib Agg).

Fig. 1 path of the vehicle, Fig. 2 estimation error against time, Fig. 3 CDF (top row) and
PDF (bottom row) of x and y at the last replan with the true target as a red vertical line.
As in the paper, x is north and y is east; with FIM is drawn in blue, without in cyan. The
runs of any other study's rows are drawn the same way, one colour per row.

Also :func:`plot_tf_by_row`, the t_f of every run of a study per row, a box per row, and
:func:`plot_tf_vs_bound`, t_f against each run's bound (the RSS study's information bound).

matplotlib is imported inside the functions (Agg backend), so importing this module costs
nothing and no math module ever pulls matplotlib in.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from companion.maths.bernstein import FloatArray
    from companion.maths.density import Density2D

COLORS = {"fim": "tab:blue", "nofim": "darkturquoise"}
LABELS = {"fim": "with FIM", "nofim": "w/o FIM"}
FIGURE_FILES = ("fig1_path.png", "fig2_error.png", "fig3_cdf_pdf.png")


@dataclass(frozen=True, slots=True)
class FigureRun:
    """What the figures draw of one run: its outcome and its time series."""

    variant: str  # "fim" or "nofim": the colour and the label
    target_ne_m: tuple[float, float]
    sigma_m: float
    localized: bool
    t_f_s: float
    times_s: FloatArray
    path_ne_m: FloatArray  # (n, 2), one row per time
    estimates_ne_m: FloatArray  # (n, 2), NaN rows before the first estimate
    errors_m: FloatArray
    last_density: Density2D | None  # the density of the last replan (Fig. 3)
    last_replan_s: float


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_CYCLE = ("tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
          "tab:olive")


def _order(pair: Mapping[str, FigureRun]) -> list[tuple[str, FigureRun]]:
    """The paper's rows first (with FIM, then without), the others in their given order."""
    return [(v, pair[v]) for v in ("fim", "nofim") if v in pair] + [
        (v, r) for v, r in pair.items() if v not in ("fim", "nofim")]


def _color(pair: Mapping[str, FigureRun], v: str) -> str:
    if v in COLORS:
        return COLORS[v]
    others = [k for k in pair if k not in COLORS]
    return _CYCLE[others.index(v) % len(_CYCLE)]


def _label(v: str) -> str:
    return LABELS.get(v, v)


def _outcome(r: FigureRun) -> str:
    return f"localized at {r.t_f_s:.1f} s" if r.localized else f"not localized by {r.t_f_s:.0f} s"


def plot_paths(pair: Mapping[str, FigureRun], path: Path, area: tuple[float, float, float, float]
               | None = None) -> Path:
    """Fig. 1: the path of each run, its start, its final estimate, the true target."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 6.0), constrained_layout=True)
    try:
        target = None
        for v, r in _order(pair):
            p = np.asarray(r.path_ne_m)
            ax.plot(p[:, 0], p[:, 1], color=_color(pair, v), lw=1.6, label=f"{_label(v)} ({_outcome(r)})")
            est = np.asarray(r.estimates_ne_m)[-1]
            if np.all(np.isfinite(est)):
                ax.plot(est[0], est[1], marker="x", color=_color(pair, v), ms=10, mew=2, ls="none", zorder=5,
                        label=f"final estimate, {_label(v)}")
            target = r.target_ne_m
        first = _order(pair)[0][1]
        start = np.asarray(first.path_ne_m)[0]
        ax.plot(start[0], start[1], marker="o", color="k", ms=7, ls="none", label="start")
        if target is not None:
            ax.plot(target[0], target[1], marker="*", color="red", ms=14, ls="none", alpha=0.8,
                    zorder=4, label="true target")
        ax.set_xlabel("x = north [m]")
        ax.set_ylabel("y = east [m]")
        pts = np.vstack([np.asarray(r.path_ne_m) for _, r in _order(pair)]
                        + ([np.asarray([target])] if target is not None else []))
        centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
        half = float(np.max(pts.max(axis=0) - pts.min(axis=0))) / 2 + 5.0  # square view, 5 m margin
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal", adjustable="box")
        if area is not None:
            n0, n1, e0, e1 = area
            x0, x1, y0, y1 = centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half
            if any(x0 < x < x1 for x in (n0, n1)) or any(y0 < y < y1 for y in (e0, e1)):  # an edge in view
                ax.plot([n0, n1, n1, n0, n0], [e0, e0, e1, e1, e0], color="0.6", lw=0.8, ls="--",
                        label="search area boundary")
        ax.grid(True, alpha=0.3)
        tn, te = first.target_ne_m
        ax.set_title(f"Path of the vehicle (target at ({tn:g}, {te:g}) m, sigma = {first.sigma_m:.2f} m)",
                     fontsize=10)
        ax.legend(loc="best", fontsize=8)
        fig.savefig(path, dpi=150)
    finally:
        plt.close(fig)
    return path


def plot_errors(pair: Mapping[str, FigureRun], path: Path) -> Path:
    """Fig. 2: e_loc(t) = ||p* - p_hat(t)|| against time, log scale."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    try:
        for v, r in _order(pair):
            t = np.asarray(r.times_s)
            e = np.asarray(r.errors_m)
            ok = np.isfinite(e) & (e > 0)
            ax.semilogy(t[ok], e[ok], color=_color(pair, v), lw=1.4, label=f"{_label(v)} ({_outcome(r)})")
        ax.axvline(20.0, color="0.4", ls=":", lw=1.0, label="t = 20 s")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(r"estimation error $e_{loc}(t)$ [m]")
        ax.set_title("Estimation error over time", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        fig.savefig(path, dpi=150)
    finally:
        plt.close(fig)
    return path


def plot_densities(pair: Mapping[str, FigureRun], path: Path) -> Path:
    """Fig. 3: CDF (top) and PDF (bottom) of x and y at the last replan; true target in red."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(8.0, 6.0), constrained_layout=True)
    try:
        target = None
        for v, r in _order(pair):
            d = r.last_density
            if d is None:
                continue
            target = r.target_ne_m
            for col, (ax_d, name) in enumerate(((d.north, "x = north"), (d.east, "y = east"))):
                z = np.linspace(ax_d.lo_m, ax_d.hi_m, 800)
                lab = f"{_label(v)} (n = {d.n_estimates}, order {d.order}, t = {r.last_replan_s:.0f} s)"
                axes[0, col].plot(z, ax_d.cdf(z), color=_color(pair, v), lw=1.4, label=lab)
                axes[1, col].plot(z, ax_d.pdf(z), color=_color(pair, v), lw=1.4, label=lab)
                axes[0, col].set_ylabel(f"CDF of {name.split()[0]} [-]")
                axes[1, col].set_ylabel(f"PDF of {name.split()[0]} [1/m]")
                axes[1, col].set_xlabel(f"{name} [m]")
                axes[0, col].set_xlabel(f"{name} [m]")
        for col in range(2):
            for row in range(2):
                ax = axes[row, col]
                if target is not None:
                    ax.axvline(target[col], color="red", lw=1.2, label="true target")
                ax.grid(True, alpha=0.3)
        handles, labels = axes[1, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize=8)
        fig.suptitle("Bernstein CDF (top) and PDF (bottom) of the target position at the last replan",
                     fontsize=10)
        fig.savefig(path, dpi=150)
    finally:
        plt.close(fig)
    return path


def write_figures(pair: Mapping[str, FigureRun], out_dir: Path,
                  area: tuple[float, float, float, float] | None = None) -> list[Path]:
    """The three figures into ``out_dir``; returns their paths."""
    if not pair:
        raise ValueError("no runs to plot")
    out_dir.mkdir(parents=True, exist_ok=True)
    f1, f2, f3 = (out_dir / name for name in FIGURE_FILES)
    return [plot_paths(pair, f1, area), plot_errors(pair, f2), plot_densities(pair, f3)]


def plot_tf_by_row(records: Sequence[Any], rows: Sequence[str], scenarios: Sequence[str], path: Path) -> Path:
    """t_f of every run, a box per row, a panel per scenario (runs not localized count as t_max)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(scenarios), figsize=(max(4.0, 1.2 * len(rows)) * len(scenarios), 4.2),
                             squeeze=False, constrained_layout=True)
    try:
        for ax, s in zip(axes[0], scenarios, strict=True):
            data = [[r.t_f_s for r in records if r.scenario == s and r.variant == v] for v in rows]
            ax.boxplot(data, showmeans=True)
            ax.set_xticks(range(1, len(rows) + 1), [v.replace(" ", "\n") for v in rows], fontsize=7)
            ax.set_title(f"scenario {s}", fontsize=10)
            ax.set_ylabel("t_f [s]")
            ax.grid(True, axis="y", alpha=0.3)
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)
    return path


def plot_tf_vs_bound(records: Sequence[Any], rows: Sequence[str], scenarios: Sequence[str],
                     path: Path) -> Path:
    """t_f of every run against its bound, a panel per scenario, a colour per row; the diagonal
    t_f = bound, and the runs not localized (at t_max) as crosses."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(scenarios), figsize=(4.6 * len(scenarios), 4.4), squeeze=False,
                             constrained_layout=True)
    try:
        top = max([1.0] + [max(r.t_f_s, r.bound_s) for r in records if np.isfinite(r.bound_s)])
        for ax, s in zip(axes[0], scenarios, strict=True):
            for k, v in enumerate(rows):
                rs = [r for r in records if r.scenario == s and r.variant == v]
                color = _CYCLE[k % len(_CYCLE)]
                ok = [r for r in rs if r.localized]
                bad = [r for r in rs if not r.localized]
                if ok:
                    ax.scatter([r.bound_s for r in ok], [r.t_f_s for r in ok], s=14, color=color, label=v)
                if bad:
                    ax.scatter([r.bound_s for r in bad], [r.t_f_s for r in bad], s=24, marker="x",
                               color=color, label=f"{v}: not localized")
            ax.plot([0.0, top], [0.0, top], color="k", lw=0.8, ls="--", label="t_f = bound")
            ax.set_xlim(0.0, 1.05 * top)
            ax.set_ylim(0.0, 1.05 * top)
            ax.set_xlabel("information bound [s]")
            ax.set_ylabel("t_f [s]")
            ax.set_title(f"scenario {s}", fontsize=10)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)
    return path
