"""The layer contracts (pyproject.toml, [tool.importlinter]) hold, and a wrong import breaks them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _tree(tmp_path: Path) -> Path:
    """A copy of the packages and the contracts, importable from ``tmp_path`` alone."""
    for pkg in ("companion", "sitl_mock"):
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=root, env=env, capture_output=True,
                          text=True, timeout=120, check=False)


@pytest.fixture(scope="module")
def lint_available() -> None:
    if not LINT_IMPORTS.exists():
        pytest.fail(f"{LINT_IMPORTS} is missing: install the test extra (pip install -e '.[test]')")


@pytest.mark.usefixtures("lint_available")
def test_the_tree_keeps_its_contracts(tmp_path: Path) -> None:
    out = _lint(_tree(tmp_path))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "BROKEN" not in out.stdout


@pytest.mark.usefixtures("lint_available")
@pytest.mark.parametrize(("module", "line", "contract"), [
    ("companion/maths/bernstein.py", "import pymavlink", "pymavlink only in companion.mavlink"),
    ("companion/estimation/least_squares.py", "import asyncio", "pure layers"),
    ("companion/planning/__init__.py", "import companion.app.mission", "companion layers"),
    ("sitl_mock/geo.py", "import companion.errors", "sitl_mock independent of companion"),
    ("companion/search/pipeline.py", "import aiohttp", "pure layers"),
])
def test_a_wrong_import_breaks_a_contract(tmp_path: Path, module: str, line: str, contract: str) -> None:
    root = _tree(tmp_path)
    path = root / module
    path.write_text(path.read_text(encoding="utf-8") + f"\n{line}  # a deliberate violation\n",
                    encoding="utf-8")
    out = _lint(root)
    assert out.returncode != 0
    broken = [ln for ln in out.stdout.splitlines() if ln.endswith("BROKEN")]
    assert any(contract in ln for ln in broken), out.stdout
