"""The MAVLink layer: the only part of the companion that knows MAVLink.

- :mod:`.events`: frozen values at the edge (events in, :class:`Setpoint` out), SI units, local NED.
- :mod:`.endpoint`: sans-I/O codec, bytes in -> events, commands -> bytes.
- :mod:`.transport`: asyncio byte movers for udpin/udpout/tcp/tcpin/serial connection strings.
- :mod:`.link`: the asyncio client (latest values, subscriptions, commands, params, heartbeat).
- :mod:`.autopilot`: PX4 / ArduCopter modes, arming, takeoff, streams, safety parameters.
"""
