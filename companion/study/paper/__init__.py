"""``companion paper``: the paper's simulation study (Section IV, Table I), run and tabulated.

Two scenarios, each flown with and without the FIM term of the cost:

- A: target drawn uniformly in the search area (the paper: [-35, 35]^2 m), sigma = 0.1 m;
- B: target fixed at (-25, 15) m, sigma ~ U(0, 1) m per run, floored at 0.01 m (the range
  model needs sigma > 0; a draw below the floor is raised to it).

The study is data: ``companion/study/specs/paper.yaml``, run by the batch engine
(:mod:`companion.study.engine`) like any study (``companion study paper`` writes the same
``results.json`` and ``runs.csv``). Everything else (Delta T, r_t, t_max, v_max, a_max,
2 Hz) comes from the configuration, ``configs/paper.yaml`` by default. Every number in the
table comes from the runs; the paper's values are printed beside them, labelled as the
paper's. The figures are drawn from one extra with/without pair (the spec's scenario F),
whose outcome goes to ``run_info.json``, not to the table.

The modules:

- :mod:`.design`: the spec, the names the table relies on, the paper's setup, the start order;
- :mod:`.runner`: the batch through the engine, its outcome in the table's terms;
- :mod:`.records`: the batch's outcome; :mod:`.summary`: the checks, Table I as text;
- :mod:`.outputs`: the files; :mod:`.command`: the ``companion paper`` command.

The names below are the package's interface; the rest is internal to its modules.
"""

from companion.study.figures import FigureRun
from companion.study.paper.command import reproduce_command, run_command
from companion.study.paper.design import (
    FIGURE_SCENARIO,
    PAPER_CONFIG,
    PAPER_SPEC,
    SCENARIOS,
    VARIANTS,
    bound_for,
    longest_first,
    lower_bound_s,
    paper_deviations,
    paper_study,
    sigma_floor_m,
)
from companion.study.paper.outputs import git_commit, write_outputs
from companion.study.paper.records import PaperOutcome, RunRecord, RunTiming
from companion.study.paper.runner import paper_batch, paper_outcome, run_paper
from companion.study.paper.summary import (
    OUTLIER_M,
    PAPER_TABLE,
    RESULT_KEYS,
    PaperRow,
    check_claims,
    claim_verdicts,
    format_table,
    summarize,
    summarize_all,
)

__all__ = [
    "FIGURE_SCENARIO", "OUTLIER_M", "PAPER_CONFIG", "PAPER_SPEC", "PAPER_TABLE", "RESULT_KEYS", "SCENARIOS",
    "VARIANTS", "FigureRun", "PaperOutcome", "PaperRow", "RunRecord", "RunTiming", "bound_for",
    "check_claims", "claim_verdicts", "format_table", "git_commit", "longest_first", "lower_bound_s",
    "paper_batch",
    "paper_deviations", "paper_outcome", "paper_study", "reproduce_command", "run_command", "run_paper",
    "sigma_floor_m", "summarize", "summarize_all", "write_outputs",
]
