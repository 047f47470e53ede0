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


@pytest.mark.parametrize(("url", "timeout_s", "seen"), [
    # nobody listens on port 1: the transport's error, then what to check
    ("tcp:127.0.0.1:1", 1.0, "1 s; Connect call failed ('127.0.0.1', 1); nothing received: check that "
                             "the autopilot is on"),
    ("udpin://127.0.0.1:0", 0.5, "0.5 s; nothing received: check that the autopilot is on"),
])
def test_no_autopilot_names_the_url_what_the_link_saw_and_what_to_check(
        tmp_path: Path, url: str, timeout_s: float, seen: str) -> None:
    cfg = load_config(Path("configs/px4.yaml"))
    for key, value in (("link.url", url), ("link.connect_timeout_s", timeout_s),
                       ("mission.log_dir", str(tmp_path))):
        cfg = replace_path(cfg, key, value)
    res = asyncio.run(Mission(cfg, log_dir=tmp_path / "m").run())
    assert not res.localized
    assert res.reason.startswith(f"no autopilot HEARTBEAT on {url} within {seen}"), res.reason


def test_a_mission_that_flew_nothing_writes_no_empty_plot(tmp_path: Path) -> None:
    cfg = load_config(Path("configs/px4.yaml"))
    cfg = replace_path(cfg, "link.url", "tcp:127.0.0.1:1")
    cfg = replace_path(cfg, "link.connect_timeout_s", 0.5)
    res = asyncio.run(Mission(cfg, log_dir=tmp_path / "m").run())
    assert res.estimates == [] and res.path == []
    assert plot_mission(res, cfg, tmp_path / "mission.png") is False
    assert not (tmp_path / "mission.png").exists()


def test_a_path_without_estimates_plots_without_warnings(tmp_path: Path) -> None:
    cfg = load_config(Path("configs/px4.yaml"))
    cfg = replace_path(cfg, "link.url", "tcp:127.0.0.1:1")
    cfg = replace_path(cfg, "link.connect_timeout_s", 0.5)
    res = asyncio.run(Mission(cfg, log_dir=tmp_path / "m").run())
    res.path = [(1.0, 0.0, 0.0), (2.0, 1.0, 1.0)]
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # matplotlib's "No artists with labels"
        assert plot_mission(res, cfg, tmp_path / "mission.png") is True
    assert (tmp_path / "mission.png").stat().st_size > 0


def test_the_plot_and_the_report_use_mission_time_and_draw_the_stopping_bounds(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib.pyplot as plt

    from companion.app.report import build_report
    from companion.app.supervisor import Event, State, Transition

    cfg = load_config(Path("configs/px4.yaml"))
    cfg = replace_path(cfg, "link.url", "tcp:127.0.0.1:1")
    cfg = replace_path(cfg, "link.connect_timeout_s", 0.5)
    res = asyncio.run(Mission(cfg, log_dir=tmp_path / "m").run())
    res.path = [(4.0 + 0.5 * k, 0.1 * k, 0.2 * k) for k in range(40)]
    res.estimates = [(8.0 + 0.5 * k, -20.0, 10.0, 2.0 / (k + 1)) for k in range(30)]
    res.transitions = [Transition(6.0, State.ENGAGING, Event.ENGAGED, State.SEARCH, "")]
    res.localized, res.time_to_localize_s = True, 15.5
    figs: list[object] = []
    monkeypatch.setattr(plt, "close", figs.append)
    assert plot_mission(res, cfg, tmp_path / "mission.png")
    (fig,) = figs
    ax2 = fig.axes[1]  # type: ignore[attr-defined]
    assert ax2.get_xlabel() == "mission time [s]"
    lines = {ln.get_label(): ln for ln in ax2.get_lines()}
    assert list(lines["estimate 1-sigma"].get_xdata()) == [t for t, *_ in res.estimates]  # not shifted
    assert list(lines["search starts (t = 6.0 s)"].get_xdata()) == [6.0, 6.0]
    assert list(lines["localized"].get_xdata()) == [21.5, 21.5]
    bound = lines[f"1-sigma bound to stop ({cfg.termination.max_sigma_m:g} m)"]
    assert list(bound.get_ydata()) == [cfg.termination.max_sigma_m] * 2
    assert "at t = 21.5 s, 15.5 s into the search" in fig.axes[0].get_title()  # type: ignore[attr-defined]
    report = build_report(res, cfg)
    assert (report["search_start_s"], report["localized_at_s"], report["time_to_localize_s"]) == (
        6.0, 21.5, 15.5)
    monkeypatch.undo()
    plt.close("all")
