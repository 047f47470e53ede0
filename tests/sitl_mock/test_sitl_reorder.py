"""Link fault ``reorder``: frames held back are overtaken by the ones behind them, none is lost."""

from __future__ import annotations

from collections import Counter

import pytest
from sitl_support import M

from sitl_mock import FaultConfig, Flavour, MockConfig, Simulation
from sitl_mock.cli import build_parser, config_from_args

DURATION_S = 10.0


def _frames_out(faults: FaultConfig, seed: int = 3) -> list[bytes]:
    """Every frame the mock sends in DURATION_S, plus those still queued (held back) at the end."""
    sim = Simulation(MockConfig(flavour=Flavour.PX4, seed=seed, faults=faults))
    out: list[bytes] = []
    n_steps = round(DURATION_S / sim.dt_s)
    for i in range(1, n_steps + 1):
        sim.advance(i * sim.dt_s)
        out += sim.data_to_send()
    queued = sorted(sim._outbound)
    sim._outbound = []
    out += [frame for _, _, frame in queued]
    return out


def _numbered(frames: list[bytes]) -> list[tuple[bytes, int]]:
    """(frame, how many times it occurred before): distinct keys for equal frames."""
    seen: Counter[bytes] = Counter()
    out = []
    for f in frames:
        out.append((f, seen[f]))
        seen[f] += 1
    return out


def test_reorder_changes_the_order_and_loses_nothing() -> None:
    plain = _frames_out(FaultConfig())
    mixed = _frames_out(FaultConfig(reorder=0.3, reorder_delay_s=0.05))
    assert len(plain) > 500
    # the same frames (as a multiset: a frame repeats only when its sequence number wraps) ...
    assert sorted(mixed) == sorted(plain)
    # ... in another order: many frames overtaken, as a MAVLink parser sees it too
    assert mixed != plain
    position = {key: i for i, key in enumerate(_numbered(plain))}
    ranks = [position[key] for key in _numbered(mixed)]
    overtaken = sum(1 for a, b in zip(ranks, ranks[1:], strict=False) if a > b)
    assert overtaken > 0.05 * len(plain)
    rx = M.MAVLink(None)
    rx.robust_parsing = True
    stamps = [m.time_boot_ms for f in mixed for m in rx.parse_buffer(f) or []
              if hasattr(m, "time_boot_ms")]  # simulated time of each stamped message, as sent
    assert len(stamps) > 300
    backwards = sum(1 for a, b in zip(stamps, stamps[1:], strict=False) if b < a)
    assert backwards > 0


def test_reorder_is_seeded() -> None:
    faults = FaultConfig(reorder=0.3)
    assert _frames_out(faults, seed=5) == _frames_out(faults, seed=5)
    assert _frames_out(faults, seed=5) != _frames_out(faults, seed=6)


def test_reorder_incoming_datagrams_overtake_and_all_arrive() -> None:
    sim = Simulation(MockConfig(flavour=Flavour.PX4, seed=2, beacon=None,
                                faults=FaultConfig(reorder=0.5, reorder_delay_s=0.05)))
    tx = M.MAVLink(None, srcSystem=1, srcComponent=191)
    rx = M.MAVLink(None)
    sent = list(range(60000, 60040))  # unsupported command ids: each gets one ACK naming it
    acks: list[int] = []
    for i, cmd in enumerate(sent):  # one command per physics step (20 ms < the 50 ms hold)
        sim.receive_data(tx.command_long_encode(1, 1, cmd, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx), sim.t_s)
        sim.advance((i + 1) * sim.dt_s)
        acks += [m.command for f in sim.data_to_send() for m in rx.parse_buffer(f) or []
                 if m.get_type() == "COMMAND_ACK"]
    sim.advance(sim.t_s + 0.2)
    acks += [m.command for f in sim.data_to_send() for m in rx.parse_buffer(f) or []
             if m.get_type() == "COMMAND_ACK"]
    assert sorted(acks) == sent
    assert acks != sent
    assert sim.reordered_in > 5


@pytest.mark.parametrize("bad", [{"reorder": 1.5}, {"reorder": -0.1}, {"reorder_delay_s": 0.0}])
def test_reorder_config_is_validated(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="reorder"):
        FaultConfig(**bad)


def test_reorder_cli_flags() -> None:
    args = build_parser().parse_args(["--connect", "udpin:127.0.0.1:0", "--reorder", "0.3",
                                      "--reorder-delay-ms", "80"])
    faults = config_from_args(args).faults
    assert faults.reorder == 0.3 and faults.reorder_delay_s == pytest.approx(0.08)
    default = config_from_args(build_parser().parse_args(["--connect", "udpin:127.0.0.1:0"])).faults
    assert default.reorder == 0.0 and default.reorder_delay_s == pytest.approx(0.05)
