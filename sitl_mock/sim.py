"""Autopilot + beacon + faulty link, stepped together in simulated time. Still no I/O.

    sim = Simulation(config)
    sim.receive_data(data, now_s, channel)    # bytes from a peer
    sim.advance(now_s)                        # physics steps up to now_s
    sim.data_to_send()                        # frames due on the wire

Fault injection lives here, between the wire and the vehicle, so the transport stays thin:
loss (each datagram/chunk in, each frame out), latency (one way, both directions, simulated
time), duplication (outgoing), reordering (a frame out or a datagram in held back by
``reorder_delay_s`` so that what follows overtakes it; never lost), link outages, and the timed
vehicle faults (GPS loss, pilot mode change, reboot) that MockAutopilot reads from the same
FaultConfig. Every random draw comes from one generator seeded from ``config.seed``, and a fault
whose probability is 0 draws nothing, so adding one fault does not reshuffle the others.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Hashable

import numpy as np

from sitl_mock.autopilot import MockAutopilot
from sitl_mock.beacon import Beacon
from sitl_mock.config import MockConfig
from sitl_mock.stats import MockStats


class Simulation:
    def __init__(self, config: MockConfig) -> None:
        self.config = config
        ss = np.random.SeedSequence(config.seed)
        ap_ss, beacon_ss, link_ss = ss.spawn(3)
        self.autopilot = MockAutopilot(config, np.random.default_rng(ap_ss))
        several = bool(config.more_targets_ned_m)
        self.beacon = (None if config.beacon is None else
                       Beacon(config.beacon, config.target_ned_m,
                              np.random.default_rng(beacon_ss), config.system_id,
                              sensor_id=0 if several else None))
        self.more_beacons: list[Beacon] = []
        if config.beacon is not None and several:
            children = beacon_ss.spawn(len(config.more_targets_ned_m))
            self.more_beacons = [
                Beacon(config.beacon, target, np.random.default_rng(child), config.system_id,
                       beacon_id=k, sensor_id=k)
                for k, (target, child) in enumerate(zip(config.more_targets_ned_m, children,
                                                        strict=True), start=1)]
        if self.beacon is not None and self.autopilot.signer is not None:
            for b in (self.beacon, *self.more_beacons):
                self.autopilot.signer.attach(b.codec)  # one system, one key
        self._link_rng = np.random.default_rng(link_ss)
        self.dt_s = 1.0 / config.physics_hz
        self.t_s = 0.0
        self._seq = itertools.count()
        self._inbound: list[tuple[float, int, bytes, Hashable]] = []
        self._outbound: list[tuple[float, int, bytes]] = []
        self.dropped_in = 0
        self.dropped_out = 0
        self.reordered_in = 0
        self.reordered_out = 0

    @property
    def target_ned_m(self) -> tuple[float, float, float]:
        n, e = self.config.target_ned_m
        return (n, e, 0.0)

    def _link_down(self, t_s: float) -> bool:
        return any(w.contains(t_s) for w in self.config.faults.outages)

    def _lose(self) -> bool:
        p = self.config.faults.loss
        return p > 0.0 and bool(self._link_rng.random() < p)

    def _hold_back(self) -> float:
        """Extra delay for this frame: ``reorder_delay_s`` with probability ``reorder``, else 0."""
        f = self.config.faults
        if f.reorder > 0.0 and self._link_rng.random() < f.reorder:
            return f.reorder_delay_s
        return 0.0

    def receive_data(self, data: bytes, now_s: float, channel: Hashable = 0) -> None:
        if self._link_down(now_s) or self._lose():
            self.dropped_in += 1
            return
        lat = self.config.faults.latency_s
        held = self._hold_back()  # a TCP chunk held back garbles the stream: bad_frames counts it
        if held > 0.0:
            self.reordered_in += 1
        if lat + held > 0.0:
            heapq.heappush(self._inbound, (now_s + lat + held, next(self._seq), data, channel))
        else:
            self.autopilot.receive_data(data, now_s, channel)

    def advance(self, now_s: float) -> None:
        while self.t_s + self.dt_s <= now_s + 1e-9:
            self.t_s += self.dt_s
            while self._inbound and self._inbound[0][0] <= self.t_s:
                due, _, data, channel = heapq.heappop(self._inbound)
                self.autopilot.receive_data(data, due, channel)
            self.autopilot.step(self.t_s, self.dt_s)
            frames = self.autopilot.data_to_send()
            if self.beacon is not None:
                self.beacon.step(self.t_s, self.autopilot.state.pos_ned_m)
                frames += self.beacon.data_to_send()
            for b in self.more_beacons:
                b.step(self.t_s, self.autopilot.state.pos_ned_m)
                frames += b.data_to_send()
            self._queue_out(frames, self.t_s)

    def _queue_out(self, frames: list[bytes], t_s: float) -> None:
        faults = self.config.faults
        for frame in frames:
            if self._link_down(t_s) or self._lose():
                self.dropped_out += 1
                continue
            copies = 2 if faults.duplicate > 0 and self._link_rng.random() < faults.duplicate else 1
            for _ in range(copies):
                held = self._hold_back()
                if held > 0.0:
                    self.reordered_out += 1
                heapq.heappush(self._outbound, (t_s + faults.latency_s + held, next(self._seq), frame))

    def data_to_send(self) -> list[bytes]:
        """Frames due now; replies to input received since the last step are included."""
        self._queue_out(self.autopilot.data_to_send(), self.t_s)
        out = []
        while self._outbound and self._outbound[0][0] <= self.t_s + 1e-9:
            out.append(heapq.heappop(self._outbound)[2])
        return out

    def stats(self) -> MockStats:
        return self.autopilot.stats(self.target_ned_m)
