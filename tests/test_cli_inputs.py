"""Every command with a file or path it cannot use: one line on stderr, exit 2, no traceback,
nothing created outside what the user named. Run as the user runs them: ``python -m companion``
in a subprocess, from a scratch directory.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120, check=False)


@pytest.fixture
def scratch(tmp_path: Path) -> Path:
    (tmp_path / "notes.txt").write_text("# not a tlog\n" * 400, encoding="utf-8")
    (tmp_path / "empty.tlog").write_bytes(b"")
    (tmp_path / "words.yaml").write_text("hello world\n", encoding="utf-8")
    (tmp_path / "adir").mkdir()
    return tmp_path


TLOG = str(ROOT / "tests" / "data" / "mock_ardupilot_mission.tlog")
PX4 = str(ROOT / "configs" / "px4.yaml")

CASES = [
    (["replay", "missing.tlog"], "missing.tlog: no such tlog"),
    (["replay", "adir"], "adir: is a directory, not a tlog"),
    (["replay", "notes.txt"], "notes.txt: not a tlog"),
    (["replay", "empty.tlog"], "empty.tlog: empty file, not a tlog"),
    (["replay", TLOG, "--json", "notes.txt/x.json"], "notes.txt is a file, not a directory"),
    (["replay", TLOG, "--json", "nodir/x.json"], "no directory nodir"),
    (["sim", "--json", "notes.txt/x.json"], "notes.txt is a file, not a directory"),
    (["sim", "--json", "nodir/deeper/x.json"], "no directory nodir/deeper"),
    (["sim", "--json", "adir"], "adir: is a directory"),
    (["sim", "--config", "missing.yaml"], "cannot read config file missing.yaml"),
    (["sim", "--config", "adir"], "cannot read config file adir: Is a directory"),
    (["sim", "--config", "words.yaml"], "config error: must be a mapping"),
    (["paper", "--out", "notes.txt/p", "--runs", "1"], "notes.txt is a file, not a directory"),
    (["study", "missing.yaml"], "no spec file"),
    (["study", "paper", "--out", "notes.txt/s"], "notes.txt is a file, not a directory"),
    (["bench", "planner", "--json", "nodir/x.json"], "no directory nodir"),
    (["bench", "stream", "--out", "notes.txt/b"], "notes.txt is a file, not a directory"),
    (["demo", "--out", "notes.txt/d"], "notes.txt is a file, not a directory"),
    (["run", "--config", PX4, "--log-dir", "notes.txt/logs"], "notes.txt is a file, not a directory"),
    (["run", "--config", "missing.yaml"], "cannot read config file missing.yaml"),
    (["run", "--config", PX4, "--url", "udpin:nohost"], "expected HOST:PORT"),
]


@pytest.mark.parametrize(("args", "said"), CASES, ids=[" ".join(a[:3]) for a, _ in CASES])
def test_a_bad_path_is_one_line_and_exit_2(scratch: Path, args: list[str], said: str) -> None:
    before = sorted(p.relative_to(scratch) for p in scratch.rglob("*"))
    res = run(args, scratch)
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and said in lines[0], res.stderr
    assert sorted(p.relative_to(scratch) for p in scratch.rglob("*")) == before  # nothing created


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file whatever its mode")
def test_an_unreadable_tlog_is_one_line_and_exit_2(scratch: Path) -> None:
    p = scratch / "locked.tlog"
    p.write_bytes(b"\0" * 100)
    p.chmod(0)
    res = run(["replay", "locked.tlog"], scratch)
    assert res.returncode == 2
    assert res.stderr.strip() == "companion: locked.tlog: cannot read it: Permission denied"
