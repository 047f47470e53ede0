"""The multi-beacon study: a scenario's ``beacons``, its draws beside the one-beacon draws, the
record's JSON/CSV forms with and without beacons, the row statistics, and the command's
refusals (no simulation)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

import companion.cli.main as cli
from companion.config.loader import load_config
from companion.study import paper
from companion.study.bound import bound_for, tour_bound_for
from companion.study.multi_study import multi_row, with_beacons
from companion.study.outputs import write_runs_csv
from companion.study.records import RunRecord, record_from_json, record_to_json
from companion.study.spec import SpecError, load_study, spec_hash, study_from_dict

PAPER_CFG = load_config(paper.PAPER_CONFIG)


def _study(beacons: int | None = None, **kw: Any) -> Any:
    sc: dict[str, Any] = {"name": "A", "target": "area"}
    if beacons is not None:
        sc["beacons"] = beacons
    d: dict[str, Any] = {"study": "t", "runs": 4, "seed": 2, "scenarios": [sc]}
    d.update(kw)
    return study_from_dict(d, base=PAPER_CFG)


def test_beacons_draw_more_targets_and_leave_the_first_draw_alone() -> None:
    one, three = _study().run_list(), _study(beacons=3).run_list()
    assert [(r.target_ne_m, r.sim_seed) for r in one] == [(r.target_ne_m, r.sim_seed) for r in three]
    assert all(r.more_targets_ne_m == () for r in one)
    assert all(len(r.more_targets_ne_m) == 2 for r in three)
    a = PAPER_CFG.area
    assert all(a.north_min_m <= n <= a.north_max_m and a.east_min_m <= e <= a.east_max_m
               for r in three for n, e in r.more_targets_ne_m)
    assert len({r.more_targets_ne_m for r in three}) == 4  # each run its own
    assert spec_hash(_study()) == spec_hash(_study(beacons=1)) != spec_hash(_study(beacons=3))


@pytest.mark.parametrize(("beacons", "reason"), [(0, ">= 1"), (11, "<= 10"), ("3", "integer")])
def test_refuses_bad_beacons(beacons: Any, reason: str) -> None:
    with pytest.raises(SpecError) as info:
        _study(beacons=beacons)
    assert info.value.path == "scenarios.A.beacons" and reason in info.value.reason


def _rec(beacons: int = 1, first: float | None = None, **kw: Any) -> RunRecord:
    base = dict(scenario="M", variant="joint", index=0, target_north_m=1.0, target_east_m=2.0, sigma_m=0.3,
                sim_seed=7, localized=True, t_f_s=80.0, eloc_tf_m=0.2, eloc20_m=math.nan, bound_s=50.0,
                estimate_north_m=1.1, estimate_east_m=2.1, estimate_sigma_m=0.1, replans=10,
                planner_failures=0, ipopt_iterations=100, beacons=beacons, first_s=first)
    base.update(kw)
    return RunRecord(**base)  # type: ignore[arg-type]


def test_one_beacon_records_keep_their_forms(tmp_path: Path) -> None:
    one = record_to_json(_rec())
    assert "beacons" not in one and "first_s" not in one
    assert record_from_json(json.loads(json.dumps(one))) == _rec()
    write_runs_csv([_rec()], tmp_path / "one.csv")
    assert (tmp_path / "one.csv").read_text().splitlines()[0].endswith("ipopt_iterations,error")
    three = _rec(beacons=3, first=20.5)
    back = record_from_json(json.loads(json.dumps(record_to_json(three))))
    assert back == three
    write_runs_csv([three], tmp_path / "three.csv")
    assert (tmp_path / "three.csv").read_text().splitlines()[0].endswith("error,beacons,first_s")


def test_multi_row_statistics() -> None:
    recs = [_rec(beacons=3, first=20.0, t_f_s=80.0, eloc_tf_m=0.2),
            _rec(beacons=3, first=30.0, t_f_s=100.0, eloc_tf_m=0.5, index=1),
            _rec(beacons=3, first=None, t_f_s=400.0, eloc_tf_m=9.0, localized=False, index=2)]
    row = multi_row(recs)
    assert (row["runs"], row["all_localized"], row["beacons"]) == (3, 2, 3)
    assert row["mean_tf_s"] == pytest.approx(580.0 / 3) and row["median_tf_s"] == 100.0
    assert row["mean_first_s"] == 25.0 and row["max_eloc_tf_m"] == 9.0
    assert row["not_all_localized_runs"] == [2]


def test_tour_bound_is_at_least_each_single_bound_and_at_most_a_fixed_order() -> None:
    targets = [(20.0, -10.0), (-15.0, 25.0), (-28.0, -20.0)]
    tour = tour_bound_for(PAPER_CFG, targets)
    assert tour >= max(bound_for(PAPER_CFG, t) for t in targets)
    assert tour_bound_for(PAPER_CFG, targets[:1]) == pytest.approx(bound_for(PAPER_CFG, targets[0]))


def test_the_builtin_multi_study_and_beacons_override() -> None:
    study = load_study("multi")
    assert [r.name for r in study.rows] == ["joint", "one_at_a_time"]
    assert study.scenarios[0].beacons == 3 and study.runs == 50
    assert with_beacons(study, 5).scenarios[0].beacons == 5


def test_cli_multi_dry_run_and_refusals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["study", "multi", "--beacons", "4", "--runs", "3", "--dry-run",
                     "--out", str(tmp_path)]) == 0
    assert "6 missions = 2 row(s) x (M 3 runs)" in capsys.readouterr().out
    assert cli.main(["study", "multi", "--beacons", "1", "--dry-run", "--out", str(tmp_path)]) == 2
    assert "--beacons" in capsys.readouterr().err
    assert cli.main(["study", "paper", "--beacons", "3", "--dry-run", "--out", str(tmp_path)]) == 2
    assert "multi study only" in capsys.readouterr().err


def test_a_multi_run_command_names_every_target(tmp_path: Path) -> None:
    from companion.study.engine import row_commands, sim_command

    study = load_study("multi").with_(runs=1)
    run = next(r for r in study.run_list() if r.row == "joint")
    cmd = sim_command(run, study.run_config(run), row_commands(study, tmp_path)["joint"])
    targets = [run.target_ne_m, *run.more_targets_ne_m]
    assert len(targets) == 3
    assert cmd.count("--target=") == 3
    for n, e in targets:
        assert f"--target={n!r},{e!r}" in cmd
