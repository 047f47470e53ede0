"""One documented exception tree for the companion.

``CompanionError`` is the root. Below it, errors are split by whose fault they are
(after h11's Local/Remote split and MAVSDK's ``OffboardError(result, origin)``):

- ``ConfigError``: the user's configuration is wrong (bad key, bad value); raised at start-up.
- ``InputError``: a value that came from outside (a measurement, a log file) is unusable.
- ``VehicleError``: the vehicle or the link did something we cannot work around:
  ``CommandRejected`` (the autopilot refused), ``CommandTimeout`` (no COMMAND_ACK in time),
  ``LinkLost`` (no heartbeat).
- ``PlanningError``: the planner could not produce a trajectory (callers fall back, never crash).
"""

from __future__ import annotations


class CompanionError(Exception):
    """Root of every exception the companion raises on purpose."""


class ConfigError(CompanionError, ValueError):
    """The configuration is invalid. ``path`` is the dotted key path, ``reason`` why."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}" if path else reason)


class InputError(CompanionError, ValueError):
    """An input from outside (measurement, log, command-line value) is invalid."""


class VehicleError(CompanionError):
    """The vehicle or the link failed in a way the companion cannot work around."""


class CommandRejected(VehicleError):
    """The autopilot answered a command with a result other than ACCEPTED."""

    def __init__(self, command: int | str, result: int | str, detail: str = "") -> None:
        self.command = command
        self.result = result
        self.detail = detail
        msg = f"command {command} rejected: {result}"
        super().__init__(f"{msg} ({detail})" if detail else msg)


class CommandTimeout(VehicleError):
    """No COMMAND_ACK arrived within the timeout after all retries."""

    def __init__(self, command: int | str, attempts: int, timeout_s: float) -> None:
        self.command = command
        self.attempts = attempts
        self.timeout_s = timeout_s
        # No ACK at all: each command or its ACK was lost on the link, or the autopilot ignored
        # the command; a reason built from this error names both, so that it points at the link.
        super().__init__(f"command {command}: no ACK after {attempts} attempt(s) of {timeout_s:g} s "
                         "(lost on the link, or ignored by the autopilot)")


class LinkLost(VehicleError):
    """No heartbeat from the autopilot within the configured time."""


class PlanningError(CompanionError):
    """The planner failed to produce a usable trajectory; the caller falls back."""
