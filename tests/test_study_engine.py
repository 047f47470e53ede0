"""The batch engine on a tiny study: the same bytes whoever flies it, resume, a failing run, a lost worker.

The study: two rows (with and without FIM) x (scenario A, 3 runs + a figure run), t_max cut to
12 s, so that a run takes a fraction of a second, and the solver's wall-time limit raised so
that a solve slowed down by a loaded machine (a worker restarting beside it) is not a failure.
The reference is the batch flown in this process; a 2-process pool and a Dask LocalCluster
of 2 workers must write the same ``results.json`` and ``runs.csv`` byte for byte, and so must
a batch interrupted and started again. The Dask tests need ``dask[distributed]`` (the ``test``
extra installs it).
"""

from __future__ import annotations

import json
import logging
import os
import signal
from pathlib import Path
from typing import Any

import pytest
import yaml

import companion.cli.main as cli
import companion.study.sim as sim_module
from companion.study import paper
from companion.study.engine import Batch, Entry, StudyOutcome, run_study
from companion.study.outputs import write_study_outputs
from companion.study.pool import Where
from companion.study.spec import Study, load_study
from companion.study.summary import summarize_all

SPEC: dict[str, Any] = {
    "study": "tiny", "runs": 3, "seed": 5, "config": str(paper.PAPER_CONFIG),
    "overrides": {"termination.max_time_s": 12.0, "planner.solver.max_wall_time_s": 60.0},
    "rows": {"nofim": {"planner.fim": False}, "fim": {"planner.fim": True}},
    "scenarios": [{"name": "A", "target": "area", "sigma_m": 0.1},
                  {"name": "F", "target": [-25.0, 15.0], "sigma_m": 0.1, "runs": 1, "figures": True}],
}
MISSIONS = 8


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("spec") / "tiny.yaml"
    p.write_text(yaml.safe_dump(SPEC, sort_keys=False), encoding="utf-8")
    return p


@pytest.fixture(scope="module")
def study(spec_file: Path) -> Study:
    st = load_study(spec_file)
    assert st.missions == MISSIONS
    return st


def _files(outcome: StudyOutcome, out_dir: Path) -> dict[str, bytes]:
    write_study_outputs(outcome, summarize_all(outcome.records), out_dir, figures=False)
    return {n: (out_dir / n).read_bytes() for n in ("results.json", "runs.csv")}


@pytest.fixture(scope="module")
def inline(study: Study, tmp_path_factory: pytest.TempPathFactory) -> tuple[StudyOutcome, dict[str, bytes]]:
    d = tmp_path_factory.mktemp("inline")
    out = run_study(study, Where(1), out_dir=d)
    return out, _files(out, d)


def test_inline_batch(inline: tuple[StudyOutcome, dict[str, bytes]], study: Study) -> None:
    out, files = inline
    assert (out.flown, out.reused, out.workers) == (MISSIONS, 0, 1)
    assert [(r.scenario, r.variant, r.index) for r in out.records] == [
        ("A", v, i) for v in ("nofim", "fim") for i in range(3)]
    assert not out.failures and all(r.t_f_s <= 12.0 for r in out.records)
    assert set(out.figure_runs["F"]) == {"nofim", "fim"}
    results = json.loads(files["results.json"])
    assert list(results) == ["A"] and list(results["A"]) == ["fim", "nofim"]
    lines = (out.out_dir / "runs.jsonl").read_text(encoding="utf-8").splitlines()  # type: ignore[operator]
    assert len(lines) == 1 + MISSIONS


Inline = tuple[StudyOutcome, dict[str, bytes]]


def test_same_bytes_on_a_pool_and_on_a_local_cluster(study: Study, inline: Inline, tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    pool = run_study(study, Where(2))
    assert pool.workers == 2
    assert pool.records == inline[0].records
    assert _files(pool, tmp_path / "pool") == inline[1]
    dask = run_study(study, Where(2, "local:2"))
    assert dask.workers == 2
    assert _files(dask, tmp_path / "dask") == inline[1]


def test_an_interrupted_batch_flies_only_what_is_missing(spec_file: Path, study: Study, tmp_path: Path,
                                                         inline: tuple[StudyOutcome, dict[str, bytes]],
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "o"
    seen: list[Entry] = []

    def ctrl_c_after_three(e: Entry) -> None:
        seen.append(e)
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(study, Where(1), out_dir=out_dir, on_result=ctrl_c_after_three)
    assert len((out_dir / "runs.jsonl").read_text(encoding="utf-8").splitlines()) == 1 + 3
    batch = Batch(study, out_dir)
    assert len(batch.done) == 3 and len(batch.todo) == MISSIONS - 3
    batch.close()
    rc = cli.main(["study", str(spec_file), "--workers", "1", "--out", str(out_dir)])
    text = capsys.readouterr().out
    assert rc == 0
    assert f"3 runs already done, {MISSIONS - 3} to run on this process" in text
    assert f"{MISSIONS} runs ({MISSIONS - 3} flown now, 3 already done)" in text
    assert "A         fim" in text  # the table
    assert {n: (out_dir / n).read_bytes() for n in ("results.json", "runs.csv")} == inline[1]
    assert len((out_dir / "runs.jsonl").read_text(encoding="utf-8").splitlines()) == 1 + MISSIONS
    for name in ("fig1_path.png", "fig_tf_by_row.png"):  # the figure runs' series survive in the file
        assert (out_dir / name).stat().st_size > 10_000
    # another seed in the same directory is refused, not mixed in
    rc = cli.main(["study", str(spec_file), "--seed", "6", "--workers", "1", "--out", str(out_dir)])
    err = capsys.readouterr().err
    assert rc == 2 and "holds the runs of study 'tiny' (seed 5" in err and "Traceback" not in err


def test_a_run_that_raises_is_recorded_with_its_command_and_the_batch_goes_on(
        spec_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        inline: tuple[StudyOutcome, dict[str, bytes]], capsys: pytest.CaptureFixture[str]) -> None:
    bad = next(r for r in inline[0].records if r.variant == "fim" and r.index == 1)
    real = sim_module.simulate

    def simulate(cfg: Any, target: Any, seed: int, **kw: Any) -> Any:
        if seed == bad.sim_seed and cfg.planner.fim:
            raise FloatingPointError("injected")
        return real(cfg, target, seed, **kw)

    monkeypatch.setattr(sim_module, "simulate", simulate)  # flown in this process (--workers 1)
    out_dir = tmp_path / "o"
    rc = cli.main(["study", str(spec_file), "--workers", "1", "--out", str(out_dir)])
    text = capsys.readouterr().out
    assert rc == 1
    assert "1 run(s) raised" in text and "A/fim/1: FloatingPointError: injected" in text
    lines = [json.loads(x) for x in (out_dir / "runs.jsonl").read_text(encoding="utf-8").splitlines()[1:]]
    assert len(lines) == MISSIONS
    failed = [e for e in lines if e["record"]["error"]]
    assert [e["run"] for e in failed] == [["A", "fim", 1]]
    cmd = failed[0]["command"]
    assert cmd in text and f"--seed {bad.sim_seed}" in cmd and "configs/fim.yaml" in cmd
    results = json.loads((out_dir / "results.json").read_text(encoding="utf-8"))
    assert results["A"]["fim"]["errors"] == 1 and results["A"]["nofim"]["errors"] == 0
    # the command of a run flies it again, exactly
    monkeypatch.setattr(sim_module, "simulate", real)
    ok = next(e for e in lines if e["run"] == ["A", "nofim", 2])
    sim_json = tmp_path / "sim.json"
    cli.main([*ok["command"].split()[1:], "--json", str(sim_json)])
    capsys.readouterr()
    assert json.loads(sim_json.read_text(encoding="utf-8"))["t_f_s"] == ok["record"]["t_f_s"]


def test_a_killed_dask_worker_loses_no_run(study: Study, inline: Inline) -> None:
    distributed = pytest.importorskip("distributed")
    cluster_args = {"n_workers": 2, "threads_per_worker": 1, "processes": True, "dashboard_address": ":0",
                    "silence_logs": logging.ERROR}
    with distributed.LocalCluster(**cluster_args) as cluster, distributed.Client(cluster) as client:
        pids: dict[str, int] = client.run(os.getpid)
        killed: list[tuple[str, list[str]]] = []

        def kill_a_busy_worker(_: Entry) -> None:
            if killed:
                return
            busy = {a: list(keys) for a, keys in client.processing().items() if keys and a in pids}
            addr = next(iter(busy), next(iter(pids)))
            os.kill(pids[addr], signal.SIGKILL)
            killed.append((addr, busy.get(addr, [])))

        out = run_study(study, Where(0, cluster.scheduler_address), on_result=kill_a_busy_worker)
    assert len(killed) == 1
    assert killed[0][1], "the killed worker had no task: the test would not show a rescheduled run"
    assert not out.failures
    assert out.records == inline[0].records
    assert out.figure_records == inline[0].figure_records
