"""Command-line guards a user meets before anything flies: ``run`` needs the vehicle's config
(the demo's default config takes off on its own), targets must be finite, ``--set`` names the
keys it knows, a mission that hears no autopilot says what it heard instead, and a mission
without estimates still plots without warnings.
"""

from __future__ import annotations

import asyncio
import warnings
from pathlib import Path

import pytest

import companion.cli.main as cli
from companion.app.mission import Mission
from companion.app.report import plot_mission
from companion.config import replace_path
from companion.config.loader import load_config
from companion.errors import ConfigError


def test_run_requires_a_config(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--url", "udpin:127.0.0.1:0"])
    assert exc.value.code == 2
    assert "the following arguments are required: --config" in capsys.readouterr().err


@pytest.mark.parametrize("text", ["nan,0", "0,inf", "-inf,1"])
def test_a_target_must_be_finite(text: str) -> None:
    with pytest.raises(Exception, match="finite"):
        cli.parse_pair(text)


def test_set_of_an_unknown_key_lists_the_known_ones() -> None:
    cfg = load_config(cli.DEFAULT_CONFIG)
    with pytest.raises(ConfigError, match=r"planner\.ordr: unknown key \(known keys: .*\border\b"):
        replace_path(cfg, "planner.ordr", 8)


def test_no_autopilot_says_what_the_link_saw(tmp_path: Path) -> None:
    cfg = load_config(Path("configs/px4.yaml"))
    for key, value in (("link.url", "tcp:127.0.0.1:1"), ("link.connect_timeout_s", 1.0),
                       ("mission.log_dir", str(tmp_path))):
        cfg = replace_path(cfg, key, value)
    res = asyncio.run(Mission(cfg, log_dir=tmp_path / "m").run())
    assert not res.localized
    assert res.reason.startswith("no autopilot HEARTBEAT within 1 s; tcp:127.0.0.1:1: "), res.reason
    assert "nothing received" in res.reason


def test_a_mission_without_estimates_plots_without_warnings(tmp_path: Path) -> None:
    cfg = load_config(Path("configs/px4.yaml"))
    cfg = replace_path(cfg, "link.url", "tcp:127.0.0.1:1")
    cfg = replace_path(cfg, "link.connect_timeout_s", 0.5)
    res = asyncio.run(Mission(cfg, log_dir=tmp_path / "m").run())
    assert res.estimates == []
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # matplotlib's "No artists with labels"
        plot_mission(res, cfg, tmp_path / "mission.png")
    assert (tmp_path / "mission.png").stat().st_size > 0
