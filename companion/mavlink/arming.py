"""When to send ARM, sans I/O: the autopilot's own readiness first, then a bounded retry.

An autopilot refuses to arm until its pre-arm checks pass, a few seconds after boot (recorded:
PX4 SITL answered MAV_RESULT_TEMPORARILY_REJECTED to an ARM sent 0.1 s after HOME_POSITION and
set MAV_SYS_STATUS_PREARM_CHECK in SYS_STATUS's health 3.1 s after boot; ArduCopter SITL set it
22.5 s after boot and answers a failed check with MAV_RESULT_FAILED and a "PreArm: ..."
STATUSTEXT). A companion started at boot with the autopilot (the systemd unit) meets this every
time, so: wait for the bit, send ARM, and while the answer is a refusal the checks may still
lift (TEMPORARILY_REJECTED, FAILED), back off and send it again until the deadline. The reason
given is the autopilot's latest warning text, not only the result code.

:class:`ArmGate` takes what the autopilot publishes (:meth:`observe`) and the answers to ARM
(:meth:`refused`), and says what to do at a given time (:meth:`next_step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from companion.mavlink.events import Event, SensorStatus, StatusText

NOT_CONFIRMED = "not confirmed by HEARTBEAT"

RETRYABLE = frozenset({"MAV_RESULT_TEMPORARILY_REJECTED", "MAV_RESULT_FAILED", NOT_CONFIRMED})
"""Refusals that mean "not yet": pre-arm checks failing (PX4, ArduPilot), or an ACCEPTED ARM
whose HEARTBEAT never showed it armed (lost on a lossy link)."""
TRY_ANYWAY_S = 8.0
"""With the pre-arm bit clear, ARM is still sent this often: an autopilot that never sets the bit
decides itself, and a refusal costs nothing."""
FIRST_BACKOFF_S = 0.5
MAX_BACKOFF_S = 4.0
MAV_SEVERITY_WARNING = 4

Action = Literal["arm", "wait", "give_up"]


@dataclass(frozen=True, slots=True)
class Step:
    action: Action
    until_s: float = math.inf  # "wait": the time to ask again (earlier if something arrives)
    reason: str = ""


class ArmGate:
    """The decision to send ARM, from the autopilot's pre-arm state and its answers."""

    def __init__(self, *, start_s: float, timeout_s: float, autopilot: tuple[int, int] | None) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
        self.deadline_s = start_s + timeout_s
        self.timeout_s = timeout_s
        self.autopilot = autopilot
        self.prearm_ok: bool | None = None  # None: the autopilot has not said (no SYS_STATUS yet)
        self.attempts = 0
        self.refusals: list[str] = []
        self.last_text = ""  # the autopilot's latest warning (the reason it gives)
        self._retry_at_s = start_s
        self._tried_s = start_s
        self._backoff_s = FIRST_BACKOFF_S

    def _ours(self, system: int, component: int) -> bool:
        return self.autopilot is None or (system, component) == self.autopilot

    def observe(self, event: Event) -> None:
        """SYS_STATUS's pre-arm bit and the autopilot's warning texts."""
        if isinstance(event, SensorStatus) and self._ours(event.system, event.component):
            self.prearm_ok = event.prearm_ok
        elif isinstance(event, StatusText) and self._ours(event.system, event.component) \
                and event.severity <= MAV_SEVERITY_WARNING and event.text.strip():
            self.last_text = event.text.strip()

    def refused(self, result: str, now_s: float) -> None:
        """ARM was answered ``result`` (a MAV_RESULT name) at ``now_s``."""
        self.refusals.append(result)
        self._retry_at_s = now_s + self._backoff_s
        self._backoff_s = min(2.0 * self._backoff_s, MAX_BACKOFF_S)
        if result not in RETRYABLE:
            self.deadline_s = now_s  # DENIED, UNSUPPORTED...: a retry will not change it

    def sent(self, now_s: float) -> None:
        self.attempts += 1
        self._tried_s = now_s

    def why(self) -> str:
        parts = []
        if self.refusals:
            parts.append(f"ARM refused {len(self.refusals)} time(s), last {self.refusals[-1]}")
        if self.prearm_ok is False:
            parts.append("pre-arm checks not passed (SYS_STATUS)")
        if self.last_text:
            parts.append(f"autopilot: {self.last_text!r}")
        return "; ".join(parts) or "no answer"

    def next_step(self, now_s: float) -> Step:
        """Arm now, wait (until when), or give up (with the reason)."""
        if now_s >= self.deadline_s:
            return Step("give_up", reason=f"{self.why()} (within {self.timeout_s:g} s)")
        if now_s < self._retry_at_s:
            return Step("wait", until_s=min(self._retry_at_s, self.deadline_s), reason="backing off")
        if self.prearm_ok is False and now_s - self._tried_s < TRY_ANYWAY_S:
            return Step("wait", until_s=min(now_s + 1.0, self.deadline_s),
                        reason="waiting for the pre-arm checks")
        return Step("arm")
