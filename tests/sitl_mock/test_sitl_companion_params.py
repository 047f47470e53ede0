"""Every parameter the companion reads at start-up is in the mock's table, with the real
autopilot's default and type, and the companion's start-up requests all succeed on the mock."""

from __future__ import annotations

import asyncio

import pytest
from sitl_support import Harness, M, free_port

from companion.mavlink.autopilot import ARDUPILOT_SAFETY, PX4_SAFETY, autopilot_for
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.link import Link
from sitl_mock import Flavor, MockConfig, MockSitl
from sitl_mock.params import ParamEncoding, decode_value

pytestmark = pytest.mark.timeout(60)

# name: (default, MAV_PARAM_TYPE) of PX4 v1.16 / ArduCopter 4.x
REAL_DEFAULTS = {
    Flavor.PX4: {
        "COM_OF_LOSS_T": (1.0, M.MAV_PARAM_TYPE_REAL32),
        "COM_OBL_RC_ACT": (0, M.MAV_PARAM_TYPE_INT32),
        "COM_RCL_EXCEPT": (0, M.MAV_PARAM_TYPE_INT32),
    },
    Flavor.ARDUPILOT: {
        "GUID_TIMEOUT": (3.0, M.MAV_PARAM_TYPE_REAL32),
        "FENCE_ENABLE": (0, M.MAV_PARAM_TYPE_INT8),
        "FENCE_ACTION": (1, M.MAV_PARAM_TYPE_INT8),
        "FENCE_RADIUS": (300.0, M.MAV_PARAM_TYPE_REAL32),
    },
}
COMPANION_READS = {Flavor.PX4: PX4_SAFETY, Flavor.ARDUPILOT: ARDUPILOT_SAFETY}


@pytest.mark.parametrize("flavor", list(Flavor))
def test_real_defaults_cover_what_the_companion_reads(flavor: Flavor) -> None:
    assert {c.name for c in COMPANION_READS[flavor]} <= set(REAL_DEFAULTS[flavor])


@pytest.mark.parametrize(("flavor", "name"),
                         [(f, n) for f, table in REAL_DEFAULTS.items() for n in table])
def test_param_read_by_name_has_the_real_default_and_type(flavor: Flavor, name: str) -> None:
    h = Harness(MockConfig(flavor=flavor, beacon=None))
    h.send(h.tx.param_request_read_encode(1, 1, name.encode(), -1))
    (v,) = h.take("PARAM_VALUE")
    default, param_type = REAL_DEFAULTS[flavor][name]
    encoding = ParamEncoding.BYTEWISE if flavor is Flavor.PX4 else ParamEncoding.C_CAST
    assert v.param_type == param_type
    assert decode_value(v.param_value, param_type, encoding) == pytest.approx(default)


@pytest.mark.parametrize("flavor", list(Flavor))
def test_companion_startup_requests_all_succeed(flavor: Flavor) -> None:
    """The companion used to log "could not set the rate of ESTIMATOR_STATUS" (PX4) and
    "FENCE_ACTION: could not be read" (ArduPilot) at every start against the mock."""

    async def main() -> tuple[list[str], tuple[str, ...], set[str]]:
        port = free_port()
        cfg = MockConfig(flavor=flavor, beacon=None, ekf_delay_s=0.2, speedup=2.0)
        async with Link(Endpoint(), f"udpin:127.0.0.1:{port}", link_timeout_s=2.0) as link, \
                MockSitl(cfg, f"udpout:127.0.0.1:{port}"):
            await link.wait_link_up(5.0)
            ap = autopilot_for(link, command_timeout_s=1.0)
            failures = await ap.request_streams()
            report = await ap.read_safety_params()
            return failures, report.warnings, set(report.values)

    failures, warnings, read = asyncio.run(main())
    assert failures == []
    assert not [w for w in warnings if "could not be read" in w], warnings
    assert read == {c.name for c in COMPANION_READS[flavor]}
