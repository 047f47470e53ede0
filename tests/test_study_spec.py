"""Study specs: the draws, the rows, the hash, and every refusal naming the spec's key (no simulation).

Also the parts of a batch that need no run: the results file's refusals and repairs, the JSON
round trip of a record and of a figure run, ``--workers``/``--scheduler`` parsing and the
error without dask, and ``companion study`` refusing a bad spec with exit 2 and one line.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

import companion.cli.main as cli
from companion.config import replace_path
from companion.config.loader import load_config
from companion.maths.density import estimate_density
from companion.study import paper
from companion.study.figures import FigureRun
from companion.study.journal import Journal, JournalMismatch
from companion.study.pool import ClusterUnavailable, Where, open_executor, parse_where
from companion.study.records import (
    RunRecord,
    figure_from_json,
    figure_to_json,
    record_from_json,
    record_to_json,
)
from companion.study.spec import SpecError, Uniform, load_study, spec_hash, study_from_dict

PAPER_CFG = load_config(paper.PAPER_CONFIG)


def _spec(**kw: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"study": "t", "runs": 3, "seed": 2, "scenarios": [{"name": "A", "target": "area"}]}
    d.update(kw)
    return d


def _study(**kw: Any) -> Any:
    return study_from_dict(_spec(**kw), base=PAPER_CFG)


def _refused(path: str, reason: str, **kw: Any) -> None:
    with pytest.raises(SpecError) as info:
        _study(**kw)
    assert info.value.path == path, str(info.value)
    assert reason in info.value.reason, str(info.value)


# ------------------------------------------------------------------------------ the paper's draws


def _old_paper_draws(seed: int, scenario: str, runs: int) -> list[tuple[tuple[float, float], float, int]]:
    """The paper's draws as companion/study/paper/design.py made them before the study was data."""
    code = {"A": 0, "B": 1}[scenario]
    out = []
    a = PAPER_CFG.area
    for i in range(runs):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(code, i, 0)))
        if scenario == "A":
            target = (float(rng.uniform(a.north_min_m, a.north_max_m)),
                      float(rng.uniform(a.east_min_m, a.east_max_m)))
            sigma = 0.1
        else:
            target = (-25.0, 15.0)
            sigma = max(float(rng.uniform(0.0, 1.0)), 0.01)
        sim_seed = int(np.random.SeedSequence(seed, spawn_key=(code, i, 1)).generate_state(1, np.uint64)[0])
        out.append((target, sigma, sim_seed))
    return out


def test_paper_spec_draws_what_the_paper_drew() -> None:
    study = paper.paper_study(PAPER_CFG, runs=20, seed=1, faithful=False)
    runs = study.run_list()
    for s in ("A", "B"):
        for v in paper.VARIANTS:
            mine = [(r.target_ne_m, r.sigma_m, r.sim_seed) for r in runs if r.scenario == s and r.row == v]
            assert mine == _old_paper_draws(1, s, 20), (s, v)
    fig = [r for r in runs if r.scenario == paper.FIGURE_SCENARIO]
    assert [r.row for r in fig] == ["nofim", "fim"]
    assert all(r.figures and r.target_ne_m == (-25.0, 15.0) and r.sigma_m == 0.1 for r in fig)
    old_fig_seed = int(np.random.SeedSequence(1, spawn_key=(2, 0, 1)).generate_state(1, np.uint64)[0])
    assert {r.sim_seed for r in fig} == {old_fig_seed}
    assert study.missions == 2 * (20 + 20 + 1)
    assert paper.sigma_floor_m(study) == 0.01


def test_run_i_is_the_same_whatever_runs_and_rows_share_draws() -> None:
    long = _study(runs=10).run_list()
    short = _study(runs=4).run_list()
    assert [r for r in short] == [r for r in long if r.index < 4]
    assert len({r.target_ne_m for r in long}) == 10
    assert _study(seed=3).run_list() != long
    ar = PAPER_CFG.area
    assert all(ar.north_min_m <= r.target_ne_m[0] <= ar.north_max_m for r in long)


def test_sigma_floor_and_uniform_draws() -> None:
    st = _study(runs=1000, scenarios=[{"name": "B", "target": [-25, 15],
                                       "sigma_m": {"uniform": [0, 1], "floor": 0.01}}])
    sig = [r.sigma_m for r in st.run_list()]
    assert min(sig) == 0.01 and sig.count(0.01) > 0  # type: ignore[type-var]
    assert 0.45 < sum(sig) / len(sig) < 0.55  # type: ignore[arg-type]


def test_grid_rows_are_the_product_first_key_slowest() -> None:
    st = _study(grid={"planner.weights.fim": [0.5, 1, 2], "vehicle.search_altitude_m": [6, 10]})
    assert [r.name for r in st.rows] == [f"planner.weights.fim={w} vehicle.search_altitude_m={h}"
                                         for w in ("0.5", "1", "2") for h in ("6", "10")]
    r = st.rows[3]
    assert r.config.planner.weights.fim == 1.0 and r.config.vehicle.search_altitude_m == 10.0
    assert st.missions == 6 * 3
    # every row flies the same draws
    assert len({(x.scenario, x.index, x.sim_seed) for x in st.run_list()}) == 3


def test_a_mapping_value_merges_into_its_section() -> None:
    st = _study(overrides={"planner.weights.time": 0.5}, grid={"planner.weights": [{"fim": 2}, {"fim": 3}]})
    assert [r.name for r in st.rows] == ["planner.weights={'fim': 2}", "planner.weights={'fim': 3}"]
    w = st.rows[1].config.planner.weights
    assert (w.fim, w.time) == (3.0, 0.5)  # the other weights are the base's, not the schema's defaults
    _refused("grid.planner.weights.fim[1]", ">= 0", grid={"planner.weights": [{"fim": 2}, {"fim": -3}]})


def test_rows_by_name_list_and_study_overrides() -> None:
    st = _study(overrides={"termination": {"max_time_s": 30}},
                rows={"slow": {"vehicle.max_speed_m_s": 0.5}, "fast": {"vehicle": {"max_speed_m_s": 2}}})
    assert [r.name for r in st.rows] == ["slow", "fast"]
    assert [r.config.vehicle.max_speed_m_s for r in st.rows] == [0.5, 2.0]
    assert all(r.config.termination.max_time_s == 30.0 for r in st.rows)
    lst = _study(rows=[{"planner.order": 8}, {}])
    assert [r.name for r in lst.rows] == ["planner.order=8", "base"]


def test_spec_hash_names_the_runs_not_their_number() -> None:
    h = spec_hash(_study())
    assert h == spec_hash(_study(runs=7))
    assert h == spec_hash(_study(description="other words"))
    assert h != spec_hash(_study(seed=3))
    assert h != spec_hash(_study(overrides={"planner.order": 8}))
    assert h != spec_hash(_study(scenarios=[{"name": "A", "target": "area", "sigma_m": 0.2}]))


def test_builtin_paper_spec_loads_by_name() -> None:
    st = load_study("paper", runs=2, seed=4)
    assert st.name == "paper" and st.config_path == paper.PAPER_CONFIG
    assert [s.name for s in st.scenarios] == ["A", "B", "F"]
    b = st.scenarios[1]
    assert b.sigma_m == Uniform(0.0, 1.0, 0.01)
    # the paper's command adds planner.faithful = false, which changes no row: the same runs
    assert spec_hash(st) == spec_hash(paper.paper_study(PAPER_CFG, runs=2, seed=4, faithful=False))


# ------------------------------------------------------------------------------ refusals


def test_refuses_unknown_config_keys_with_their_path() -> None:
    _refused("grid.planner.weights.fimm", "unknown key", grid={"planner.weights.fimm": [1, 2]})
    _refused("rows.fast.vehicle.max_sped_m_s", "unknown key", rows={"fast": {"vehicle.max_sped_m_s": 2}})
    _refused("overrides.planner.nope", "unknown key", overrides={"planner": {"nope": 1}})


def test_refuses_empty_grids_and_rows() -> None:
    _refused("grid", "non-empty", grid={})
    _refused("grid.planner.order", "non-empty list", grid={"planner.order": []})
    _refused("rows", "must not be empty", rows={})
    _refused("grid", "not both", grid={"planner.order": [8]}, rows={"a": {}})


def test_refuses_values_the_config_refuses_naming_the_value() -> None:
    _refused("grid.planner.weights.fim[2]", ">= 0", grid={"planner.weights.fim": [0.5, 1, -1]})
    _refused("rows.r.planner.order", "integer", rows={"r": {"planner.order": 7.5}})
    _refused("overrides.vehicle.max_speed_m_s", "> 0", overrides={"vehicle.max_speed_m_s": 0})
    _refused("scenarios.A.sigma_m", "measurement.sigma_m",
             scenarios=[{"name": "A", "target": "area", "sigma_m": 0}])


def test_refuses_bad_spec_structure() -> None:
    _refused("scenario", "unknown key", scenario=[])
    _refused("scenarios", "non-empty", scenarios=[])
    _refused("scenarios[0].tgt", "unknown key", scenarios=[{"name": "A", "tgt": "area"}])
    _refused("scenarios.A.target", "area", scenarios=[{"name": "A", "target": "everywhere"}])
    _refused("scenarios.A.target.north.uniform", "lo <= hi",
             scenarios=[{"name": "A", "target": {"north": {"uniform": [5, 1]}, "east": 0}}])
    _refused("scenarios[1].name", "twice",
             scenarios=[{"name": "A", "target": "area"}, {"name": "A", "target": "area"}])
    _refused("scenarios", "in the table", scenarios=[{"name": "F", "target": "area", "figures": True}])
    _refused("runs", ">= 1", runs=0)
    _refused("seed", "integer", seed="one")


def test_refuses_a_duplicate_key_in_the_file(tmp_path: Path) -> None:
    p = tmp_path / "dup.yaml"
    p.write_text("runs: 2\nrows:\n  a: {planner.order: 8}\n  a: {planner.order: 9}\nscenarios: []\n",
                 encoding="utf-8")
    with pytest.raises(SpecError, match="a: duplicate key"):
        load_study(p)


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_cli_refuses_a_bad_spec_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(_spec(grid={"planner.weights.fim": [1, -2]})), encoding="utf-8")
    rc, out, err = _cli(capsys, "study", str(p), "--out", str(tmp_path / "o"))
    assert rc == 2
    assert out == ""
    assert err.strip().count("\n") == 0 and "Traceback" not in err
    assert "grid.planner.weights.fim[1]: must be >= 0" in err
    assert not (tmp_path / "o").exists()  # refused before anything runs
    rc, _, err = _cli(capsys, "study", str(tmp_path / "missing.yaml"))
    assert rc == 2 and "no spec file" in err and "paper" in err


def test_cli_dry_run_counts_the_missions(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    example = str(Path(__file__).resolve().parents[1] / "configs" / "sweep_example.yaml")
    rc, out, _ = _cli(capsys, "study", example, "--dry-run", "--out", str(tmp_path / "o"))
    assert rc == 0
    assert "sweep_example: 180 missions = 9 row(s) x (A 20 runs), seed 1" in out
    assert "0 runs already done, 180 to run" in out
    assert not (tmp_path / "o").exists()
    rc, out, _ = _cli(capsys, "paper", "--runs", "5", "--dry-run", "--scheduler", "local:2", "--out",
                      str(tmp_path / "p"))
    assert rc == 0 and "paper: 22 missions = 2 row(s) x (A 5 + B 5 + F 1 runs)" in out
    assert "on a Dask LocalCluster of 2 worker(s)" in out


# ------------------------------------------------------------------------------ where it runs


def test_parse_where() -> None:
    assert parse_where(None, None, 3) == Where(3)
    assert parse_where(1, None, 3) == Where(1)
    assert parse_where(None, "local:2", 3).local_cluster == 2
    assert parse_where(None, "tcp://10.0.0.1:8786", 3).scheduler == "tcp://10.0.0.1:8786"
    for workers, sched, msg in ((0, None, ">= 1"), (2, "local:2", "--workers is for the local pool"),
                                (None, "local:0", "N >= 1"), (None, "localhost", "local:N or")):
        with pytest.raises(ValueError, match=msg):
            parse_where(workers, sched, 3)


def test_without_dask_the_error_says_what_to_install(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(ClusterUnavailable, match=r"pip install 'beacon-search\[cluster\]'"), \
            open_executor(Where(2, "local:2")):
        pass
    spec = tmp_path / "s.yaml"
    spec.write_text(yaml.safe_dump(_spec(config=str(paper.PAPER_CONFIG))), encoding="utf-8")
    rc, _, err = _cli(capsys, "study", str(spec), "--scheduler", "local:2", "--out", str(tmp_path / "o"))
    assert rc == 2 and "beacon-search[cluster]" in err and "Traceback" not in err


# ------------------------------------------------------------------------------ the results file


def _rec(**kw: Any) -> RunRecord:
    d: dict[str, Any] = {"scenario": "A", "variant": "fim", "index": 0, "target_north_m": 1.0 / 3,
                         "target_east_m": -2.0, "sigma_m": 0.1, "sim_seed": 2**64 - 1, "localized": False,
                         "t_f_s": 400.0, "eloc_tf_m": math.nan, "eloc20_m": math.nan, "bound_s": 3.25,
                         "estimate_north_m": math.nan, "estimate_east_m": math.nan,
                         "estimate_sigma_m": math.nan,
                         "replans": 0, "planner_failures": 0, "ipopt_iterations": 0, "error": "ValueError: x"}
    d.update(kw)
    return RunRecord(**d)


def test_record_round_trips_through_json_with_nan_as_null() -> None:
    r = _rec()
    text = json.dumps(record_to_json(r), allow_nan=False)
    back = record_from_json(json.loads(text))
    assert back.target_north_m == r.target_north_m and back.sim_seed == r.sim_seed
    assert math.isnan(back.eloc_tf_m) and back.error == r.error
    assert repr(back) == repr(r)


def test_figure_run_round_trips_through_json() -> None:
    rng = np.random.default_rng(0)
    est = rng.normal(size=(30, 2))
    est[:3] = np.nan
    dens = estimate_density(est[3:], (-45.0, 45.0), (-45.0, 45.0), 48)
    f = FigureRun("fim", (-25.0, 15.0), 0.1, True, 14.5, np.arange(30) / 2, rng.normal(size=(30, 2)), est,
                  rng.random(30), dens, 10.0)
    g = figure_from_json(json.loads(json.dumps(figure_to_json(f), allow_nan=False)))
    for name in ("times_s", "path_ne_m", "estimates_ne_m", "errors_m"):
        np.testing.assert_array_equal(getattr(g, name), getattr(f, name))
    assert g.last_density is not None and f.last_density is not None
    np.testing.assert_array_equal(g.last_density.north.pdf_cp, f.last_density.north.pdf_cp)
    assert (g.last_density.order, g.target_ne_m, g.last_replan_s) == (dens.order, f.target_ne_m, 10.0)


def test_journal_refuses_another_study_and_drops_a_cut_line(tmp_path: Path) -> None:
    head = {"study": "t", "spec_hash": "aaaa", "seed": 1}
    j = Journal.open(tmp_path, head)
    j.append({"run": ["A", "r", 0], "x": 1})
    j.append({"run": ["A", "r", 1], "x": 2})
    j.close()
    with pytest.raises(JournalMismatch, match=r"holds the runs of study 't' \(seed 1, spec aaaa\), "
                                              r"not of 't' \(seed 2, spec bbbb\)"):
        Journal.open(tmp_path, {"study": "t", "spec_hash": "bbbb", "seed": 2})
    path = tmp_path / "runs.jsonl"
    path.write_bytes(path.read_bytes() + b'{"spec": "aaaa", "run": ["A", "r", 2], "x"')  # killed mid-line
    assert len(Journal.peek(tmp_path, head)) == 2
    j = Journal.open(tmp_path, head)
    assert [e["x"] for e in j.entries] == [1, 2]
    j.append({"run": ["A", "r", 2], "x": 3})
    j.close()
    assert [json.loads(x)["x"] for x in path.read_text(encoding="utf-8").splitlines()[1:]] == [1, 2, 3]
    j = Journal.open(tmp_path, head, fresh=True)
    assert j.entries == []
    j.close()
    assert (tmp_path / "runs.jsonl.old").exists()


def test_spec_values_reach_the_run_config() -> None:
    st = _study(rows={"r": {"planner.order": 8}},
                scenarios=[{"name": "B", "target": [-25, 15], "sigma_m": {"uniform": [0.2, 0.3]}}])
    run = st.run_list()[0]
    cfg = st.run_config(run)
    assert cfg.planner.order == 8
    assert cfg.measurement.sigma_m == run.sigma_m and 0.2 <= cfg.measurement.sigma_m <= 0.3
    expected = replace_path(replace_path(PAPER_CFG, "planner.order", 8), "measurement.sigma_m", run.sigma_m)
    assert cfg == expected
