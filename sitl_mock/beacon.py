"""The simulated beacon receiver: a separate MAVLink component of the vehicle's system.

Sans-I/O like the autopilot: `step(now_s, vehicle_pos_ned_m)` queues frames that
`data_to_send()` returns. At `rate_hz` (simulated) it sends one of:

- NAMED_VALUE_FLOAT "BCN_RNG": slant range (m) from the vehicle to the target on the ground
  (down = 0), plus N(0, sigma^2) noise;
- NAMED_VALUE_FLOAT "BCN_RSS": P0 - 10 n log10(d / d0) + S(x) + N(0, sigma_dB^2), in dBm, where
  S is log-normal shadowing correlated over the vehicle's position (``shadowing_db`` > 0,
  :mod:`sitl_mock.shadowing`; drawn from the beacon's generator before any noise);
- DISTANCE_SENSOR with the configured id: the noisy slant range in cm (uint16, clipped).

Several beacons (one receiver component): beacon k > 0 sends ``BCN_RNGk`` / ``BCN_RSSk`` and,
as DISTANCE_SENSOR, ``id`` k (``sensor_id``); only beacon 0 sends the receiver's HEARTBEAT.

Dropout windows send nothing; with probability outlier_prob a sample is an outlier (range +U[min,
max] m, RSS -U[min, max] dB: multipath and obstruction make both read "farther").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock.config import BeaconConfig, BeaconKind
from sitl_mock.dynamics import Vec3
from sitl_mock.shadowing import ShadowingField

MIN_RANGE_M = 0.1
DS_MIN_CM = 10
DS_MAX_CM = 65000


@dataclass(frozen=True, slots=True)
class BeaconSample:
    """One measurement as sent: sim time, true slant range, the value on the wire."""

    t_s: float
    true_range_m: float
    value: float
    outlier: bool


def rss_dbm(range_m: float, p0_dbm: float, n: float, d0_m: float = 1.0) -> float:
    """Log-distance path loss model (noise-free)."""
    return p0_dbm - 10.0 * n * math.log10(max(range_m, MIN_RANGE_M) / d0_m)


class Beacon:
    def __init__(self, config: BeaconConfig, target_ned_m: tuple[float, float],
                 rng: np.random.Generator, system_id: int = 1, *, beacon_id: int = 0,
                 sensor_id: int | None = None) -> None:
        if not 0 <= beacon_id <= 9:
            raise ValueError(f"beacon_id must be 0..9, got {beacon_id}")
        self.config = config
        self.beacon_id = beacon_id
        self._name = (config.effective_name + (str(beacon_id) if beacon_id else "")).encode()
        if len(self._name) > 10:
            raise ValueError(f"NAMED_VALUE_FLOAT name {self._name!r} is longer than 10 characters")
        self._sensor_id = config.distance_sensor_id if sensor_id is None else sensor_id
        self.target_ned_m: Vec3 = (target_ned_m[0], target_ned_m[1], 0.0)
        self._rng = rng
        self.shadowing: ShadowingField | None = None
        if config.kind is BeaconKind.RSS and config.shadowing_db > 0.0:
            self.shadowing = ShadowingField(config.shadowing_db, config.shadowing_m, rng)
        self._mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=config.component_id)
        self._interval_s = 1.0 / config.rate_hz
        self._next_t = 0.0
        self._next_hb_t = 0.0
        self._out: list[bytes] = []
        self.samples: list[BeaconSample] = []  # what was sent, for tests and logs

    @property
    def codec(self) -> Any:
        """The pymavlink codec that packs the beacon's frames (to attach signing to it)."""
        return self._mav

    def data_to_send(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    def slant_range_m(self, vehicle_pos_ned_m: Vec3) -> float:
        d = [vehicle_pos_ned_m[i] - self.target_ned_m[i] for i in range(3)]
        return math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)

    def step(self, now_s: float, vehicle_pos_ned_m: Vec3) -> None:
        cfg = self.config
        if cfg.send_heartbeat and self.beacon_id == 0 and now_s + 1e-9 >= self._next_hb_t:
            self._next_hb_t += 1.0
            self._out.append(self._mav.heartbeat_encode(
                mavlink2.MAV_TYPE_GENERIC, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink2.MAV_STATE_ACTIVE, 3).pack(self._mav))
        if now_s + 1e-9 < self._next_t:
            return
        self._next_t += self._interval_s
        if self._next_t < now_s:
            self._next_t = now_s + self._interval_s
        if any(w.contains(now_s) for w in cfg.dropouts):
            return
        if any(i == self.beacon_id and now_s >= t for i, t in cfg.silent_after_s):
            return  # a dead battery: this beacon is silent for good
        true_r = self.slant_range_m(vehicle_pos_ned_m)
        outlier = cfg.outlier_prob > 0.0 and bool(self._rng.random() < cfg.outlier_prob)
        noise = float(self._rng.normal(0.0, cfg.sigma)) if cfg.sigma > 0 else 0.0
        jump = float(self._rng.uniform(cfg.outlier_min, cfg.outlier_max)) if outlier else 0.0
        t_ms = int(now_s * 1000.0) & 0xFFFFFFFF
        if cfg.kind is BeaconKind.RSS:
            value = rss_dbm(true_r, cfg.rss_p0_dbm, cfg.rss_n, cfg.rss_d0_m) + noise - jump
            if self.shadowing is not None:
                value += self.shadowing.value_db(vehicle_pos_ned_m)
            msg = self._mav.named_value_float_encode(t_ms, self._name, value)
        elif cfg.kind is BeaconKind.RANGE:
            value = max(0.0, true_r + noise + jump)
            msg = self._mav.named_value_float_encode(t_ms, self._name, value)
        else:
            cm = int(round((true_r + noise + jump) * 100.0))
            cm = max(DS_MIN_CM, min(DS_MAX_CM, cm))
            value = cm / 100.0
            cov = min(254, int(round((cfg.sigma * 100.0) ** 2))) if cfg.sigma > 0 else 0
            msg = self._mav.distance_sensor_encode(
                t_ms, DS_MIN_CM, DS_MAX_CM, cm, mavlink2.MAV_DISTANCE_SENSOR_UNKNOWN,
                self._sensor_id, mavlink2.MAV_SENSOR_ROTATION_NONE, cov)
        self.samples.append(BeaconSample(now_s, true_r, value, outlier))
        self._out.append(msg.pack(self._mav))
