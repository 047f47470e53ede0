"""What the operator reads on the terminal: the live status line cut to the terminal's width,
log records on lines of their own above it, a "no HEARTBEAT yet" line every 10 s that names
the URL, the demo's safety warnings marked as expected for the mock, and a warning when the
true target or the estimate is outside the search area.
"""

from __future__ import annotations

import dataclasses
import io
import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

import companion.cli.area as cli
from companion.app.result import Status
from companion.cli import flight
from companion.cli.flight import NO_HEARTBEAT_EVERY_S, StatusLine
from companion.config.loader import load_config


def status(state: str = "SEARCH", t: float = 12.0) -> Status:
    return Status(state=state, elapsed_s=t, search_s=3.0, estimate_ne_m=(-24.9, 15.1), sigma_m=0.25,
                  distance_to_estimate_m=1.5, measurements=42)


@pytest.fixture
def root_handler() -> Iterator[tuple[io.StringIO, logging.StreamHandler[io.StringIO]]]:
    stream = io.StringIO()
    h = logging.StreamHandler(stream)
    h.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(h)
    try:
        yield stream, h
    finally:
        root.removeHandler(h)


def test_the_status_line_fits_the_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "60")
    out = io.StringIO()
    line = StatusLine(stream=out, tty=True)
    line(status())
    shown = out.getvalue().split("\x1b[2K")[-1]
    assert len(shown) == 59 and shown.endswith("…") and shown.startswith("SEARCH")
    monkeypatch.setenv("COLUMNS", "300")
    line(status())
    assert not out.getvalue().split("\x1b[2K")[-1].endswith("…")


def test_the_status_line_of_several_beacons_says_how_many_are_found_and_whose_estimate_it_is() -> None:
    out = io.StringIO()
    s = status()
    StatusLine(stream=out, tty=False)(dataclasses.replace(s, beacon_id=2, beacons=3, beacons_localized=1))
    line = out.getvalue()
    assert "found 1/3  estimate of 2 ( -24.9,   15.1) m" in line
    out = io.StringIO()
    StatusLine(stream=out, tty=False)(s)  # one beacon: as before
    assert "found" not in out.getvalue() and "estimate ( -24.9" in out.getvalue()


def test_a_log_record_is_printed_on_its_own_line_above_the_status_line(
        root_handler: tuple[io.StringIO, logging.StreamHandler[io.StringIO]]) -> None:
    stream, h = root_handler
    line = StatusLine(stream=stream, tty=True)
    line.install()
    try:
        line(status())
        logging.getLogger("companion.app.mission").warning("safety: something")
        line(status(t=12.5))
    finally:
        line.close()
    assert h.stream is stream  # given back
    text = stream.getvalue()
    # the status line is cleared, the record written with its newline, the status line redrawn
    rec = text.index("WARNING companion.app.mission: safety: something\n")
    assert text[rec - 5:rec] == "\r\x1b[2K"
    assert text[rec:].split("\n", 1)[1].startswith("SEARCH")
    for physical in text.split("\n"):  # no record glued to the end of a status line
        if "WARNING" in physical:
            assert physical.split("\r\x1b[2K")[-1].startswith("WARNING"), physical


def test_no_heartbeat_is_said_every_10_s_with_the_url() -> None:
    out = io.StringIO()
    line = StatusLine("udpin:0.0.0.0:14540", stream=out, tty=False)
    for k in range(61):  # the mission's status every 0.5 s for 30 s
        line(status("CONNECTING", t=0.5 * k))
    said = out.getvalue().splitlines()
    assert len(said) == 3 and NO_HEARTBEAT_EVERY_S == 10.0
    assert all(s.startswith("no HEARTBEAT yet from udpin:0.0.0.0:14540 after ") for s in said)
    assert "check that the autopilot is on" in said[0] and "link.url, --url" in said[0]
    assert [s.split(" after ")[1].split()[0] for s in said] == ["10", "20", "30"]


def test_the_demos_safety_warnings_are_marked_as_expected_with_the_mock(
        root_handler: tuple[io.StringIO, logging.StreamHandler[io.StringIO]]) -> None:
    stream, _ = root_handler
    log = logging.getLogger("companion.app.mission")
    with flight._mock_safety_note():
        log.warning("safety: %s", "COM_OBL_RC_ACT=0 with no RC")
        log.warning("stream request failed: x")
    log.warning("safety: %s", "outside the demo")
    lines = stream.getvalue().splitlines()
    assert lines[0].endswith(f"safety: COM_OBL_RC_ACT=0 with no RC ({flight.MOCK_SAFETY_NOTE})")
    assert flight.MOCK_SAFETY_NOTE not in lines[1] and flight.MOCK_SAFETY_NOTE not in lines[2]


def test_a_target_outside_the_area_is_warned_about(capsys: pytest.CaptureFixture[str]) -> None:
    cfg = load_config(Path("configs/default.yaml"))
    cli.warn_target_outside(cfg, (-25.0, 15.0))
    assert capsys.readouterr().err == ""
    cli.warn_target_outside(cfg, (100.0, 0.0))
    err = capsys.readouterr().err
    assert err.startswith("companion: warning: the target (100, 0) m is outside the search area "
                          "(north -35 to 35 m")
    assert cli.outside_area(cfg, 0.0, 35.5) is not None and cli.outside_area(cfg, 35.0, -35.0) is None


def test_an_estimate_outside_the_area_is_said_in_the_summary() -> None:
    cfg = load_config(Path("configs/default.yaml"))
    report = {"localized": False, "reason": "t_max reached", "time_to_localize_s": None,
              "estimate": {"north_m": 99.98, "east_m": 0.0, "sigma_m": 0.2, "lat": None, "lon": None},
              "estimate_error_m": None,
              "counters": {"accepted": 1, "rejected": 0, "unpaired": 0, "replans": 0, "planner_failures": 0,
                           "setpoints_sent": 0}}
    assert "warning       : the estimate is outside the search area" in flight.summarize(report, cfg)
    report["estimate"]["north_m"] = 0.0  # type: ignore[index]
    assert "warning" not in flight.summarize(report, cfg)


def test_a_printed_command_runs_as_printed(monkeypatch: pytest.MonkeyPatch) -> None:
    import shlex
    import subprocess

    from companion.study.command import as_printed, companion_command

    monkeypatch.setenv("PATH", "/usr/bin:/bin")  # the venv not active: no companion on PATH
    cmd = as_printed("companion sim --help")
    assert cmd.endswith(" sim --help") and cmd.split()[0] == companion_command() != "companion"
    res = subprocess.run(shlex.split(cmd), capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 0 and "--target" in res.stdout
    assert as_printed("python -m x") == "python -m x"
