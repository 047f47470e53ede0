"""The report names the first cause of a chain (companion/app/result.py, Causes)."""

from __future__ import annotations

from typing import Any

from companion.app.result import QUIET_BLAME_S, QUIET_NOTE_S, Causes


def _causes() -> tuple[Causes, list[tuple[str, dict[str, Any]]]]:
    logged: list[tuple[str, dict[str, Any]]] = []
    return Causes(lambda kind, **fields: logged.append((kind, fields))), logged


def test_the_reason_leads_with_the_first_cause_and_the_log_has_the_chain() -> None:
    c, logged = _causes()
    assert c.reason("not localized within t_max = 400 s") == "not localized within t_max = 400 s"
    c.note(10.0, "link quiet 1.4 s")
    c.note(10.5, "the autopilot left OFFBOARD for AUTO.LOITER")
    c.note(10.6, "the autopilot left OFFBOARD for AUTO.LOITER")  # a repeat is one cause
    assert c.reason("the autopilot left OFFBOARD for AUTO.LOITER") == \
        "link quiet 1.4 s -> the autopilot left OFFBOARD for AUTO.LOITER"
    assert [f["text"] for k, f in logged if k == "cause"] == [
        "link quiet 1.4 s", "the autopilot left OFFBOARD for AUTO.LOITER"]
    assert c.chain() == [{"time_s": 10.0, "cause": "link quiet 1.4 s"},
                         {"time_s": 10.5, "cause": "the autopilot left OFFBOARD for AUTO.LOITER"}]


def test_a_quiet_link_is_remembered_for_a_while_only() -> None:
    c, _ = _causes()
    for k in range(30):  # frames every 0.1 s
        c.link_tick(k * 0.1, 0.05)
    assert c.quiet_before(3.0) is None
    c.link_tick(4.0, 1.2)  # nothing for 1.2 s
    assert abs((c.quiet_before(4.0) or 0.0) - 1.2) < 1e-9  # still quiet
    c.link_tick(4.1, 0.0)  # a frame again: the gap was 1.3 s
    assert abs((c.quiet_before(4.5) or 0.0) - 1.3) < 1e-9
    assert c.quiet_before(4.1 + QUIET_BLAME_S + 0.01) is None
    c.link_tick(20.0, QUIET_NOTE_S / 2)  # a short gap is not a quiet link
    c.link_tick(20.1, 0.0)
    assert c.quiet_before(20.2) is None
