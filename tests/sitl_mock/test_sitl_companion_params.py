"""Every parameter the companion reads at start-up is in the mock's table, with the real
autopilot's default and type, and the companion's start-up requests all succeed on the mock."""

from __future__ import annotations

import asyncio

import pytest
from sitl_support import Harness, M, free_port
from timescale import mock_speedup, wall_s

from companion.mavlink.autopilot import ARDUPILOT_SAFETY, PX4_SAFETY, autopilot_for
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.link import Link
from sitl_mock import Flavour, MockConfig, MockSitl
from sitl_mock.params import ParamEncoding, decode_value

pytestmark = pytest.mark.timeout(60)

# name: (default, MAV_PARAM_TYPE) of PX4 v1.16 / ArduCopter 4.x
REAL_DEFAULTS = {
    Flavour.PX4: {
        "COM_OF_LOSS_T": (1.0, M.MAV_PARAM_TYPE_REAL32),
        "COM_OBL_RC_ACT": (0, M.MAV_PARAM_TYPE_INT32),
        "COM_RCL_EXCEPT": (0, M.MAV_PARAM_TYPE_INT32),
    },
    Flavour.ARDUPILOT: {
        "GUID_TIMEOUT": (3.0, M.MAV_PARAM_TYPE_REAL32),
        "FENCE_ENABLE": (0, M.MAV_PARAM_TYPE_INT8),
        "FENCE_ACTION": (1, M.MAV_PARAM_TYPE_INT8),
        "FENCE_RADIUS": (300.0, M.MAV_PARAM_TYPE_REAL32),
    },
}
COMPANION_READS = {Flavour.PX4: PX4_SAFETY, Flavour.ARDUPILOT: ARDUPILOT_SAFETY}


@pytest.mark.parametrize("flavour", list(Flavour))
def test_real_defaults_cover_what_the_companion_reads(flavour: Flavour) -> None:
    assert {c.name for c in COMPANION_READS[flavour]} <= set(REAL_DEFAULTS[flavour])


@pytest.mark.parametrize(("flavour", "name"),
                         [(f, n) for f, table in REAL_DEFAULTS.items() for n in table])
def test_param_read_by_name_has_the_real_default_and_type(flavour: Flavour, name: str) -> None:
    h = Harness(MockConfig(flavour=flavour, beacon=None))
    h.send(h.tx.param_request_read_encode(1, 1, name.encode(), -1))
    (v,) = h.take("PARAM_VALUE")
    default, param_type = REAL_DEFAULTS[flavour][name]
    encoding = ParamEncoding.BYTEWISE if flavour is Flavour.PX4 else ParamEncoding.C_CAST
    assert v.param_type == param_type
    assert decode_value(v.param_value, param_type, encoding) == pytest.approx(default)


@pytest.mark.parametrize("flavour", list(Flavour))
def test_companion_startup_requests_all_succeed(flavour: Flavour) -> None:
    """The companion's start-up requests all succeed on the mock: every stream rate is set
    (PX4's ESTIMATOR_STATUS included) and every safety parameter reads (ArduPilot's
    FENCE_ACTION included)."""

    async def main() -> tuple[list[str], tuple[str, ...], set[str]]:
        port = free_port()
        cfg = MockConfig(flavour=flavour, beacon=None, ekf_delay_s=0.2, speedup=mock_speedup(2.0))
        async with Link(Endpoint(), f"udpin:127.0.0.1:{port}", link_timeout_s=wall_s(2.0)) as link, \
                MockSitl(cfg, f"udpout:127.0.0.1:{port}"):
            await link.wait_link_up(wall_s(5.0))
            ap = autopilot_for(link, command_timeout_s=wall_s(1.0))
            failures = await ap.request_streams()
            report = await ap.read_safety_params()
            return failures, report.warnings, set(report.values)

    failures, warnings, read = asyncio.run(main())
    assert failures == []
    assert not [w for w in warnings if "could not be read" in w], warnings
    assert read == {c.name for c in COMPANION_READS[flavour]}
