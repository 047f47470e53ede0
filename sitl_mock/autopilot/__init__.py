"""The mock autopilot: a sans-I/O state machine speaking MAVLink 2.

    ap = MockAutopilot(config)
    ap.receive_data(frame_bytes, now_s)     # decode, act, queue replies
    ap.step(now_s)                          # one physics step + timers + streams at now_s
    frames = ap.data_to_send()              # bytes to put on the wire

`now_s` is simulated seconds since the simulation started; the caller (`Simulation`) steps it at
the physics rate. Nothing here does I/O, sleeps or reads a clock. Undecodable frames are counted
(stats().bad_frames), never raised.

Behaviour per flavour is documented in README.md; the rules that matter to a companion:
- PX4: OFFBOARD is accepted when a setpoint arrived within COM_OF_LOSS_T (PX4's offboard
  check); in OFFBOARD no setpoint for COM_OF_LOSS_T triggers COM_OBL_RC_ACT
  (no RC: 0/1/2 -> Descend, reported as AUTO.LAND; 3 RTL; 4 Land; 5 Hold; 6/7 disarm).
- Both: arming is refused until the pre-arm checks pass, --ready-after s after (re)boot (PX4
  TEMPORARILY_REJECTED "Arming denied: Resolve system health failures first"; ArduPilot FAILED
  "PreArm: <check>"), and SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK health bit says so.
- ArduPilot: streams only HEARTBEAT/STATUSTEXT until asked; GUIDED setpoints move the vehicle
  only after MAV_CMD_NAV_TAKEOFF; a setpoint older than GUID_TIMEOUT has its velocity and
  acceleration zeroed and the vehicle holds its position target.

Modules, each a part that owns its state (the parts share `Vehicle`):
- `mock_autopilot`: `MockAutopilot`, which builds the parts, routes messages and commands to
  them and steps them;
- `vehicle`: the shared state (configuration, parameters, clock, physical state, arming, mode,
  home) and the outgoing frame queue;
- `framing`: bytes -> messages, resynchronising one byte after a bad frame;
- `commands`: COMMAND_LONG/COMMAND_INT dispatch (one COMMAND_ACK each), arming, takeoff, the
  landed state and auto-disarm;
- `modes`: mode requests and refusals, the pilot's mode switch, the position and offboard
  failsafes;
- `guidance`: setpoints in each supported frame, the per-mode targets, the reference flown;
- `telemetry`: message builders, streams and message intervals;
- `microservices`: the mission and parameter protocols, TIMESYNC.
"""

from sitl_mock.autopilot.guidance import Setpoint
from sitl_mock.autopilot.mock_autopilot import MockAutopilot

__all__ = ["MockAutopilot", "Setpoint"]
