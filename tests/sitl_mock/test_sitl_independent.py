"""sitl_mock stands alone: importing every one of its modules imports nothing from companion."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

PROBE = """
import importlib, pkgutil, sys
import sitl_mock
names = [m.name for m in pkgutil.walk_packages(sitl_mock.__path__, "sitl_mock.")]
for name in names:
    importlib.import_module(name)
print(" ".join(names))
print(" ".join(sorted(m for m in sys.modules if m == "companion" or m.startswith("companion."))))
"""


def test_no_sitl_mock_module_imports_companion() -> None:
    # a fresh interpreter: this test process has companion imported for other tests
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, check=True,
                         capture_output=True, text=True, timeout=60)
    walked, imported = (out.stdout.split("\n") + [""])[:2]
    assert {"sitl_mock.cli", "sitl_mock.autopilot.mock_autopilot"} <= set(walked.split())
    assert imported == ""
