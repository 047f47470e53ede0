"""sitl_mock test configuration.

tests/ is on sys.path (rootdir conftest, no __init__.py), so this very folder, tests/sitl_mock,
would be importable as an empty namespace package named `sitl_mock` and shadow the real one
(the editable install's finder runs after the path finder). Putting the repository root first
on sys.path makes `import sitl_mock` find the real package.
"""

from __future__ import annotations

import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[2])
if sys.path[:1] != [_ROOT]:
    sys.path.insert(0, _ROOT)
_mod = sys.modules.get("sitl_mock")
if _mod is not None and getattr(_mod, "__file__", None) is None:
    del sys.modules["sitl_mock"]  # the namespace package made from this folder
