"""Fuzzing both MAVLink receive paths (issue #7 item 1) with the generator of
``tools/fuzz_mavlink.py`` (which runs a million cases; here a few thousand, seeded).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink.endpoint import Endpoint
from tools.fuzz_mavlink import FIXED_UNIX_S, Generator, flying_mock, run

CASES = 3000


@pytest.fixture(scope="module")
def result():  # type: ignore[no-untyped-def]
    return run(CASES, seed=11)


def test_no_exception_escapes_and_everything_is_counted(result) -> None:  # type: ignore[no-untyped-def]
    by = {r.name: r for r in result.receivers}
    for r in result.receivers:
        assert r.exceptions == 0, r.first_exception
        assert r.non_finite_events == 0  # no NaN/inf leaves the companion's endpoint
        assert r.non_finite_state == 0  # the mock never flies one
        assert r.counters["bad"] > 0.5 * (result.mutations["crc"] + result.mutations["junk"])
    c, cs = by["companion"].counters, by["companion+signing"].counters
    assert c["frames"] >= 2 * CASES  # the sentinels, at least
    assert c["unknown"] > 0.5 * result.mutations["unknown_id"]
    assert c["invalid_values"] > 0  # NaN LOCAL_POSITION_NED, NAMED_VALUE_FLOAT, ... dropped
    for counters in (cs, by["mock+signing"].counters):
        assert counters["unsigned_rejected"] > 0.5 * result.mutations["mavlink1"]
        assert counters["bad_signature_rejected"] > 0.5 * result.mutations["garbage_signature"]
    assert cs["replay_rejected"] > 0  # "duplicate" of a correctly signed frame
    m = by["mock"].counters
    assert m["setpoints_non_finite"] > 0 and m["commands"] > 0  # the fuzz reached the handlers


def test_valid_frames_around_garbage_still_parse(result) -> None:  # type: ignore[no-untyped-def]
    """Sentinels before and after each garbage case come out. The few that do not were eaten by
    a signed frame cut inside its signature (MAVLink's signature is outside the CRC): without a
    key nothing can tell those bytes from a signature. With a key the endpoint resynchronises
    after a bad signature, so it loses fewer."""
    by = {r.name: r for r in result.receivers}
    for name, bound in (("companion", 0.015), ("companion+signing", 0.004), ("mock", 0.015),
                        ("mock+signing", 0.015)):
        assert result.lost(by[name]) <= bound * result.sentinels, name


def test_split_points_do_not_change_what_the_endpoint_sees() -> None:
    gen = Generator(5)
    data = b"".join(gen.case()[0] for _ in range(300))
    whole = Endpoint(clock=lambda: FIXED_UNIX_S)
    ev_whole = whole.receive_data(data, 0.0)
    rng = np.random.default_rng(5)
    pieces = Endpoint(clock=lambda: FIXED_UNIX_S)
    ev_pieces = []
    pos = 0
    while pos < len(data):
        n = int(rng.integers(1, 40))
        ev_pieces += pieces.receive_data(data[pos : pos + n], 0.0)
        pos += n
    assert repr(ev_pieces) == repr(ev_whole)  # repr: NaN parameter values compare unequal
    assert pieces.stats == whole.stats


def test_fuzzed_non_finite_setpoints_are_counted_and_never_flown() -> None:
    """OFFBOARD hover at (0, 0, -10); 30 % of the setpoints carry NaN/inf in a used field."""
    ap = flying_mock(None)
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    rng = np.random.default_rng(3)
    bad_values = [math.nan, math.inf, -math.inf]
    n_bad = 0
    before = ap.stats().setpoints_non_finite
    t = ap.t_s
    for _ in range(1500):
        fields = [0.0, 0.0, -10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # pos, vel, acc
        if rng.random() < 0.3:
            for i in rng.choice(9, size=int(rng.integers(1, 4)), replace=False):
                fields[int(i)] = bad_values[int(rng.integers(3))]
            n_bad += 1
        msg = tx.set_position_target_local_ned_encode(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 3072, *fields, 0.0, 0.0)
        ap.receive_data(msg.pack(tx), t)
        t += 0.02
        ap.step(t, 0.02)
        ap.data_to_send()
        s = ap.state
        assert all(math.isfinite(x) for x in s.pos_ned_m + s.vel_ned_m_s)
    assert ap.stats().setpoints_non_finite - before == n_bad > 300
    assert ap.mode.name == "OFFBOARD"  # the stream stayed alive; the old target held
    assert math.dist(ap.state.pos_ned_m, (0.0, 0.0, -10.0)) < 0.5
