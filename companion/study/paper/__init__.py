"""``companion paper``: the paper's simulation study (Section IV, Table I), run and tabulated.

Two scenarios, each flown with and without the FIM term of the cost:

- A: target drawn uniformly in the search area (the paper: [-35, 35]^2 m), sigma = 0.1 m;
- B: target fixed at (-25, 15) m, sigma ~ U(0, 1) m per run, floored at :data:`SIGMA_FLOOR_M`
  (the range model needs sigma > 0; a draw below the floor is raised to it).

Everything else (Delta T, r_t, t_max, v_max, a_max, 2 Hz) comes from the configuration,
``configs/paper.yaml`` by default. Every number in the table comes from the runs; the paper's
values are printed beside them, labelled as the paper's. The figures are drawn from one extra
with/without pair (:data:`FIGURE_TARGET_NE_M`), whose outcome goes to ``run_info.json``, not
to the table.

The modules, in the order data flows through them:

- :mod:`.design`: scenarios, rows, what each run flies and how it is seeded, the bound;
- :mod:`.runner`: the tasks, flown in this process or on a pool (:mod:`companion.study.pool`);
- :mod:`.records`: the per-run records and the batch's outcome;
- :mod:`.summary`: the statistics, the checks, Table I as text;
- :mod:`.outputs`: the files; :mod:`.command`: the ``companion paper`` command.

The names below are the package's interface; the rest is internal to its modules.
"""

from companion.study.figures import FigureRun
from companion.study.paper.command import reproduce_command, run_command
from companion.study.paper.design import (
    FIGURE_SCENARIO,
    FIGURE_SIGMA_M,
    FIGURE_TARGET_NE_M,
    PAPER_CONFIG,
    SCENARIO_A_SIGMA_M,
    SCENARIO_B_TARGET_NE_M,
    SCENARIOS,
    SIGMA_FLOOR_M,
    VARIANTS,
    RunSpec,
    bound_for,
    figure_spec,
    lower_bound_s,
    paper_deviations,
    run_config,
    run_specs,
    variant_config,
)
from companion.study.paper.outputs import git_commit, write_outputs
from companion.study.paper.records import PaperOutcome, RunRecord, RunTiming
from companion.study.paper.runner import RunExecutor, Task, run_paper
from companion.study.paper.summary import (
    OUTLIER_M,
    PAPER_TABLE,
    RESULT_KEYS,
    PaperRow,
    check_claims,
    format_table,
    summarize,
    summarize_all,
)

__all__ = [
    "FIGURE_SCENARIO", "FIGURE_SIGMA_M", "FIGURE_TARGET_NE_M", "OUTLIER_M", "PAPER_CONFIG", "PAPER_TABLE",
    "RESULT_KEYS", "SCENARIOS", "SCENARIO_A_SIGMA_M", "SCENARIO_B_TARGET_NE_M", "SIGMA_FLOOR_M", "VARIANTS",
    "FigureRun", "PaperOutcome", "PaperRow", "RunExecutor", "RunRecord", "RunSpec", "RunTiming", "Task",
    "bound_for", "check_claims", "figure_spec", "format_table", "git_commit", "lower_bound_s",
    "paper_deviations", "reproduce_command", "run_command", "run_config", "run_paper", "run_specs",
    "summarize", "summarize_all", "variant_config", "write_outputs",
]
