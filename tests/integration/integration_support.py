"""Helpers for the integration tests: decoded tlog frames, the mission's logs, checks at the mock.

Imported by ``conftest.py`` (the ``run_mission`` fixture) and by the test modules.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.app.recorder import tlog_frames
from companion.cli.main import DEFAULT_CONFIG
from companion.config import Config, replace_path
from companion.config.loader import load_config

COMPANION_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPONENT = 1
# Companion modes as the autopilots encode them (independent of companion/mavlink/autopilot.py):
# PX4 custom_mode = sub << 24 | main << 16, OFFBOARD is main mode 6; ArduCopter GUIDED is 4.
COMPANION_CUSTOM_MODE = {"px4": 6 << 16, "ardupilot": 4}
# The true error of a localized estimate stays under this many of its reported 1-sigma radii
# (see MissionRun.assert_error_within_reported_uncertainty).
ERROR_SIGMAS = 4.0


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded tlog record: the companion's receive/send time and the pymavlink message."""

    t: float
    msg: Any

    @property
    def type(self) -> str:
        return str(self.msg.get_type())

    @property
    def component(self) -> int:
        return int(self.msg.get_srcComponent())


@dataclass
class MissionRun:
    """What one mission left behind: report.json, the mock's stats, and the log directory."""

    flavor: str
    cfg: Config
    report: dict[str, Any]
    stats: dict[str, Any]
    out: Path
    log_dir: Path
    _frames: list[Frame] | None = field(default=None, repr=False)
    _records: list[dict[str, Any]] | None = field(default=None, repr=False)

    # ---------------------------------------------------------------- mission.jsonl

    @property
    def records(self) -> list[dict[str, Any]]:
        if self._records is None:
            lines = (self.log_dir / "mission.jsonl").read_text(encoding="utf-8").splitlines()
            self._records = [json.loads(line) for line in lines if line.strip()]
        return self._records

    def kind(self, kind: str) -> list[dict[str, Any]]:
        return [r for r in self.records if r["kind"] == kind]

    @property
    def states(self) -> list[dict[str, Any]]:
        """State records (old, new, event, reason, t = wall clock, mission_t)."""
        return self.kind("state")

    def first_state(self, new: str, old: str | None = None) -> dict[str, Any] | None:
        for r in self.states:
            if r["new"] == new and (old is None or r["old"] == old):
                return r
        return None

    @property
    def epoch(self) -> float:
        """Wall-clock time of the mission's t = 0 (jsonl ``t`` - ``mission_t``)."""
        r = self.records[0]
        return float(r["t"]) - float(r["mission_t"])

    # ---------------------------------------------------------------- flight.tlog

    @property
    def frames(self) -> list[Frame]:
        if self._frames is None:
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            out: list[Frame] = []
            for t, raw in tlog_frames(self.log_dir / "flight.tlog"):
                msgs = parser.parse_buffer(raw) or []
                out.extend(Frame(t, m) for m in msgs if m.get_type() != "BAD_DATA")
            self._frames = out
        return self._frames

    def sent(self, msg_type: str) -> list[Frame]:
        """Frames of ``msg_type`` the companion sent (source component 191)."""
        return [f for f in self.frames if f.type == msg_type and f.component == COMPANION_COMPONENT]

    def from_autopilot(self, msg_type: str) -> list[Frame]:
        return [f for f in self.frames if f.type == msg_type and f.component == AUTOPILOT_COMPONENT
                and f.msg.get_srcSystem() == 1]

    def setpoints(self) -> list[Frame]:
        return self.sent("SET_POSITION_TARGET_LOCAL_NED")

    def statustexts(self) -> list[tuple[float, str]]:
        return [(f.t, str(f.msg.text)) for f in self.sent("STATUSTEXT")]

    def position_at(self, t: float) -> tuple[float, float]:
        """The autopilot's LOCAL_POSITION_NED (north, east) nearest to wall time ``t``."""
        pos = self.from_autopilot("LOCAL_POSITION_NED")
        assert pos, "no LOCAL_POSITION_NED in the tlog"
        f = min(pos, key=lambda f: abs(f.t - t))
        return float(f.msg.x), float(f.msg.y)

    # ---------------------------------------------------------------- checks of the outcome

    def assert_error_within_reported_uncertainty(self) -> None:
        """The final estimate is within r_t of the truth, and its error agrees with the
        uncertainty the companion itself reported.

        ``localized`` needs the estimate's 1-sigma radius (major axis) under
        ``termination.max_sigma_m``, r_t / 3.7 in configs/default.yaml, so that honest noise
        ends a run more than r_t from the truth about once in 1000 runs, and more than
        ``ERROR_SIGMAS`` reported sigmas away at most 3 times in 10^4. A mirror-branch fix, a biased
        range/position pairing or an overconfident covariance fails one or the other.
        """
        rep = self.report
        err, sigma = rep["estimate_error_m"], rep["estimate"]["sigma_m"]
        assert sigma <= self.cfg.termination.max_sigma_m, rep["estimate"]
        assert err < self.cfg.termination.radius_m, (err, rep["estimate"])
        assert err < ERROR_SIGMAS * sigma, (err, rep["estimate"])

    # ---------------------------------------------------------------- checks at the mock

    def assert_setpoints_safe(self, *, allow_rejected: int = 0) -> None:
        """No NaN setpoint and none outside the limits or the search-area box, as the mock saw them.

        ``allow_rejected``: setpoints the mock may refuse for its mode, not for their content
        (ArduPilot ignores setpoints outside GUIDED, e.g. those in flight when it reboots)."""
        s, cfg = self.stats, self.cfg
        assert s["setpoints_received"] > 0
        assert s["setpoints_non_finite"] == 0, s
        assert s["setpoints_rejected"] <= allow_rejected, s
        assert s["setpoints_unsupported_frame"] == 0, s
        assert s["max_commanded_horizontal_speed_m_s"] <= cfg.vehicle.max_speed_m_s * 1.01, s
        assert s["max_commanded_accel_m_s2"] <= cfg.vehicle.max_accel_m_s2 * 1.01, s
        box = s["commanded_position_bbox"]
        assert box is not None
        a = cfg.area
        (n_lo, e_lo, _), (n_hi, e_hi, _) = box["min_ned_m"], box["max_ned_m"]
        assert a.north_min_m <= n_lo <= n_hi <= a.north_max_m, box
        assert a.east_min_m <= e_lo <= e_hi <= a.east_max_m, box


def mission_config(overrides: dict[str, Any] | None = None) -> Config:
    cfg = load_config(DEFAULT_CONFIG)
    for key, value in (overrides or {}).items():
        cfg = replace_path(cfg, key, value)
    return cfg
