"""Point-mass multirotor dynamics with a cascaded P/P tracker, saturations, drag and wind.

Everything is SI, local NED (z down, ground at z = 0). Pure functions on frozen values, so a run
is a fold over `step` and is deterministic by construction (noise lives elsewhere, seeded).

Controller, per step (dt):
    v_des = v_ff + Kp (p_ref - p)        on axes with a position reference
          = v_ff                         on axes with only a velocity reference
          = 0                            on axes with neither (hold the current motion to zero)
    v_des is clipped to the horizontal speed limit (norm of north/east) and to the climb/descent
    limits on down.
    a_cmd = a_ff + Kv (v_des - v) + c_d v      (the last term cancels drag in still air)
    a_cmd is clipped to the horizontal (norm) and vertical acceleration limits.
Plant:
    a = a_cmd + c_d (w - v)                      (w: wind velocity)
    v += a dt ; p += v dt                        (semi-implicit Euler)
    While the motors run, the new velocity is clipped to the speed limits (plus the wind speed).
    The ground (z >= 0) stops downward motion and, on contact, horizontal motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
NAN3: Vec3 = (math.nan, math.nan, math.nan)
ZERO3: Vec3 = (0.0, 0.0, 0.0)
GRAVITY_M_S2 = 9.80665
GROUND_CONTACT_M = 0.05


@dataclass(frozen=True, slots=True)
class Limits:
    max_speed_h_m_s: float = 5.0
    max_speed_up_m_s: float = 3.0
    max_speed_down_m_s: float = 1.5
    max_accel_h_m_s2: float = 3.0
    max_accel_v_m_s2: float = 3.0
    max_yaw_rate_rad_s: float = math.radians(60.0)


@dataclass(frozen=True, slots=True)
class Gains:
    kp_h_1_s: float = 1.0
    kv_h_1_s: float = 2.0
    kp_v_1_s: float = 1.0
    kv_v_1_s: float = 3.0
    drag_1_s: float = 0.2


@dataclass(frozen=True, slots=True)
class Reference:
    """What the flight controller tracks this step. NaN on an axis means "not referenced"."""

    pos_ned_m: Vec3 = NAN3
    vel_ned_m_s: Vec3 = NAN3
    acc_ned_m_s2: Vec3 = NAN3
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan
    # Horizontal control off: only drag/wind act north/east (PX4 "Descend").
    free_horizontal: bool = False

    @staticmethod
    def hold(pos_ned_m: Vec3) -> Reference:
        return Reference(pos_ned_m=pos_ned_m, vel_ned_m_s=ZERO3)


@dataclass(frozen=True, slots=True)
class State:
    pos_ned_m: Vec3 = ZERO3
    vel_ned_m_s: Vec3 = ZERO3
    acc_ned_m_s2: Vec3 = ZERO3
    yaw_rad: float = 0.0

    @property
    def on_ground(self) -> bool:
        return self.pos_ned_m[2] >= -GROUND_CONTACT_M


def _clip_norm2(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > limit > 0.0:
        return x * limit / n, y * limit / n
    return x, y


def _fin(v: float, default: float = 0.0) -> float:
    return v if math.isfinite(v) else default


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def step(
    state: State,
    ref: Reference | None,
    dt_s: float,
    *,
    limits: Limits,
    gains: Gains,
    wind_ned_m_s: Vec3 = ZERO3,
) -> State:
    """Advance the point mass by dt. ref None means motors off (disarmed): it falls."""
    p, v = state.pos_ned_m, state.vel_ned_m_s
    cd = gains.drag_1_s
    if ref is None:
        a_cmd = [0.0, 0.0, GRAVITY_M_S2]
        yaw = state.yaw_rad
    else:
        v_des = [0.0, 0.0, 0.0]
        kps = (gains.kp_h_1_s, gains.kp_h_1_s, gains.kp_v_1_s)
        pure_acc = [False, False, False]
        for i in range(3):
            pr, vr = ref.pos_ned_m[i], ref.vel_ned_m_s[i]
            if math.isfinite(pr):
                v_des[i] = kps[i] * (pr - p[i]) + _fin(vr)
            elif math.isfinite(vr):
                v_des[i] = vr
            elif math.isfinite(ref.acc_ned_m_s2[i]):
                pure_acc[i] = True
        v_des[0], v_des[1] = _clip_norm2(v_des[0], v_des[1], limits.max_speed_h_m_s)
        v_des[2] = min(max(v_des[2], -limits.max_speed_up_m_s), limits.max_speed_down_m_s)
        kvs = (gains.kv_h_1_s, gains.kv_h_1_s, gains.kv_v_1_s)
        a_cmd = [0.0, 0.0, 0.0]
        for i in range(3):
            fb = 0.0 if pure_acc[i] else kvs[i] * (v_des[i] - v[i])
            a_cmd[i] = _fin(ref.acc_ned_m_s2[i]) + fb + cd * v[i]
        if ref.free_horizontal:
            a_cmd[0] = a_cmd[1] = 0.0
        a_cmd[0], a_cmd[1] = _clip_norm2(a_cmd[0], a_cmd[1], limits.max_accel_h_m_s2)
        a_cmd[2] = min(max(a_cmd[2], -limits.max_accel_v_m_s2), limits.max_accel_v_m_s2)
        yaw = state.yaw_rad
        max_dyaw = limits.max_yaw_rate_rad_s * dt_s
        if math.isfinite(ref.yaw_rad):
            err = _wrap_pi(ref.yaw_rad - yaw)
            yaw = _wrap_pi(yaw + min(max(err, -max_dyaw), max_dyaw))
        elif math.isfinite(ref.yaw_rate_rad_s):
            rate = min(max(ref.yaw_rate_rad_s, -limits.max_yaw_rate_rad_s),
                       limits.max_yaw_rate_rad_s)
            yaw = _wrap_pi(yaw + rate * dt_s)
    a = tuple(a_cmd[i] + cd * (wind_ned_m_s[i] - v[i]) for i in range(3))
    nv = [v[i] + a[i] * dt_s for i in range(3)]
    if ref is not None:  # speed saturation (acceleration feed-forward cannot push past it)
        wind_h = math.hypot(wind_ned_m_s[0], wind_ned_m_s[1])
        nv[0], nv[1] = _clip_norm2(nv[0], nv[1], limits.max_speed_h_m_s + wind_h)
        wz = abs(wind_ned_m_s[2])
        nv[2] = min(max(nv[2], -limits.max_speed_up_m_s - wz), limits.max_speed_down_m_s + wz)
    np_ = [p[i] + nv[i] * dt_s for i in range(3)]
    if np_[2] >= 0.0:  # ground contact: no going below, no sliding
        np_[2] = 0.0
        nv[2] = min(nv[2], 0.0)
        nv[0] = nv[1] = 0.0
        np_[0], np_[1] = p[0], p[1]
    return State(
        pos_ned_m=(np_[0], np_[1], np_[2]),
        vel_ned_m_s=(nv[0], nv[1], nv[2]),
        acc_ned_m_s2=(a[0], a[1], a[2]),
        yaw_rad=yaw,
    )


def attitude_from_accel(state: State) -> tuple[float, float]:
    """Roll and pitch (rad) of a multirotor producing the state's horizontal acceleration."""
    an, ae, _ = state.acc_ned_m_s2
    c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
    a_fwd = c * an + s * ae
    a_right = -s * an + c * ae
    pitch = -math.atan2(a_fwd, GRAVITY_M_S2)
    roll = math.atan2(a_right, GRAVITY_M_S2)
    return roll, pitch


__all__ = ["Gains", "Limits", "Reference", "State", "Vec3", "attitude_from_accel", "step"]
