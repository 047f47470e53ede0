"""``companion paper``: the lower bound, the seeding, the pool, the statistics, the files, the figures.

The batch tests fly 2 runs per row with t_max cut to 25 s, once in-process (workers=1) and
once on a 2-process pool, and require byte-identical results. The spec's draws and refusals,
the results file and the other executors are tested in tests/test_study_*.py.
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import pytest
import yaml

import companion.cli.main as cli
from companion.config import Config, as_dict, replace_path
from companion.config.loader import load_config
from companion.study import paper

SHORT_T_MAX_S = 25.0
RUNS = 2


@pytest.fixture(scope="module")
def base() -> Config:
    return replace_path(load_config(paper.PAPER_CONFIG), "termination.max_time_s", SHORT_T_MAX_S)


@pytest.fixture(scope="module")
def outcomes(base: Config) -> tuple[paper.PaperOutcome, paper.PaperOutcome]:
    one = paper.run_paper(base, runs=RUNS, seed=3, workers=1, progress=False)
    two = paper.run_paper(base, runs=RUNS, seed=3, workers=2, progress=False)
    return one, two


@pytest.fixture(scope="module")
def written(outcomes: tuple[paper.PaperOutcome, paper.PaperOutcome],
            tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d1 = tmp_path_factory.mktemp("w1")
    d2 = tmp_path_factory.mktemp("w2")
    paper.write_outputs(outcomes[0], d1)
    paper.write_outputs(outcomes[1], d2, figures=False)
    return d1, d2


# ------------------------------------------------------------------------------ the bound


@pytest.mark.parametrize(("d", "r", "v", "a", "expected"), [
    (0.0, 1.0, 1.0, 1.0, 0.0),  # already within r_t
    (1.0, 1.0, 1.0, 1.0, 0.0),
    (1.3, 1.0, 1.0, 1.0, math.sqrt(0.6)),  # d' = 0.3 <= v^2/2a = 0.5: accelerate all the way
    (1.5, 1.0, 1.0, 1.0, 1.0),  # d' = 0.5: both branches give 1 s (continuous)
    (11.0, 1.0, 1.0, 1.0, 10.5),  # d' = 10: 1 s to reach 1 m/s (0.5 m), then 9.5 m at 1 m/s
    (11.0, 1.0, 2.0, 1.0, 6.0),  # d' = 10, v^2/2a = 2 m: 2 s accelerating, 8 m / 2 m/s = 4 s
    (4.0, 1.0, 2.0, 0.5, math.sqrt(12.0)),  # d' = 3 <= v^2/2a = 4: sqrt(2 * 3 / 0.5)
    (math.hypot(25.0, 15.0), 1.0, 1.0, 1.0, math.hypot(25.0, 15.0) - 0.5),  # scenario B: 28.655 s
])
def test_lower_bound_hand_computed(d: float, r: float, v: float, a: float, expected: float) -> None:
    assert paper.lower_bound_s(d, r, v, a) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_lower_bound_rejects_bad_limits() -> None:
    with pytest.raises(ValueError, match="positive"):
        paper.lower_bound_s(10.0, 1.0, 0.0, 1.0)


def test_bound_uses_the_configured_start(base: Config) -> None:
    cfg = replace_path(replace_path(base, "vehicle.start_north_m", 10.0), "vehicle.start_east_m", -5.0)
    assert paper.bound_for(cfg, (13.0, -1.0)) == pytest.approx(4.0 + 0.5)  # d = 5, d' = 4
    assert paper.bound_for(base, (-25.0, 15.0)) == pytest.approx(28.6547594742265)


# ------------------------------------------------------------------------------ the spec


def test_paper_spec_scenarios(base: Config) -> None:
    study = paper.paper_study(base, runs=10, seed=1, faithful=False)
    runs = study.run_list()
    a10 = [r for r in runs if r.scenario == "A" and r.row == "fim"]
    b10 = [r for r in runs if r.scenario == "B" and r.row == "fim"]
    assert len({r.target_ne_m for r in a10}) == 10
    assert [r.sim_seed for r in a10] != [r.sim_seed for r in b10]
    ar = base.area
    for r in a10:
        assert r.sigma_m == 0.1
        assert ar.north_min_m <= r.target_ne_m[0] <= ar.north_max_m
        assert ar.east_min_m <= r.target_ne_m[1] <= ar.east_max_m
    for r in b10:
        assert r.target_ne_m == (-25.0, 15.0)
        assert r.sigma_m is not None and 0.01 <= r.sigma_m <= 1.0
    assert len({r.sigma_m for r in b10}) == 10


def test_paper_rows(base: Config) -> None:
    study = paper.paper_study(base, runs=1, seed=1, faithful=True)
    fim, nofim = study.row("fim").config, study.row("nofim").config
    assert fim.planner.fim is True and nofim.planner.fim is False
    assert fim.planner.faithful is True and nofim.planner.faithful is True
    assert paper.paper_study(base, runs=1, seed=1, faithful=False).row("fim").config.planner.faithful is False


# ------------------------------------------------------------------------------ statistics


def _rec(i: int, localized: bool, tf: float, etf: float, e20: float, bound: float) -> paper.RunRecord:
    return paper.RunRecord("A", "fim", i, 0.0, 0.0, 0.1, i, localized, tf, etf, e20, bound,
                           0.0, 0.0, 0.1, 3, 0, 30)


def test_summarize_hand_computed() -> None:
    recs = [_rec(0, True, 20.0, 0.2, 0.1, 10.0), _rec(1, True, 30.0, 0.4, 6.0, 20.0),
            _rec(2, False, 400.0, 3.0, 0.3, 30.0), _rec(3, True, 50.0, 0.2, 12.0, 20.0)]
    row = paper.summarize(recs)
    assert row["runs"] == 4
    assert row["localized"] == 3
    assert row["mean_tf_s"] == pytest.approx(125.0)  # the failed run counts as t_max
    assert row["median_tf_s"] == pytest.approx(40.0)
    assert row["mean_tf_localized_s"] == pytest.approx(100.0 / 3)
    assert row["mean_eloc_tf_m"] == pytest.approx(0.95)
    assert row["mean_eloc20_m"] == pytest.approx(18.4 / 4)
    assert row["median_eloc20_m"] == pytest.approx(3.15)
    assert row["eloc20_over_5m"] == 2
    assert row["eloc20_over_5m_runs"] == [1, 3]
    assert row["not_localized_runs"] == [2]
    assert row["mean_bound_s"] == pytest.approx(20.0)
    assert row["ratio_mean_tf_over_bound"] == pytest.approx(6.25)


def test_summarize_needs_runs() -> None:
    with pytest.raises(ValueError):
        paper.summarize([])


# ------------------------------------------------------------------------------ the batch


def test_results_schema(outcomes: tuple[paper.PaperOutcome, paper.PaperOutcome],
                        written: tuple[Path, Path]) -> None:
    data = json.loads((written[0] / "results.json").read_text(encoding="utf-8"))
    assert set(data) == {"A", "B"}
    for s in ("A", "B"):
        assert set(data[s]) == {"fim", "nofim"}
        for row in data[s].values():
            for key in paper.RESULT_KEYS:
                assert key in row, key
            assert row["runs"] == RUNS
            assert 0 <= row["localized"] <= RUNS
            assert 0.0 < row["mean_tf_s"] <= SHORT_T_MAX_S
            assert 0 <= row["eloc20_over_5m"] <= RUNS
            assert row["mean_bound_s"] > 0.0
    assert data == outcomes[0].results


def test_csv_has_every_run_and_pairs_share_draws(written: tuple[Path, Path]) -> None:
    with (written[0] / "runs.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * RUNS
    assert [(r["scenario"], r["variant"], int(r["index"])) for r in rows] == [
        (s, v, i) for s in ("A", "B") for v in ("nofim", "fim") for i in range(RUNS)]
    for s in ("A", "B"):
        for i in range(RUNS):
            pair = [r for r in rows if r["scenario"] == s and int(r["index"]) == i]
            keys = ("target_north_m", "target_east_m", "sigma_m", "sim_seed")
            assert {tuple(r[k] for k in keys) for r in pair} == {tuple(pair[0][k] for k in keys)}
    assert all(r["error"] == "" for r in rows)
    for r in rows:
        assert float(r["t_f_s"]) <= SHORT_T_MAX_S
        assert float(r["bound_s"]) == pytest.approx(paper.lower_bound_s(
            math.hypot(float(r["target_north_m"]), float(r["target_east_m"])), 1.0, 1.0, 1.0))


def test_identical_whatever_the_workers(outcomes: tuple[paper.PaperOutcome, paper.PaperOutcome],
                                        written: tuple[Path, Path]) -> None:
    one, two = outcomes
    assert one.workers == 1
    assert two.workers == 2
    assert one.records == two.records
    for name in ("results.json", "runs.csv"):
        assert (written[0] / name).read_bytes() == (written[1] / name).read_bytes(), name


def test_figures_written(written: tuple[Path, Path]) -> None:
    from companion.study.figures import FIGURE_FILES

    for name in FIGURE_FILES:
        p = written[0] / name
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert len(data) > 20_000, (name, len(data))
    assert not (written[1] / FIGURE_FILES[0]).exists()


def test_figure_pair(outcomes: tuple[paper.PaperOutcome, paper.PaperOutcome],
                     written: tuple[Path, Path]) -> None:
    one = outcomes[0]
    assert set(one.figure_runs) == {"fim", "nofim"}
    assert [r.variant for r in one.figure_records] == ["nofim", "fim"]
    assert outcomes[1].figure_records == one.figure_records
    for rec in one.figure_records:
        fr = one.figure_runs[rec.variant]
        assert (rec.target_north_m, rec.target_east_m) == fr.target_ne_m == (-25.0, 15.0)
        assert rec.sigma_m == fr.sigma_m == 0.1
        assert fr.t_f_s == rec.t_f_s
        assert fr.path_ne_m.shape == (fr.times_s.size, 2)
        assert fr.last_density is not None
    assert all(r.scenario in ("A", "B") for r in one.records)  # the pair is not in the table
    info = json.loads((written[0] / "run_info.json").read_text(encoding="utf-8"))
    assert [r["variant"] for r in info["figure_pair"]] == ["nofim", "fim"]


def test_table_prints_ours_beside_the_papers(outcomes: tuple[paper.PaperOutcome, paper.PaperOutcome]) -> None:
    text = paper.format_table(outcomes[0])
    for token in ("[237]", "[197]", "[286.8]", "[212.7]", "[21.7]", "[2.7]", "[57.8]", "[4.9]"):
        assert token in text
    row = outcomes[0].results["A"]["fim"]
    assert f"{row['mean_tf_s']:.1f} [197]" in text
    claims = paper.check_claims(outcomes[0].results)
    assert len(claims) == 11
    assert all(isinstance(ok, bool) for _, ok in claims)


# ------------------------------------------------------------------------------ the command


def test_claims_are_said_to_hold_not_hold_or_tie() -> None:
    row = {"localized": 5, "runs": 5, "mean_tf_s": 30.0, "median_eloc20_m": 0.1, "eloc20_over_5m": 0,
           "mean_eloc20_m": 0.5}
    results = {"A": {"fim": dict(row), "nofim": dict(row, mean_tf_s=35.0)},
               "B": {"fim": dict(row, localized=4), "nofim": dict(row, mean_tf_s=35.0, eloc20_over_5m=1)}}
    said = dict(paper.claim_verdicts(results))
    by_start = {c.split(" (")[0]: v for c, v in said.items()}
    assert by_start["A with FIM: every run localized"] == "holds"
    assert by_start["B with FIM: every run localized"] == "does not hold"
    assert by_start["A: with FIM beats without on e_loc(20 s) > 5 m outliers"] == "tie"  # 0 vs 0
    assert by_start["B: with FIM beats without on e_loc(20 s) > 5 m outliers"] == "holds"
    assert [ok for _c, ok in paper.check_claims(results)] == [v == "holds" for v in said.values()]


def test_cli_rejects_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["paper", "--runs", "0"]) == 2
    assert "--runs must be >= 1" in capsys.readouterr().err


def test_cli_end_to_end(base: Config, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg_file = tmp_path / "short.yaml"
    cfg_file.write_text(yaml.safe_dump(as_dict(replace_path(base, "termination.max_time_s", 10.0))),
                        encoding="utf-8")
    out = tmp_path / "out"
    rc = cli.main(["paper", "--runs", "1", "--workers", "1", "--seed", "5", "--config", str(cfg_file),
                   "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Table I, measured: 1 runs per row, seed 5" in text
    assert "The default planner against the paper's claims" in text
    assert "issue #" not in text and "[FAIL]" not in text
    verdicts = [ln.split()[0:2] for ln in text.splitlines() if ln.startswith("  ") and ": " in ln and (
        " with FIM" in ln or "every run" in ln)]
    assert verdicts and all(v[0] in ("holds", "tie") or v == ["does", "not"] for v in verdicts), verdicts
    # the progress bar counted the table's runs and the figure pair; the summary counts the same
    m = re.search(r"(\d+) runs \((\d+) for the table, (\d+) for the figures; (\d+) flown now, "
                  r"0 already done\)", text)
    assert m is not None, text
    total, table, figures, flown = (int(g) for g in m.groups())
    assert (table, figures) == (4, 2) and total == flown == table + figures
    info = json.loads((out / "run_info.json").read_text(encoding="utf-8"))
    assert info["seed"] == 5
    assert info["config_deviations_from_paper"] == ["termination.max_time_s = 10 (paper: 400)"]
    assert (out / "results.json").exists()


def test_reproduce_command_flies_the_same_run(outcomes: tuple[paper.PaperOutcome, paper.PaperOutcome],
                                               tmp_path: Path, base: Config,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    rec = next(r for r in outcomes[0].records if r.scenario == "B" and r.variant == "nofim")
    cfg_file = tmp_path / "short.yaml"
    cfg_file.write_text(yaml.safe_dump(as_dict(base)), encoding="utf-8")
    cmd = paper.reproduce_command(rec, str(cfg_file), faithful=False)
    assert cmd.startswith("companion sim ") and "--no-fim" in cmd
    out_json = tmp_path / "sim.json"
    cli.main([*cmd.split()[1:], "--json", str(out_json)])
    capsys.readouterr()
    sim = json.loads(out_json.read_text(encoding="utf-8"))
    assert sim["t_f_s"] == rec.t_f_s
    assert sim["eloc_20s_m"] == rec.eloc20_m
    assert sim["localized"] == rec.localized
