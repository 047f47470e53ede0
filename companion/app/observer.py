"""What the mission observes, as the supervisor's :class:`~companion.app.supervisor.Facts`: the
link, the autopilot's HEARTBEAT, the vehicle's position against the area, the search's progress.
Reads only; decides nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from companion.app.supervisor import Facts, State, vehicle_lost
from companion.mavlink.autopilot import Autopilot, Flavour
from companion.mavlink.events import (
    BatteryStatus,
    ExtendedSysState,
    GpsGlobalOrigin,
    HomePosition,
    LandedState,
)
from companion.mavlink.link import Link, LinkState

if TYPE_CHECKING:
    from companion.app.mission import Mission

POSITION_STALE_S = 1.0  # no LOCAL_POSITION_NED for this long while searching: position failsafe
OFF_GROUND_M = 1.0  # above this height (and in the air, or armed) the vehicle has left the ground


class Observer:
    """The facts of one mission, read from its link, search pipeline and replan loop."""

    def __init__(self, mission: Mission) -> None:
        self.m = mission

    def heartbeat(self, link: Link) -> dict[str, Any]:
        m = self.m
        hb = link.autopilot
        ap = m.ap
        if hb is None or ap is None:
            return {}
        return {"armed": hb.armed, "our_mode": ap.is_companion_mode(hb), "mode_name": ap.mode_name(hb) or ""}

    def stream_facts(self, link: Link) -> Facts:
        """The facts the stream's rule needs, cheap enough for every setpoint."""
        m = self.m
        return Facts(time_s=m.now(), link_up=link.state is LinkState.UP, airborne=self.airborne(),
                     outside_area=self.outside_area(), **self.heartbeat(link))

    def vehicle_lost(self) -> str | None:
        """Why the vehicle is no longer ours (disarmed, or out of our mode), or None."""
        m = self.m
        link = m.link
        if link is None:
            return None
        f = self.heartbeat(link)
        return vehicle_lost(f["armed"], f["our_mode"], f["mode_name"]) if f else None

    def in_our_mode(self) -> bool:
        m = self.m
        return bool(m.link is not None and self.heartbeat(m.link).get("our_mode"))

    def height_m(self) -> float:
        """The vehicle's height above the frame origin (0 with no position yet)."""
        m = self.m
        last = m.track.last
        return 0.0 if last is None else -last.down_m

    def airborne(self) -> bool:
        """Near the search altitude, or in the air (EXTENDED_SYS_STATE) and off the ground."""
        m = self.m
        ext = m.link.latest(ExtendedSysState) if m.link is not None else None
        in_air = ext is not None and ext.landed_state is LandedState.IN_AIR
        return self.height_m() >= 0.8 * m.altitude_m or (in_air and self.climbing(armed=False))

    def climbing(self, *, armed: bool = True) -> bool:
        """Off the ground (more than OFF_GROUND_M up), and armed unless told otherwise: a takeoff
        under way."""
        m = self.m
        hb = m.link.autopilot if m.link is not None else None
        if armed and (hb is None or not hb.armed):
            return False
        return m.track.last is not None and self.height_m() > OFF_GROUND_M

    def outside_area(self) -> str:
        """Why the vehicle may not be handed to the planner here: more than the geofence margin
        outside the search area (the first setpoint would jump to the area's edge); "" if not."""
        m = self.m
        last = m.track.last
        mc = m.cfg.mission
        if last is None or m.cfg.area.contains(last.north_m, last.east_m, mc.geofence_margin_m):
            return ""
        return (f"the vehicle is at N {last.north_m:.1f} m, E {last.east_m:.1f} m, outside the search "
                f"area (+{mc.geofence_margin_m:g} m)")

    def facts(self) -> Facts:
        """Everything the supervisor decides from, observed now."""
        m = self.m
        link, ap = m.link, m.ap
        assert link is not None and ap is not None
        t = m.now()
        st = m.sup.state
        last = m.track.last
        hb = link.autopilot
        f: dict[str, Any] = {"time_s": t, "link_up": link.state is LinkState.UP,
                             "link_lost": link.state is LinkState.LOST, "airborne": self.airborne(),
                             "outside_area": self.outside_area(), "engaged_once": m.engaged_once,
                             "takeoff": m.outcomes.takeoff, "engage": m.outcomes.engage,
                             "action": m.outcomes.action, **self.heartbeat(link)}
        if st is State.WAIT_POSITION:
            trust = ap.position_trusted()
            home, origin = link.latest(HomePosition), self.frame_origin(ap)
            f["position_ready"] = trust.ok and home is not None and origin is not None
            f["position_wait"] = ("GPS_GLOBAL_ORIGIN (the EKF origin)" if home is not None else
                                  "HOME_POSITION") if trust.ok else f"trusted position ({trust.reason})"
        if st in (State.SEARCH, State.HOLD):
            mc, bc = m.cfg.mission, m.cfg.beacon
            fresh = last is not None and t - last.time_s <= POSITION_STALE_S
            f["position_fresh"] = fresh
            f["position_age"] = "none" if last is None else f"{t - last.time_s:.1f} s old"
            f["heard_since_position"] = hb is not None and \
                hb.received_s - m.epoch > (last.time_s if last else 0.0) + 0.5
            batt = link.latest(BatteryStatus)
            if batt is not None and batt.remaining_frac is not None and \
                    batt.remaining_frac < mc.battery_rtl_fraction:
                f["battery_low"] = f"battery {batt.remaining_frac:.0%}"
            est = m.search.estimate
            here = None if last is None else np.array([last.north_m, last.east_m])
            if fresh and here is not None and est is not None and m.search.is_localized(here):
                assert est is not None
                f["localized"] = f"sigma {est.sigma_m:.2f} m"
            start = m.sup.search_start_s if m.sup.search_start_s is not None else t
            since_meas = t - (m.last_meas_t if m.last_meas_t is not None else start)
            f["beacon_silent"] = since_meas > bc.silence_timeout_s
            f["planner_failing"] = m.replanner.failing
            f["planner_ok"] = m.replanner.consecutive_failures == 0
        return Facts(**f)

    # ------------------------------------------------------------------ supervision

    def why_silent(self, link: Link) -> str:
        """What the link saw instead of an autopilot HEARTBEAT, for the reason of an abort."""
        ep = link.endpoint
        parts = []
        error = getattr(link.transport, "last_error", None)
        if error:
            parts.append(str(error))
        sig = ep.signing_stats
        refused = 0
        if sig is not None:
            refused = sig.unsigned_rejected + sig.bad_signature_rejected + sig.replay_rejected
        if sig is not None and refused:
            parts.append(f"{refused} frames refused by signing ({sig.bad_signature_rejected} with a wrong "
                         f"signature: another key?, {sig.unsigned_rejected} unsigned)")
        frames = ep.stats.frames
        if frames:
            parts.append(f"{frames} frames received, no HEARTBEAT of system {ep.target_system}'s autopilot")
        elif not refused:
            parts.append("nothing received: check that the autopilot is on and sends MAVLink to this "
                         "address and port (link.url, --url; a serial port's baud rate)")
        return "; " + "; ".join(parts)

    def frame_origin(self, ap: Autopilot) -> tuple[float, float, float] | None:
        """Geodetic point of LOCAL_POSITION_NED's origin: GPS_GLOBAL_ORIGIN when the autopilot
        sent it; else, on PX4, from HOME_POSITION (home's geodetic point and its local x, y, z).
        ArduPilot's HOME_POSITION has x = y = z = 0 whatever the distance from the EKF origin (set
        at the first GPS fix) to home (set at arming), so there only GPS_GLOBAL_ORIGIN will do."""
        m = self.m
        if m.link is None:
            return None
        origin = m.link.latest(GpsGlobalOrigin)
        if origin is not None:
            return origin.lat_deg, origin.lon_deg, origin.alt_m
        home = m.link.latest(HomePosition)
        if home is None or ap.flavour is Flavour.ARDUPILOT:
            return None
        return _home_origin(home)


def _home_origin(home: HomePosition) -> tuple[float, float, float]:
    """Geodetic origin of the local NED frame from HOME_POSITION (home's geodetic and local)."""
    import pymap3d

    lat, lon, alt = pymap3d.ned2geodetic(-home.north_m, -home.east_m, -home.down_m,
                                         home.lat_deg, home.lon_deg, home.alt_m)
    return float(lat), float(lon), float(alt)
