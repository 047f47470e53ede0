"""Bad configuration at the command line (issue #7 item 3): every invalid file makes
``companion run`` and ``companion sim`` exit non-zero with exactly one stderr line naming the
key path and the reason, before anything starts (no socket, no log directory).
The loader-level table is tests/test_config.py; this one goes through ``companion.cli.main.main``.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import pytest
import yaml
from test_link_review_config import REFUSED

import companion.cli.main as cli

LOG = "mission:\n  log_dir: {log_dir}\n"

# (id, file content (str: YAML + the log_dir section; bytes: raw), key path, reason fragment)
CASES: list[Any] = [
    ("unknown-top", "bogus: 1\n", "bogus", "unknown key"),
    ("unknown-depth2", "planner:\n  bogus: 1\n", "planner.bogus", "unknown key"),
    ("unknown-depth3", "planner:\n  solver:\n    bogus: 1\n", "planner.solver.bogus", "unknown key"),
    ("unknown-signing", "link:\n  signing:\n    key: abc\n", "link.signing.key", "unknown key"),
    ("wrong-type-int", "planner:\n  order: eight\n", "planner.order", "must be an integer"),
    ("wrong-type-bool", "link:\n  signing:\n    require_signed: maybe\n", "link.signing.require_signed",
     "must be true or false"),
    ("wrong-type-section", "planner: 7\n", "planner", "must be a mapping"),
    ("out-of-range", "link:\n  system_id: 300\n", "link.system_id", "must be <= 255"),
    ("out-of-range-neg", "measurement:\n  sigma_m: -1\n", "measurement.sigma_m", "must be > 0"),
    ("signing-link-id", "link:\n  signing:\n    link_id: 256\n", "link.signing.link_id", "must be <= 255"),
    ("non-finite", "measurement:\n  sigma_m: .nan\n", "measurement.sigma_m", "must be finite"),
    ("non-finite-inf", "termination:\n  max_time_s: .inf\n", "termination.max_time_s", "must be finite"),
    ("bad-enum", "link:\n  flavour: inav\n", "link.flavour", "must be one of"),
    ("bad-url", "link:\n  url: carrier-pigeon:1\n", "link.url", ""),
    ("long-beacon-name", "beacon:\n  range_name: ABCDEFGHIJK\n", "beacon.range_name", "1 to 10 characters"),
    ("duplicate-key-top", "planner: {}\nplanner: {}\n", "planner", "duplicate key"),
    ("duplicate-key-nested", "planner:\n  order: 7\n  order: 8\n", "planner.order", "duplicate key"),
    ("obstacle-missing-field", "area:\n  obstacles:\n    - {north_m: 10}\n", "area.obstacles[0].east_m",
     "missing (required)"),
    ("obstacle-empty", "area:\n  obstacles:\n    - {}\n", "area.obstacles[0].north_m", "missing (required)"),
    ("yaml-syntax", "planner:\n  order: [1,\n", "", "not valid YAML: expected ',' or ']'"),
    ("not-a-mapping", b"- 1\n- 2\n", "", "must be a mapping"),
    ("missing-file", None, "", "cannot read config file"),
    ("non-utf8", b"beacon:\n  range_name: \xff\xfe\n", "", "not UTF-8"),
]


# the configurations that load but cannot work (test_link_review_config.py), as files
CASES += [(name, yaml.safe_dump(config), key, reason) for name, config, key, reason in REFUSED]


class NoSockets:
    def __init__(self, *args: object, **kwargs: object) -> None:
        raise AssertionError("a socket was opened")


@pytest.mark.parametrize("command", ["run", "sim"])
@pytest.mark.parametrize(("content", "key", "reason"),
                         [c if hasattr(c, "marks") else pytest.param(*c[1:], id=c[0]) for c in CASES])
def test_invalid_config_one_line_nothing_started(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    command: str, content: str | bytes | None, key: str, reason: str,
) -> None:
    monkeypatch.chdir(tmp_path)  # the default log_dir "logs" would land here too
    log_dir = tmp_path / "mission_logs"
    path = tmp_path / "bad.yaml"
    if isinstance(content, str):
        path.write_text(content + LOG.format(log_dir=log_dir), encoding="utf-8")
    elif isinstance(content, bytes):
        path.write_bytes(content)
    monkeypatch.setattr(socket, "socket", NoSockets)
    rc = cli.main([command, "--config", str(path)])
    err = capsys.readouterr().err
    assert rc != 0
    lines = err.splitlines()
    assert len(lines) == 1, err
    prefix = "companion: config error: "
    assert lines[0].startswith(prefix)
    if key:
        assert lines[0].startswith(f"{prefix}{key}: "), lines[0]
    assert reason in lines[0]
    assert not log_dir.exists() and not (tmp_path / "logs").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == (["bad.yaml"] if content is not None else [])


def test_the_table_can_fail(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same file without the defect is accepted by the loader (so the table tests the defect)."""
    from companion.config.loader import load_config

    path = tmp_path / "ok.yaml"
    path.write_text("planner:\n  order: 7\n" + LOG.format(log_dir=tmp_path / "x"), encoding="utf-8")
    assert load_config(path).planner.order == 7
