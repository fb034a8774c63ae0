"""The exception monitor: watches each status snapshot and decides what is an emergency.

The paper's agent sends its status to an exception monitor that either issues
high-priority commands to the flight controller or reports to the ground. Here
:class:`ExceptionMonitor` is pure logic: given a telemetry snapshot, the clock and
what the agent heard from the ground station and its peers, it returns
:class:`Finding`\\ s: an event (kind, severity, message, data) and, when the UAV must
act, a reaction (hold, land, rtl, return inside the fence) with the rank it
pre-empts the command queue with. The agent publishes every finding on
``couav/<id>/event``, records it, and queues the reaction.

Each condition is latched: it is reported once when it starts and once when it
clears, not at every status tick. Battery thresholds clear with hysteresis.

Clocks: the link-loss timeouts run on the agent's wall (monotonic) clock, because
the ground station's heartbeat is a wall-clock phenomenon; everything else is
instantaneous.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from couav.agent.autopilot import Telemetry
from couav.agent.params import AgentParams
from couav.agent.queue import CRITICAL, OPERATOR, SAFETY
from couav.geo import GeoPoint, LocalFrame

BATTERY_HYSTERESIS_PCT = 5.0
LOOKAHEAD_S = 1.0  # "heading out of the fence within the next second at current velocity"
# ... or within twice the vehicle time between two checks, if longer: the monitor looks at the
# status rate (wall clock), and in a simulation at 10x speed-up 10 Hz is one look per vehicle
# second.


@dataclass(frozen=True)
class Finding:
    kind: str  # battery_low, battery_critical, geofence_breach, geofence_predicted, link_lost, ...
    severity: str  # info, warning, critical, emergency
    message: str
    data: dict[str, Any] = field(default_factory=dict)
    action: str | None = None  # hold, land, rtl, return_inside
    rank: int = 0
    target: tuple[float, float, float] | None = None  # return_inside: lat, lon, m above home
    reaction: str = ""  # the end of ``message`` that says what the UAV does about it

    @property
    def condition(self) -> str:
        """``message`` without its reaction: what is said when the reaction is not taken."""
        if self.reaction and self.message.endswith(self.reaction):
            return self.message[: -len(self.reaction)].rstrip(":; ")
        return self.message


def _pos(tel: Telemetry) -> dict[str, float]:
    return {"lat": round(tel.lat, 7), "lon": round(tel.lon, 7), "rel_alt": round(tel.rel_alt, 2)}


class ExceptionMonitor:
    def __init__(self, params: AgentParams, now: float) -> None:
        self.params = params
        self._started = now
        self.last_ground = None  # monotonic time of the last ground-station heartbeat
        self.last_peer = None  # monotonic time a peer was last seen alive
        self._battery_warned = False
        self._battery_critical = False
        self._outside = False
        self._predicted = False
        self._link_held = False
        self._link_rtl = False
        self._gps_lost = False
        self._gps_seen = False
        self._ap_lost = False
        self._last_vt: float | None = None
        self.lookahead_s = LOOKAHEAD_S
        # the agent's geofence service, when on, predicts fence exits (and holds without ending
        # a task); the monitor then reports only a breach
        self.predict_fence = True
        self.fences = lambda: [self.params.geofence] if self.params.geofence is not None else []

    # ---- inputs besides telemetry ----------------------------------------------------------
    def note_ground_heartbeat(self, now: float) -> None:
        self.last_ground = now

    def note_peers(self, alive: int, now: float) -> None:
        if alive > 0:
            self.last_peer = now

    def link_age(self, now: float) -> float:
        """Seconds since the ground station or a peer was last heard (since start if never)."""
        heard = [t for t in (self.last_ground, self.last_peer) if t is not None]
        return now - (max(heard) if heard else self._started)

    def link_ok(self, now: float) -> bool:
        return self.link_age(now) <= self.params.link_loss_timeout_s

    @property
    def battery_critical(self) -> bool:
        return self._battery_critical

    # ---- the check ---------------------------------------------------------------------
    def check(self, tel: Telemetry, now: float, target: GeoPoint | None = None) -> list[Finding]:
        """Findings for snapshot ``tel`` at monotonic time ``now``; ``target`` is where the UAV is
        commanded to (a UAV stopping at a target inside the fence is not heading out of it)."""
        out: list[Finding] = []
        self._autopilot_link(tel, out)
        if not tel.connected:
            return out  # the rest would judge stale values
        vt = tel.vehicle_time_s
        if vt is not None and self._last_vt is not None and 0.0 < vt - self._last_vt < 10.0:
            self.lookahead_s = max(LOOKAHEAD_S, 2.0 * (vt - self._last_vt))
        self._last_vt = vt
        self._battery(tel, out)
        self._gps(tel, out)
        self._geofence(tel, target, out)
        self._link(tel, now, out)
        return out

    def _autopilot_link(self, tel: Telemetry, out: list[Finding]) -> None:
        if not tel.connected and not self._ap_lost:
            self._ap_lost = True
            out.append(
                Finding(
                    "autopilot_link_lost",
                    "critical",
                    "the MAVLink link to the autopilot is lost: queued commands dropped, "
                    "the UAV will be told to hold when the link returns",
                    {},
                    action="drop",
                    rank=SAFETY,
                )
            )
        elif tel.connected and self._ap_lost:
            self._ap_lost = False
            out.append(
                Finding(
                    "autopilot_link_restored",
                    "warning",
                    "the autopilot link is back: holding",
                    _pos(tel) if tel.has_position else {},
                    action="hold" if tel.in_air else None,
                    rank=SAFETY,
                    reaction="holding",
                )
            )

    def _battery(self, tel: Telemetry, out: list[Finding]) -> None:
        pct, p = tel.battery_pct, self.params
        if not math.isfinite(pct):
            return
        data = {
            "battery_pct": round(pct, 1),
            "battery_v": round(tel.battery_v, 2) if math.isfinite(tel.battery_v) else None,
        }
        if pct <= p.battery_crit_pct and not self._battery_critical:
            self._battery_critical = self._battery_warned = True
            action = p.battery_crit_action if tel.in_air else None
            verb = {"land": "landing now", "rtl": "returning to launch"}[p.battery_crit_action]
            msg = f"battery {pct:.0f}% is at or below the critical {p.battery_crit_pct:g}%: " + (
                verb if tel.in_air else "on the ground; take-off refused"
            )
            out.append(
                Finding(
                    "battery_critical",
                    "emergency" if tel.in_air else "critical",
                    msg,
                    {**data, "action": action},
                    action=action,
                    rank=CRITICAL,
                    reaction=verb if tel.in_air else "",
                )
            )
        elif pct <= p.battery_warn_pct and not self._battery_warned:
            self._battery_warned = True
            out.append(
                Finding(
                    "battery_low",
                    "warning",
                    f"battery {pct:.0f}% is at or below the warning {p.battery_warn_pct:g}%",
                    data,
                )
            )
        if self._battery_critical and pct > p.battery_crit_pct + BATTERY_HYSTERESIS_PCT:
            self._battery_critical = False
            out.append(
                Finding(
                    "battery_ok",
                    "info",
                    f"battery {pct:.0f}% is above the critical threshold again",
                    data,
                )
            )
        if (
            self._battery_warned
            and not self._battery_critical
            and pct > p.battery_warn_pct + BATTERY_HYSTERESIS_PCT
        ):
            self._battery_warned = False

    def _gps(self, tel: Telemetry, out: list[Finding]) -> None:
        if tel.gps_ok:
            self._gps_seen = True
            if self._gps_lost:
                self._gps_lost = False
                out.append(Finding("gps_restored", "info", "GPS position is back", _pos(tel)))
            return
        if self._gps_seen and not self._gps_lost:
            self._gps_lost = True
            where = _pos(tel) if tel.has_position else {}
            out.append(
                Finding(
                    "gps_lost",
                    "critical",
                    "GPS position lost" + (": holding" if tel.in_air else ""),
                    where,
                    action="hold" if tel.in_air else None,
                    rank=SAFETY,
                    reaction="holding",
                )
            )

    def _geofence(self, tel: Telemetry, target: GeoPoint | None, out: list[Finding]) -> None:
        fences = self.fences()
        if not fences or not tel.has_position or not tel.gps_ok or not tel.in_air:
            return

        def how_far(f) -> tuple[float, float]:
            above = tel.rel_alt - f.ceiling_m if math.isfinite(tel.rel_alt) else -math.inf
            return f.margin(tel.lat, tel.lon), above

        # the fence broken (or, inside all, the one nearest its edge) is the one judged
        fence = min(fences, key=lambda f: min(how_far(f)[0], -how_far(f)[1]))
        margin, above = how_far(fence)
        la = self.lookahead_s
        ahead = LocalFrame(tel.position).point(tel.vx * la, tel.vy * la, tel.vz * la)
        ahead_margin = fence.margin(ahead.lat, ahead.lon)
        ahead_above = (tel.rel_alt + tel.vz * la) - fence.ceiling_m
        where = {**_pos(tel), "margin_m": round(margin, 2), "fence": fence.describe()}
        outside = margin < 0 or above > 0
        if outside and not self._outside:
            self._outside = True
            m = self.params.fence_margin_m
            lat, lon = fence.nearest_inside(tel.lat, tel.lon, m)
            top = max(fence.ceiling_m - m, 0.5 * fence.ceiling_m)
            alt = min(max(tel.rel_alt, 2.0), top) if math.isfinite(tel.rel_alt) else top
            reaction = f"holding, then returning to ({lat:.6f}, {lon:.6f}, {alt:.1f} m)"
            why = (
                (f"{-margin:.1f} m outside the edge" if margin < 0 else "")
                + (" and " if margin < 0 and above > 0 else "")
                + (f"{above:.1f} m above the ceiling {fence.ceiling_m:g} m" if above > 0 else "")
            )
            out.append(
                Finding(
                    "geofence_breach",
                    "critical",
                    f"left the geofence at ({tel.lat:.6f}, {tel.lon:.6f}, {tel.rel_alt:.1f} m): "
                    f"{why}; {reaction}",
                    {**where, "return_to": {"lat": lat, "lon": lon, "rel_alt": alt}},
                    action="return_inside",
                    rank=SAFETY,
                    target=(lat, lon, alt),
                    reaction=reaction,
                )
            )
            return
        if not outside and self._outside and margin >= 0.5 * self.params.fence_margin_m:
            self._outside = False
            out.append(Finding("geofence_inside", "info", "back inside the geofence", where))
        heading_out = ahead_margin < 0 or ahead_above > 0
        if (
            heading_out
            and target is not None
            and fence.contains(target.lat, target.lon, target.alt - (tel.alt - tel.rel_alt))
        ):
            # flying to a target inside the fence and about to stop there: not leaving
            e, n, u = LocalFrame(tel.position).to_enu(target.lat, target.lon, target.alt)
            to_go = math.sqrt(e * e + n * n + u * u)
            speed = math.sqrt(tel.vx**2 + tel.vy**2 + tel.vz**2)
            heading_out = to_go > speed * la + self.params.acceptance_radius_m
        if (
            heading_out
            and self.predict_fence
            and not outside
            and not self._predicted
            and not self._outside
        ):
            self._predicted = True
            out.append(
                Finding(
                    "geofence_predicted",
                    "warning",
                    f"heading out of the geofence within {la:.1f} s at "
                    f"{math.hypot(tel.vx, tel.vy):.1f} m/s from ({tel.lat:.6f}, {tel.lon:.6f}): "
                    "holding",
                    {**where, "velocity": [round(tel.vx, 2), round(tel.vy, 2), round(tel.vz, 2)]},
                    action="hold",
                    rank=SAFETY,
                    reaction="holding",
                )
            )
        elif not heading_out and self._predicted:
            self._predicted = False

    def _link(self, tel: Telemetry, now: float, out: list[Finding]) -> None:
        p = self.params
        age = self.link_age(now)
        if age <= p.link_loss_timeout_s:
            if self._link_held or self._link_rtl:
                self._link_held = self._link_rtl = False
                out.append(
                    Finding(
                        "link_restored", "info", "the ground station (or a peer) is heard again", {}
                    )
                )
            return
        if not tel.in_air:
            return
        data = {
            "silent_s": round(age, 1),
            "timeout_s": p.link_loss_timeout_s,
            **(_pos(tel) if tel.has_position else {}),
        }
        if not self._link_held:
            self._link_held = True
            out.append(
                Finding(
                    "link_lost",
                    "warning",
                    f"no ground-station heartbeat and no peer for {age:.1f} s "
                    f"(timeout {p.link_loss_timeout_s:g} s): holding; return to launch in "
                    f"{p.link_loss_rtl_s:g} s unless the link returns",
                    data,
                    action="hold",
                    rank=OPERATOR,
                    reaction=f"holding; return to launch in {p.link_loss_rtl_s:g} s unless the "
                    "link returns",
                )
            )
        elif not self._link_rtl and age > p.link_loss_timeout_s + p.link_loss_rtl_s:
            self._link_rtl = True
            out.append(
                Finding(
                    "link_lost_rtl",
                    "critical",
                    f"still no link after {age:.1f} s: returning to launch",
                    data,
                    action="rtl",
                    rank=OPERATOR,
                    reaction="returning to launch",
                )
            )
