"""The paper's Table I beside ours, and the claims our numbers are checked against.

The statistics of each row are the engine's (:mod:`companion.study.summary`, re-exported here).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from companion.study.paper.design import SCENARIOS, VARIANTS
from companion.study.paper.records import PaperOutcome
from companion.study.summary import OUTLIER_M, RESULT_KEYS, fmt, summarize, summarize_all


@dataclass(frozen=True, slots=True)
class PaperRow:
    """One row of the paper's Table I, as printed there."""

    sigma: str
    tf_s: float
    eloc_tf: str
    eloc20_m: float


PAPER_TABLE: dict[tuple[str, str], PaperRow] = {
    ("A", "nofim"): PaperRow("0.1", 237.0, "<1", 21.7),
    ("A", "fim"): PaperRow("0.1", 197.0, "<1", 2.7),
    ("B", "nofim"): PaperRow("U(0,1)", 286.8, "<1", 57.8),
    ("B", "fim"): PaperRow("U(0,1)", 212.7, "<1", 4.9),
}
"""Tabasso & Cichella, Table I (25 runs per row). Printed beside ours, never used as ours."""

def check_claims(results: dict[str, dict[str, dict[str, Any]]]) -> list[tuple[str, bool]]:
    """What the default planner must show in the numbers, each claim with its verdict.

    The thresholds are the default planner's; ``--faithful`` (the paper's cost as written) is
    not held to them.
    """
    return [(claim, ok) for claim, ok, _tie in _claims(results)]


def claim_verdicts(results: dict[str, dict[str, dict[str, Any]]]) -> list[tuple[str, str]]:
    """:func:`check_claims` for people: each claim with "holds", "does not hold", or "tie" for a
    comparison ("with FIM beats without") whose two sides are equal."""
    return [(claim, "tie" if tie else "holds" if ok else "does not hold")
            for claim, ok, tie in _claims(results)]


def _claims(results: dict[str, dict[str, dict[str, Any]]]) -> list[tuple[str, bool, bool]]:
    """(claim, holds, is a comparison whose two sides are equal)."""
    a, b = results["A"], results["B"]

    def le(x: Any, limit: float) -> bool:
        return x is not None and float(x) <= limit

    plain = [
        (f"A with FIM: every run localized ({a['fim']['localized']}/{a['fim']['runs']})",
         a["fim"]["localized"] == a["fim"]["runs"]),
        (f"A with FIM: mean t_f <= 40 s ({a['fim']['mean_tf_s']:.1f} s)", le(a["fim"]["mean_tf_s"], 40.0)),
        (f"A with FIM: median e_loc(20 s) <= 0.3 m ({fmt(a['fim']['median_eloc20_m'], 3)} m)",
         le(a["fim"]["median_eloc20_m"], 0.3)),
        (f"A with FIM: at most 2 in 50 runs with e_loc(20 s) > 5 m ({a['fim']['eloc20_over_5m']} in "
         f"{a['fim']['runs']})", a["fim"]["eloc20_over_5m"] <= 2 * a["fim"]["runs"] / 50),
        (f"B with FIM: every run localized ({b['fim']['localized']}/{b['fim']['runs']})",
         b["fim"]["localized"] == b["fim"]["runs"]),
        (f"B with FIM: mean t_f <= 50 s ({b['fim']['mean_tf_s']:.1f} s)", le(b["fim"]["mean_tf_s"], 50.0)),
        (f"B with FIM: mean e_loc(20 s) <= 2 m ({fmt(b['fim']['mean_eloc20_m'], 2)} m)",
         le(b["fim"]["mean_eloc20_m"], 2.0)),
    ]
    compared = [
        *[(f"{s}: with FIM beats without on mean t_f ({results[s]['fim']['mean_tf_s']:.1f} s vs "
           f"{results[s]['nofim']['mean_tf_s']:.1f} s)",
           results[s]["fim"]["mean_tf_s"], results[s]["nofim"]["mean_tf_s"]) for s in SCENARIOS],
        *[(f"{s}: with FIM beats without on e_loc(20 s) > 5 m outliers "
           f"({results[s]['fim']['eloc20_over_5m']} vs {results[s]['nofim']['eloc20_over_5m']})",
           results[s]["fim"]["eloc20_over_5m"], results[s]["nofim"]["eloc20_over_5m"]) for s in SCENARIOS],
    ]
    return [(c, ok, False) for c, ok in plain] + [(c, x < y, x == y) for c, x, y in compared]


def format_table(outcome: PaperOutcome) -> str:
    """Table I with ours beside the paper's (paper values in brackets)."""
    mode = "the paper's cost as written (--faithful)" if outcome.faithful else "default planner"
    head = (f"Table I, measured: {outcome.runs} runs per row, seed {outcome.seed}, {mode}. "
            f"[paper, 25 runs per row]")
    cols = ("sim", "sigma [m]", "localized", "mean t_f [s]", "median t_f", "e_loc(t_f) [m]",
            "mean e_loc(20) [m]", "median e_loc(20)", "e_loc(20)>5m", "bound [s]", "t_f/bound")
    lines: list[list[str]] = [list(cols)]
    for s in SCENARIOS:
        for v in VARIANTS:
            row = outcome.results.get(s, {}).get(v)
            if row is None:
                continue
            p = PAPER_TABLE[(s, v)]
            ratio = row["ratio_mean_tf_over_bound"]
            lines.append([
                f"{s} {'with FIM' if v == 'fim' else 'w/o FIM'}", p.sigma,
                f"{row['localized']}/{row['runs']}",
                f"{row['mean_tf_s']:.1f} [{p.tf_s:g}]", f"{row['median_tf_s']:.1f}",
                f"{fmt(row['mean_eloc_tf_m'], 2)} [{p.eloc_tf}]",
                f"{fmt(row['mean_eloc20_m'], 2)} [{p.eloc20_m:g}]", fmt(row["median_eloc20_m"], 2),
                f"{row['eloc20_over_5m']}", f"{row['mean_bound_s']:.1f}", fmt(ratio, 2),
            ])
    widths = [max(len(r[i]) for r in lines) for i in range(len(cols))]
    text = [head]
    for k, r in enumerate(lines):
        text.append("  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths,
                                                                                                  strict=True))))
        if k == 0:
            text.append("  ".join("-" * w for w in widths))
    text.append("t_f of a run that is not localized counts as t_max; e_loc(20) is the error at t = 20 s "
                "(or at t_f if earlier);")
    text.append("bound = mean omniscient lower bound (straight line to the true target from rest at "
                "v_max, a_max, minus r_t).")
    return "\n".join(text)


__all__ = ["OUTLIER_M", "PAPER_TABLE", "RESULT_KEYS", "PaperRow", "check_claims", "claim_verdicts",
           "format_table", "summarize", "summarize_all"]
