"""The RSS study (``companion study rss``, companion/study/specs/rss.yaml): its spec as data
(per-run draws, scenario overrides that copy a draw, paired scenarios), refused specs with the
key path, the information bound against a hand computation and against the model's gradient,
the rss table's statistics, and the same bytes on 1 and 2 workers."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

import companion.cli.main as cli
from companion.cli.flight import apply_overrides
from companion.config import replace_path
from companion.config.loader import load_config
from companion.config.schema import config_from_dict
from companion.study.bound import rss_bound_s, rss_samples_needed
from companion.study.command import study_results
from companion.study.engine import row_commands, run_study, sim_command
from companion.study.outputs import write_study_outputs
from companion.study.pool import Where
from companion.study.records import BASE_COLUMNS, RunRecord, record_from_json, record_to_json
from companion.study.spec import SPECS_DIR, SpecError, load_study, read_spec, study_from_dict
from companion.study.summary import RSS_RESULT_KEYS, summarize_rss
from companion.study.worker import outside_area_m

REPO = Path(__file__).resolve().parents[1]
RSS_SPEC = SPECS_DIR / "rss.yaml"


def test_the_rss_spec_is_the_issue_s_study() -> None:
    st = load_study("rss", runs=3)
    assert (st.name, st.table, st.seed, st.runs) == ("rss", "rss", 1, 3)
    assert [s.name for s in st.table_scenarios] == ["known", "unknown"]
    assert [r.name for r in st.rows] == ["fixed_alt", "free_alt"]
    assert st.row("fixed_alt").config.vehicle.altitude_bounds_m == (10.0, 10.0)
    assert st.row("free_alt").config.vehicle.altitude_bounds_m == (4.0, 15.0)
    priors = load_config(REPO / "configs" / "rss.yaml").measurement.rss
    runs = {r.key: r for r in st.run_list()}
    for i in range(3):
        known, unknown = runs[("known", "free_alt", i)], runs[("unknown", "fixed_alt", i)]
        # paired: the same target, path loss and noise seed run for run
        assert (known.target_ne_m, known.sim_seed, known.draws) == (unknown.target_ne_m, unknown.sim_seed,
                                                                    unknown.draws)
        n, e = known.target_ne_m
        assert -35.0 <= n <= 35.0 and -35.0 <= e <= 35.0
        p0, n_exp = dict(known.draws)["sim.truth_p0_dbm"], dict(known.draws)["sim.truth_path_loss_exponent"]
        assert -50.0 <= p0 <= -30.0 and 1.8 <= n_exp <= 3.2
        k_cfg, u_cfg = st.run_config(known), st.run_config(unknown)
        for cfg in (k_cfg, u_cfg):
            assert (cfg.sim.truth_p0_dbm, cfg.sim.truth_path_loss_exponent, cfg.sim.truth_sigma_db) == (
                p0, n_exp, 3.0)
            m = cfg.measurement
            assert (m.kind, m.rate_hz, m.rss.sigma_db, cfg.termination.radius_m,
                    cfg.termination.max_time_s) == ("rss", 2.0, 3.0, 2.0, 400.0)
        r = k_cfg.measurement.rss
        assert (r.p0_dbm, r.p0_spread_db) == (p0, 0.0)
        assert (r.path_loss_exponent, r.path_loss_exponent_spread) == (n_exp, 0.0)
        assert u_cfg.measurement.rss == priors
    # the draws differ from run to run
    assert len({dict(r.draws)["sim.truth_p0_dbm"] for r in runs.values()}) == 3


def _spec(**scenario: Any) -> dict[str, Any]:
    data = read_spec(RSS_SPEC)
    data["scenarios"] = [dict(data["scenarios"][0], **scenario)]
    return data


@pytest.mark.parametrize(("scenario", "path", "words"), [
    ({"overrides": {"measurement.rss.p0_dbm": {"same_as": "sim.truth_p0"}}},
     "scenarios.known.overrides.measurement.rss.p0_dbm.same_as", "must name one of the scenario's draws"),
    ({"draws": {"sim.truth_path_loss_exponent": {"uniform": [0.2, 3.0]}}, "overrides": {}},
     "scenarios.known.draws.sim.truth_path_loss_exponent", "must be > 0.5"),
    ({"draws": {"sim.truth_p0_dbmm": -40.0}, "overrides": {}}, "scenarios.known.draws.sim.truth_p0_dbmm",
     "unknown key"),
    ({"overrides": {"measurement.rss.path_loss_exponent_spread": 2.0}},
     "scenarios.known.overrides.measurement.rss.path_loss_exponent_spread", "must be below"),
    ({"overrides": {"sim.truth_p0_dbm": -40.0}}, "scenarios.known.overrides.sim.truth_p0_dbm",
     "is drawn too"),
    ({"draws": {}}, "scenarios.known.draws", "non-empty mapping"),
])
def test_a_bad_scenario_is_refused_with_the_key_path(scenario: dict[str, Any], path: str, words: str) -> None:
    with pytest.raises(SpecError) as info:
        study_from_dict(_spec(**scenario), source=RSS_SPEC)
    assert info.value.path == path and words in info.value.reason


def test_bad_pairs_tables_and_same_as_outside_a_scenario_are_refused() -> None:
    data = read_spec(RSS_SPEC)
    data["scenarios"][1]["draws"] = {"sim.truth_p0_dbm": {"uniform": [-60.0, -30.0]},
                                     "sim.truth_path_loss_exponent": {"uniform": [1.8, 3.2]}}
    with pytest.raises(SpecError, match=r"^scenarios.unknown.paired_with: .*same target, sigma_m and draws"):
        study_from_dict(data, source=RSS_SPEC)
    data = read_spec(RSS_SPEC)
    data["scenarios"][1]["paired_with"] = "nobody"
    with pytest.raises(SpecError, match=r"^scenarios.unknown.paired_with: must name a scenario given before"):
        study_from_dict(data, source=RSS_SPEC)
    data = read_spec(RSS_SPEC)
    data["table"] = "paper"
    with pytest.raises(SpecError, match=r"^table: must be one of default, rss"):
        study_from_dict(data, source=RSS_SPEC)
    data = read_spec(RSS_SPEC)
    data["rows"]["fixed_alt"]["measurement.rss.p0_dbm"] = {"same_as": "sim.truth_p0_dbm"}
    with pytest.raises(SpecError, match=r"^rows.fixed_alt.measurement.rss.p0_dbm: \{same_as: KEY\}"):
        study_from_dict(data, source=RSS_SPEC)
    data = read_spec(RSS_SPEC)
    data["rows"]["free_alt"]["vehicle.min_altitude_m"] = 16.0
    with pytest.raises(SpecError, match=r"^rows.free_alt.vehicle.min_altitude_m: must be <= max_altitude_m"):
        study_from_dict(data, source=RSS_SPEC)


def test_the_rss_bound_by_hand() -> None:
    # n = 2, sigma = 3 dB, s = 0.54 m: N >= 8 h^2 sigma^2 (ln 10)^2 / (100 n^2 s^2)
    ln10sq = math.log(10.0) ** 2
    assert 8 * 100 * 9 * ln10sq / (100 * 4 * 0.54**2) == pytest.approx(327.27, abs=0.01)
    assert rss_samples_needed(2.0, 3.0, 10.0, 0.54) == 328
    assert 8 * 16 * 9 * ln10sq / (100 * 4 * 0.54**2) == pytest.approx(52.36, abs=0.01)
    assert rss_samples_needed(2.0, 3.0, 4.0, 0.54) == 53
    cfg = config_from_dict({
        "measurement": {"kind": "rss", "rate_hz": 2.0, "rss": {"path_loss_exponent": 2.0, "sigma_db": 3.0}},
        "termination": {"max_sigma_m": 0.54, "radius_m": 2.0}, "vehicle": {"max_speed_m_s": 1.0,
                                                                           "max_accel_m_s2": 1.0}})
    # target 50 m away, circle of radius 10: 40 m at 1 m/s after 1 s of acceleration (+0.5 s), 328 / 2 Hz
    assert rss_bound_s(cfg, (30.0, 40.0)) == pytest.approx(40.5 + 164.0)
    free = replace_path(replace_path(cfg, "vehicle.min_altitude_m", 4.0), "vehicle.max_altitude_m", 15.0)
    assert rss_bound_s(free, (30.0, 40.0)) == pytest.approx(46.5 + 26.5)
    # the simulated beacon's truth gives n and sigma; the termination rule's minimum count holds
    truth = replace_path(replace_path(cfg, "sim.truth_path_loss_exponent", 4.0), "sim.truth_sigma_db", 1.0)
    assert rss_bound_s(truth, (3.0, 4.0)) == pytest.approx(0.0 + 10 / 2.0)  # ceil(9.1) = 10 samples


def test_the_best_circle_is_where_the_model_s_gradient_is_largest() -> None:
    n, h = 2.6, 7.0
    rho = np.linspace(0.1, 40.0, 4000)

    def rss(r: np.ndarray) -> np.ndarray:
        return -40.0 - 10.0 * n * np.log10(np.sqrt(r**2 + h**2))

    g = np.abs(np.gradient(rss(rho), rho))  # d RSS / d horizontal distance
    assert rho[np.argmax(g)] == pytest.approx(h, abs=0.02)
    g_best = 10.0 * n / (2.0 * h * math.log(10.0))
    assert g.max() == pytest.approx(g_best, rel=1e-4)
    # evenly spread directions on the circle: J = N g*^2 / (2 sigma^2) I, lambda_min is half the trace
    sigma, n_samples = 3.0, 400
    ang = np.linspace(0.0, 2 * np.pi, n_samples, endpoint=False)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    j = (g_best**2 / sigma**2) * u.T @ u
    lam = np.linalg.eigvalsh(j)
    assert lam[0] == pytest.approx(n_samples * g_best**2 / (2 * sigma**2), rel=1e-9)
    need = rss_samples_needed(n, sigma, h, 0.5)
    assert 1.0 / math.sqrt(need * g_best**2 / (2 * sigma**2)) <= 0.5 < 1.0 / math.sqrt(
        (need - 1) * g_best**2 / (2 * sigma**2))


def _rec(i: int, **kw: Any) -> RunRecord:
    base: dict[str, Any] = {
        "scenario": "known", "variant": "fixed_alt", "index": i, "target_north_m": 1.0, "target_east_m": 2.0,
        "sigma_m": 0.1, "sim_seed": 7, "localized": True, "t_f_s": 100.0, "eloc_tf_m": 0.5, "eloc20_m": 3.0,
        "bound_s": 50.0, "estimate_north_m": 1.0, "estimate_east_m": 2.0, "estimate_sigma_m": 0.4,
        "replans": 3, "planner_failures": 0, "ipopt_iterations": 30, "outside_area_m": 0.0}
    base.update(kw)
    return RunRecord(**base)


def test_the_rss_table_s_statistics() -> None:
    recs = [_rec(0),
            _rec(1, t_f_s=200.0, eloc_tf_m=2.5, estimate_sigma_m=1.0, bound_s=70.0),  # > r_t, < 3 sigma
            _rec(2, localized=False, t_f_s=400.0, eloc_tf_m=1.5, estimate_sigma_m=0.3),  # 1.5 > 0.9
            _rec(3, outside_area_m=4.2, eloc_tf_m=math.nan, estimate_sigma_m=math.nan)]  # no estimate
    row = summarize_rss(recs, lambda r: 2.0)
    assert list(row)[:len(RSS_RESULT_KEYS)] == list(RSS_RESULT_KEYS)
    assert (row["runs"], row["localized"], row["within_rt"]) == (4, 3, 2)
    assert row["mean_tf_s"] == pytest.approx(200.0) and row["median_tf_s"] == pytest.approx(150.0)
    assert row["p90_tf_s"] == pytest.approx(np.percentile([100, 200, 400, 100], 90))
    assert (row["error_over_3sigma"], row["error_over_3sigma_runs"]) == (2, [2, 3])
    assert (row["outside_area"], row["outside_area_runs"]) == (1, [3])
    assert row["mean_bound_s"] == pytest.approx(55.0)
    assert row["max_eloc_tf_m"] is None  # a run without an estimate: n/a
    assert summarize_rss(recs[:3], lambda r: 2.0)["max_eloc_tf_m"] == 2.5


def test_outside_area_is_measured_beyond_the_margin() -> None:
    cfg = config_from_dict({"estimator": {"area_margin_m": 10.0}})  # area +-35 m
    est = np.array([[np.nan, np.nan], [0.0, 0.0], [44.0, 0.0], [0.0, -47.0], [49.0, 48.0]])
    assert outside_area_m(cfg, est[:3]) == 0.0
    assert outside_area_m(cfg, est[:4]) == pytest.approx(2.0)
    assert outside_area_m(cfg, est) == pytest.approx(math.hypot(4.0, 3.0))
    assert outside_area_m(cfg, est[:1]) == 0.0


def test_a_record_keeps_its_draws_and_an_older_record_still_reads() -> None:
    r = _rec(0, draws=(("sim.truth_p0_dbm", -41.5), ("sim.truth_path_loss_exponent", 2.25)))
    assert record_from_json(json.loads(json.dumps(record_to_json(r)))) == r
    old = {k: v for k, v in record_to_json(r).items() if k not in ("draws", "outside_area_m")}
    back = record_from_json(old)
    assert back.draws == () and math.isnan(back.outside_area_m)


def test_a_run_s_command_flies_its_configuration(tmp_path: Path) -> None:
    st = load_study("rss", runs=1)
    cmds = row_commands(st, tmp_path)
    for run in st.run_list():
        cmd = sim_command(run, st.run_config(run), cmds[run.row])
        assert " --set measurement.rss.p0_dbm=" in cmd or run.scenario == "unknown"
        args = cli.build_parser().parse_args(cmd.split()[1:])
        cfg = load_config(args.config)
        cfg = replace_path(cfg, "measurement.sigma_m", args.sigma)
        assert apply_overrides(cfg, args.set) == st.run_config(run)
        assert args.target == [run.target_ne_m] and args.seed == run.sim_seed  # --target repeats: one beacon


SMALL = {"runs": 2, "overrides": {"termination.max_time_s": 20.0}}


def _small_study(tmp_path: Path) -> Any:
    data = read_spec(RSS_SPEC)
    data["overrides"] = dict(data["overrides"], **SMALL["overrides"])
    data["config"] = str(REPO / "configs" / "rss.yaml")
    spec = tmp_path / "rss_small.yaml"
    spec.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return load_study(spec, runs=SMALL["runs"])


def test_the_same_bytes_on_one_and_two_workers(tmp_path: Path) -> None:
    st = _small_study(tmp_path)
    files = []
    for workers in (1, 2):
        out_dir = tmp_path / f"w{workers}"
        out = run_study(st, Where(workers), out_dir=out_dir)
        assert out.workers == workers and not out.failures
        write_study_outputs(out, study_results(out), out_dir, figures=workers == 2)
        files.append({n: (out_dir / n).read_bytes() for n in ("results.json", "runs.csv")})
    assert files[0] == files[1]
    results = json.loads(files[0]["results.json"])
    assert list(results) == ["known", "unknown"] and all(list(v) == ["fixed_alt", "free_alt"]
                                                         for v in results.values())
    assert all(set(RSS_RESULT_KEYS) <= set(row) for v in results.values() for row in v.values())
    rows = list(csv.DictReader(io.StringIO(files[0]["runs.csv"].decode())))
    assert len(rows) == 8
    assert list(rows[0])[:len(BASE_COLUMNS)] == list(BASE_COLUMNS)
    assert {"outside_area_m", "sim.truth_p0_dbm", "sim.truth_path_loss_exponent"} <= set(rows[0])
    assert (tmp_path / "w2" / "fig_tf_vs_bound.png").stat().st_size > 10_000
