"""Landing under the daemon's own control, sans-I/O (docs/flight.md#landing, docs/px4.md).

Why this exists: PX4's land detector (``MulticopterLandDetector``, v1.16) declares "maybe
landed" in offboard attitude/rate mode only once the commanded thrust is at most
``MPC_MANTHR_MIN + 0.01`` (0.09 by default). A companion that holds anything near hover
thrust on the ground leaves the vehicle armed and IN_AIR forever, and when the companion
then stops, PX4's offboard-loss Hold lifts it off again. So the landing has to bring the
thrust down to idle, but only once the ground holds the vehicle: an estimated altitude
can be wrong by most of a metre (PX4 SIH against its own truth: up to 0.83 m), so
*nothing here trusts the estimated height for touchdown*. The stages:

1. ``DESCENT`` at ``descent_speed`` to ``crawl_from`` above the estimated ground (the
   estimator's vertical budget plus a margin, so the true ground is still below);
2. ``CRAWL``: a constant-speed descent (``crawl_speed`` <= 0.5 m/s is the true touchdown
   speed whatever the estimate's bias) that continues past the estimated ground down to a
   floor below every ground the budget allows;
3. ``SPOOL_DOWN`` once :class:`TouchdownDetector` sees the vehicle's *response* say
   "supported": a descent is commanded and the thrust is half of hover or less, yet it does
   not sink fast (the thrust/acceleration mismatch) for ``contact_s``. Thrust ramps to
   ``idle_thrust`` (<= PX4's threshold); sinking faster than ``fall_speed`` means the
   contact was wrong and the crawl resumes;
4. ``ON_GROUND``: idle thrust, level, setpoints kept streaming, until PX4 reports ON_GROUND;
   then disarm, retried until HEARTBEAT confirms it.

If the crawl reaches its floor without contact, or PX4 does not confirm the landing in
``px4_confirm_s`` after contact, the last resort is PX4's own Land mode, started from a
braked hover clear of every neighbour by d_eff (the session's job; the beacon is flagged
non-cooperative from then on).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np

PX4_MANTHR_MIN_DEFAULT = 0.08  # PX4 v1.16 MPC_MANTHR_MIN; its land detector needs thrust <= this + 0.01


class LandStage(enum.Enum):
    DESCENT = "descent"
    CRAWL = "crawl"
    SPOOL_DOWN = "spool_down"
    ON_GROUND = "on_ground"
    HANDOVER = "handover"  # braking to a hover before PX4's Land takes over
    BLIND = "blind_descent"  # a position fault: attitude-only descent (flight.position_fault)


# the crawl's reference within this of its leash counts as held (ContactProbe): the leash re-times it every tick
# the estimate stands still, so it sits at the leash to the estimate's noise
PROBE_HELD_TOLERANCE_M = 0.05
# a break out of that window shorter than this does not restart the probe's wait: the estimate's noise (2-5 cm a
# tick on mocap) moves it out for a tick every second or two (loss, zone, seed 4428: the wait never completed),
# and a vehicle that really goes down leaves it for good (at 0.15 m/s the crawl's lag closes 5 cm in 0.3 s)
PROBE_BREAK_S = 0.5
PROBE_FLOOR_UNDER_RATIO = 0.05  # the probe's cap stops this far (x hover) under the contact test's thrust ratio
PROBE_SINK_MPS = 0.3  # sinking faster than this (estimated), the probe's cap is lifted


@dataclass(frozen=True)
class LandingConfig:
    descent_speed_mps: float = 0.5  # above the crawl
    # the touchdown speed, whatever the estimate's height bias. The true speed is this minus the height error's
    # rate (PX4 SIH: |rate| p99 0.19 m/s over 1 s), and touching down is likelier where the vehicle sinks faster;
    # the gusts add a sideways part. On 80 px4-sih landings (validation seeds 1000-1079) the true speed at
    # touchdown passed 0.5 m/s in 16 at 0.2 m/s, 10 at 0.15 (1 of them vertically), the touchdown ~2 s later
    # (docs/flight.md#landing)
    crawl_speed_mps: float = 0.15
    vertical_budget_m: float = 0.8  # the estimator's vertical error the landing must tolerate
    crawl_margin_m: float = 0.4  # the crawl starts this far above estimated ground + budget
    floor_margin_m: float = 0.7  # and never aims lower than estimated ground - budget - this
    # ground contact: while a descent is commanded, the thrust at most this fraction of hover for contact_s, and
    # the vehicle not sinking faster than fall_speed_mps. In free air that thrust sinks it at >= 3.9 m/s^2, past
    # fall_speed_mps within a tenth of a second whatever the estimate's speed error; held up by the ground, the
    # plan keeps cutting it while it is asked to go down. The test it replaces (|v_down| < 0.12 m/s at <= 0.85 x
    # hover for 0.3 s) trusted the estimated speed: PX4's wanders by 0.2-0.4 m/s (SIH, on the ground and in
    # the air), which hid a true sink of 0.3-0.5 m/s 1.4 m up (a false contact) and, on the ground, broke the
    # test for 44-50 s (docs/px4.md). Above the plan's applied-stage floor (0.2 of full thrust, 0.41 x hover)
    # with a margin: at 0.5 x hover the plan's thrust on the ground flickered over it and the timer restarted.
    # Needs a hover thrust of at least 0.36 (PX4's default MPC_THR_HOVER is 0.5)
    contact_thrust_ratio: float = 0.6
    contact_s: float = 1.0
    # a descent is commanded while the crawl's reference is at least this far below the estimate, also once the
    # reference has stopped at its floor (an estimate that reads high on the ground is still asked to go down)
    contact_lag_m: float = 0.1
    spool_down_s: float = 0.4  # thrust ramps from its touchdown value to idle over this
    idle_thrust_norm: float = 0.05  # on the ground; <= MPC_MANTHR_MIN + 0.01 so PX4 can detect the landing
    # after contact, sinking faster than this: the contact was wrong. Above PX4's speed error on the ground (0.5 m/s
    # made a vehicle sitting on the ground "fall" twice on the simulator's px4-sih profile); in free air at idle
    # thrust it is passed within a tenth of a second
    fall_speed_mps: float = 0.8
    px4_confirm_s: float = 6.0  # PX4 must report ON_GROUND this long after contact, else PX4 Land
    # a crawl lasting this much longer than its plan needs from its start to its floor found no contact: the last
    # resort (PX4's Land). The floor test alone could not end it on the ground: the leash keeps the reference just
    # below an estimate that no longer descends, so a vehicle standing on the ground with its contact missed stayed
    # armed at crawl thrust for good (a 10-vehicle run on a loaded host, 2026-12-24: 70 s, until it was killed)
    crawl_overtime_s: float = 12.0
    disarm_retry_s: float = 2.0  # disarm re-sent this often until HEARTBEAT shows disarmed
    handover_speed_mps: float = 0.2  # the braked hover PX4's Land starts from
    crawl_tilt_max_deg: float = 15.0  # the crawl's tilt bound: it makes way sideways gently, never at 30 deg
    # ... grown by the tilt a steady wind needs (the observer's disturbance over 10 s at the crawl's start) past
    # this much. In a 3 m/s wind the hover tilts 10-13 deg, and the bound alone left no room to brake: every crawl
    # fell to the failure ladder (210-380 fallback ticks in one landing). Gusts (the simulator's 1 m/s, 2 s
    # correlated) gave up to 6.9 deg; with no free part they grew the bound by as much, and on fig5 (px4-sih,
    # validation seeds 1000-1009) 3 of 20 runs touched down 0.37-0.74 m/s faster, one vehicle under PX4's Land
    crawl_wind_tilt_free_deg: float = 7.0
    # and its north/east speed bound: barriers against late neighbours (radii grown with their beacons' age) slid
    # crawling vehicles sideways at 1.3 m/s into the ground; those neighbours give a landing one full
    # responsibility, so the crawl need not flee
    crawl_planar_speed_mps: float = 0.25
    # and its up-speed bound: the crawl never needs to climb, and with the tilt and the sideways speed bounded, a
    # barrier it could not meet sideways bought sideways acceleration with thrust: the crawl bobbed +-0.7 m/s
    # a few decimetres above the ground and touched down at 0.6-0.7 m/s (the beacon-delay stress scenario)
    crawl_climb_max_mps: float = 0.1
    # the crawl's reference never runs more than this below the estimate: a crawl held back (a barrier, a gust,
    # the failure ladder braking) had run 1.6 m ahead and the vehicle then caught up at the plan's down-speed
    # bound, touching down at 0.8 m/s (the simulator's px4-sih profile). Above contact_lag_m, so that on the
    # ground a descent is still commanded. On 80 px4-sih landings (before the crawl's speed and the velocity
    # observer were changed): 18 touched down over 0.5 m/s with it, 21 with a 1 m leash
    crawl_leash_m: float = 0.25
    # the contact probe (ContactProbe): a crawl held at its leash (asked down, not going) for probe_after_s has
    # its vertical thrust lowered at probe_rate_per_s x hover per second. On the ground the plan's own thrust can
    # settle over the contact test's (1 mission-end landing in 200); the wait keeps it out of the gusts' holds
    probe_after_s: float = 5.0
    probe_rate_per_s: float = 0.1
    # ground contact found early (GroundContact, PX4's land detector's first stage): while a crawl is asked down,
    # its thrust is at most ground_thrust_ratio x hover and its estimated speed under ground_still_mps each way for
    # ground_contact_s, it flies level (no horizontal thrust) until one of them breaks. Standing on the ground, a
    # tilt moves nothing; the observer read that as a wind against the tilt and the plan tilted further, 15-30 deg,
    # hopping off at up to 1.1 m/s while the contact was still being found (px4-sih, fig5 validation). On 100
    # crawls there (seeds 1000-1004, 20 Hz) these values flew 5 of ~17000 airborne crawl ticks level and held level
    # a median 0.6 s after touchdown (p90 1.2 s); the contact test takes 1.0 s at the least
    ground_thrust_ratio: float = 0.7
    ground_still_mps: float = 0.25
    # Once level, the estimate's speed must pass twice ground_still_mps to end it: on the ground PX4's (px4-sih)
    # reads up to 0.3 m/s, and each end put the plan's 15-20 deg tilt back within 0.3 s
    ground_contact_s: float = 0.25
    # ... and on the failure ladder's landing (its braking fallback flying the crawl), no thrust test but this long
    # still with the estimated height down by less than ground_sink_m: there the sideways part the observer wound
    # up holds the thrust's vertical part at hover (the ladder keeps what tilt needs), so the thrust never fell,
    # and a crawl stood on the ground tilted 45 deg for 20 s before PX4's Land took it (beacon-delay, px4-sih,
    # zone, validation seed 12). Still alone is not enough there: the ladder descends at the crawl's 0.15 m/s,
    # under ground_still_mps, and flew level all the way down in still air
    ground_contact_fallback_s: float = 1.5
    ground_sink_m: float = 0.1
    # level for this long, the contact probe starts (instead of after probe_after_s held at the leash): on the
    # ground the observer reads the ground's push as an updraft and the plan's thrust stayed at 0.9 x hover
    ground_probe_after_s: float = 1.0
    # no level flight while a neighbour's barrier is nearer than this (0: inside one): in the air (a false ground
    # contact) the plan's sideways thrust may be what keeps the vehicle out of it. Landing neighbours stand about
    # 0.3 m outside each other's barriers
    ground_level_clearance_m: float = 0.0
    land_command_retry_s: float = 5.0  # NAV_LAND re-sent this often while PX4 lands and we wait

    def __post_init__(self) -> None:
        if not 1.0 <= self.crawl_tilt_max_deg <= 60.0:
            raise ValueError("landing.crawl_tilt_max_deg must be in [1, 60] deg")
        if not 0.0 <= self.crawl_wind_tilt_free_deg <= 45.0:
            raise ValueError("landing.crawl_wind_tilt_free_deg must be in [0, 45] deg")
        if not 0.05 <= self.crawl_planar_speed_mps <= 1.0:
            raise ValueError("landing.crawl_planar_speed_mps must be in [0.05, 1] m/s")
        if not 0.0 <= self.crawl_climb_max_mps <= 1.0:
            raise ValueError("landing.crawl_climb_max_mps must be in [0, 1] m/s")
        if not 0.05 <= self.crawl_speed_mps <= 0.5:
            raise ValueError("landing.crawl_speed_mps must be in [0.05, 0.5] m/s (the touchdown speed limit)")
        if not self.crawl_speed_mps <= self.descent_speed_mps <= 3.0:
            raise ValueError("landing.descent_speed_mps must be in [crawl_speed_mps, 3] m/s")
        if not 0.0 <= self.idle_thrust_norm <= PX4_MANTHR_MIN_DEFAULT:
            raise ValueError(f"landing.idle_thrust_norm must be in [0, {PX4_MANTHR_MIN_DEFAULT}] "
                             "(PX4's land detector needs thrust <= MPC_MANTHR_MIN + 0.01)")
        if not 1.0 <= self.crawl_overtime_s <= 120.0:
            raise ValueError("landing.crawl_overtime_s must be in [1, 120] s")
        if self.vertical_budget_m < 0 or self.crawl_margin_m <= 0 or self.floor_margin_m <= 0:
            raise ValueError("landing: vertical_budget_m >= 0, crawl_margin_m > 0 and floor_margin_m > 0")
        if not 0.0 < self.contact_thrust_ratio <= 0.7 or not 0.3 <= self.contact_s <= 5.0 \
                or not 0.0 < self.contact_lag_m <= 1.0:
            raise ValueError("landing: contact_thrust_ratio in (0, 0.7] (well under hover), contact_s in [0.3, 5] s "
                             "and contact_lag_m in (0, 1] m")
        if not 0.1 <= self.fall_speed_mps <= 2.0:
            raise ValueError("landing.fall_speed_mps must be in [0.1, 2] m/s")
        if not self.contact_lag_m < self.crawl_leash_m <= 1.0:
            raise ValueError("landing.crawl_leash_m must be in (contact_lag_m, 1] m (on the ground the crawl must "
                             "still be asked to go down)")
        if not 0.0 < self.probe_rate_per_s <= 1.0 or not 0.0 <= self.probe_after_s <= 60.0:
            raise ValueError("landing.probe_rate_per_s must be in (0, 1] (of hover thrust per second) and "
                             "landing.probe_after_s in [0, 60] s")
        if not self.contact_thrust_ratio <= self.ground_thrust_ratio < 1.0 or not 0.05 <= self.ground_still_mps <= 1.0 \
                or not 0.0 < self.ground_contact_s <= self.contact_s or self.ground_level_clearance_m < 0.0 \
                or not 0.0 <= self.ground_probe_after_s <= 60.0 \
                or not self.ground_contact_s <= self.ground_contact_fallback_s <= 10.0 \
                or not 0.0 < self.ground_sink_m < self.crawl_speed_mps * self.ground_contact_fallback_s:
            raise ValueError("landing: ground_thrust_ratio in [contact_thrust_ratio, 1), ground_still_mps in "
                             "[0.05, 1] m/s, ground_contact_s in (0, contact_s], ground_level_clearance_m >= 0, "
                             "ground_probe_after_s in [0, 60] s, ground_contact_fallback_s in "
                             "[ground_contact_s, 10] s and ground_sink_m in (0, what the crawl descends in "
                             "ground_contact_fallback_s)")
        if self.px4_confirm_s <= self.spool_down_s or self.disarm_retry_s <= 0 or self.land_command_retry_s <= 0:
            raise ValueError("landing: px4_confirm_s > spool_down_s; retry periods > 0")

    def crawl_from_z(self, ground_z_ned_m: float) -> float:
        """NED z below which (larger z) the descent is a crawl."""
        return ground_z_ned_m - self.vertical_budget_m - self.crawl_margin_m

    def floor_z(self, ground_z_ned_m: float) -> float:
        """NED z the crawl never aims below: under every ground the vertical budget allows."""
        return ground_z_ned_m + self.vertical_budget_m + self.floor_margin_m


class TouchdownDetector:
    """Ground contact from the vehicle's response, never from its estimated height.

    ``update`` takes the thrust commanded on the previous tick, the estimated downward
    speed and whether a descent is being commanded. Contact is when, for ``contact_s`` without
    a break, the vehicle is asked to go down, the thrust is at most ``contact_thrust_ratio`` x
    hover (>= 3.9 m/s^2 down in free air: after a second it would sink at metres per second)
    and it sinks slower than ``fall_speed_mps``. The estimated speed enters only through that
    coarse bound, which an estimate off by a few tenths of a metre per second (PX4's) cannot
    pass in free air nor fail on the ground.
    """

    def __init__(self, cfg: LandingConfig) -> None:
        self.cfg = cfg
        self._since_s: float | None = None
        # which test failed, ticks by test, and the last failure: a landing that never finds its contact says why
        self.failed_ticks = {"no descent": 0, "sinking": 0, "thrust": 0}
        self._last_fail: tuple[str, float, float, float, float] | None = None

    def reset(self) -> None:
        self._since_s = None
        self.failed_ticks = dict.fromkeys(self.failed_ticks, 0)
        self._last_fail = None

    def why_not(self) -> str:
        """The contact test's failures since the last reset (the crawl's start), for the event that gives up."""
        counts = ", ".join(f"{k} {n}" for k, n in self.failed_ticks.items() if n)
        if self._last_fail is None:
            return "the test never failed"
        kind, t, v, thrust, hover = self._last_fail
        r = self.cfg.contact_thrust_ratio
        return (f"ticks failing it: {counts}; the last at t={t:.2f} s ({kind}: v_down {v:+.2f} m/s, thrust "
                f"{thrust:.2f}, {r:g} x hover = {r * hover:.2f})")

    def update(self, now_s: float, v_down_mps: float, thrust_norm: float, hover_norm: float,
               descending: bool) -> bool:
        c = self.cfg
        if not descending:
            kind = "no descent"
        elif not (math.isfinite(v_down_mps) and abs(v_down_mps) < c.fall_speed_mps):
            kind = "sinking"
        elif thrust_norm > c.contact_thrust_ratio * hover_norm:
            kind = "thrust"
        else:
            kind = ""
        if kind:
            self.failed_ticks[kind] += 1
            self._last_fail = (kind, now_s, v_down_mps, thrust_norm, hover_norm)
            self._since_s = None
            return False
        if self._since_s is None:
            self._since_s = now_s
        return now_s - self._since_s >= c.contact_s


class GroundContact:
    """PX4's land detector's first stage: the crawl stands on something, so it flies level.

    ``update`` takes the estimated velocity (NED), the thrust commanded on the previous tick and whether a descent is
    commanded, and says whether to fly this tick level, with the plan's vertical thrust and none sideways (PX4's
    position controller drops its horizontal thrust at ground contact). That holds once, for ``ground_contact_s``
    without a break, the crawl is asked down at a thrust of at most ``ground_thrust_ratio`` x hover and the estimate
    says it moves under ``ground_still_mps`` horizontally and vertically; it ends on the first tick that breaks one
    of them, the speeds' then at twice that and the thrust's at hover (on the ground the plan's thrust flickers over
    0.7 x hover; over hover it means to climb). It does not end the landing (TouchdownDetector does): held up in
    the air by a gust instead, the vehicle keeps its vertical control, drifts with the gust and is back on the plan
    as soon as it moves. PX4 cuts all thrust at ground contact; here the contact test, and the contact probe started
    early (LandingConfig.ground_probe_after_s), bring it down.
    """

    def __init__(self, cfg: LandingConfig) -> None:
        self.cfg = cfg
        self._since_s: float | None = None
        self._since_z = math.nan  # the estimated height (NED z) where the still window began
        self.level = False
        self.level_since_s: float | None = None

    def reset(self) -> None:
        self._since_s = None
        self.level = False
        self.level_since_s = None

    def update(self, now_s: float, v_ned_mps: np.ndarray, thrust_norm: float, hover_norm: float,
               descending: bool, *, z_ned_m: float = math.nan, judge_thrust: bool = True) -> bool:
        """``judge_thrust`` False (the failure ladder's landing): no thrust test, but ``ground_contact_fallback_s``
        still with the estimated height ``z_ned_m`` down by less than ``ground_sink_m`` over it."""
        c = self.cfg
        v = np.asarray(v_ned_mps, dtype=float)
        if self.level:
            still_mps, ratio = 2.0 * c.ground_still_mps, 1.0
        else:
            still_mps, ratio = c.ground_still_mps, c.ground_thrust_ratio
        still = bool(np.all(np.isfinite(v))) and float(np.hypot(v[0], v[1])) < still_mps \
            and abs(float(v[2])) < still_mps
        if not (descending and still and (not judge_thrust or thrust_norm <= ratio * hover_norm)):
            self.reset()
            return False
        if not judge_thrust and not self.level and not (self._since_s is not None
                                                        and z_ned_m - self._since_z < c.ground_sink_m):
            self._since_s = None  # going down (or no height known): the still window starts again here
        if self._since_s is None:
            self._since_s, self._since_z = now_s, z_ned_m
        if not self.level and now_s - self._since_s >= (c.ground_contact_s if judge_thrust
                                                         else c.ground_contact_fallback_s):
            self.level, self.level_since_s = True, now_s
        return self.level

    def level_for_s(self, now_s: float) -> float:
        """How long it has held level (0 when not)."""
        return 0.0 if self.level_since_s is None else now_s - self.level_since_s


class ContactProbe:
    """A crawl that has stood still for long finds the ground by lowering its thrust, as PX4's own landing does.

    The crawl's reference runs at most ``crawl_leash_m`` below the estimate; held there (within
    PROBE_HELD_TOLERANCE_M), the vehicle is asked down and is not going. On the ground the plan's thrust alone can
    settle there above the contact test's ratio: the observer explains the ground's push as an updraft for
    whatever thrust the plan flies, and the plan's applied stage then asks for no acceleration, so nothing takes
    the thrust down (duplicate, circle, seed 2169: 20 s at 0.61-0.68 x hover). Held for ``probe_after_s`` without
    a break, ``update`` returns a cap on the vertical thrust (normalized) that starts at the present one and
    falls at ``probe_rate_per_s`` x hover per second, to just under the contact test's ratio (lower is not
    needed to find a contact). Sinking faster than PROBE_SINK_MPS lifts it while it lasts; no longer held at the
    leash (5 cm down) for PROBE_BREAK_S lifts it and restarts the wait (a shorter break is the estimate's noise and
    changes nothing). Why the wait and the floor: without them, a crawl held up by
    the simulator's gusts 0.35 m up had its cap lowered, and when the gust let go it fell at 1.5 m/s (px4-sih, fig5
    validation).
    """

    def __init__(self, cfg: LandingConfig) -> None:
        self.cfg = cfg
        self.cap_norm = math.inf
        self._level = math.inf  # the cap's value while it applies
        self._held_since_s: float | None = None
        self._break_since_s: float | None = None  # out of the held window since then (a break not yet judged)
        self._t: float | None = None

    def reset(self) -> None:
        self.cap_norm, self._level, self._held_since_s, self._break_since_s, self._t = \
            math.inf, math.inf, None, None, None

    @property
    def engaged(self) -> bool:
        """Held long enough: the cap applies (but for ticks that sink)."""
        return math.isfinite(self._level)

    def update(self, now_s: float, lag_m: float, v_down_mps: float, vertical_thrust_norm: float,
               hover_norm: float, level_for_s: float = 0.0) -> float:
        """``lag_m``: how far the crawl's reference is below the estimate now; ``v_down_mps``: the estimated down
        speed; ``vertical_thrust_norm``: the vertical part of the thrust just commanded; ``level_for_s``: how long
        the crawl has flown level on a ground contact (GroundContact), which starts the probe after
        ``ground_probe_after_s``. Returns the cap for the next tick (inf: none)."""
        c = self.cfg
        if not math.isfinite(vertical_thrust_norm):
            self.reset()
            return self.cap_norm
        if lag_m >= c.crawl_leash_m - PROBE_HELD_TOLERANCE_M:
            self._break_since_s = None
        elif self._held_since_s is None:
            return self.cap_norm  # not held, not waiting
        else:
            if self._break_since_s is None:
                self._break_since_s = now_s
            if now_s - self._break_since_s >= PROBE_BREAK_S:
                self.reset()  # it went down (or the reference moved): the wait starts again
                return self.cap_norm
        if self._held_since_s is None:
            self._held_since_s = now_s
        if now_s - self._held_since_s < c.probe_after_s and not (level_for_s > 0.0
                                                                 and level_for_s >= c.ground_probe_after_s):
            return self.cap_norm
        dt = 0.0 if self._t is None else max(0.0, now_s - self._t)
        self._t = now_s
        floor = (c.contact_thrust_ratio - PROBE_FLOOR_UNDER_RATIO) * hover_norm
        start = min(self._level, vertical_thrust_norm)
        self._level = max(min(floor, start), start - c.probe_rate_per_s * hover_norm * dt)
        # sinking: no cap this tick, the plan's thrust flies; the level is kept (the estimate's speed wanders by
        # 0.1-0.3 m/s on the ground: restarting there would never reach the contact's ratio)
        self.cap_norm = math.inf if v_down_mps > PROBE_SINK_MPS else self._level
        return self.cap_norm


@dataclass(frozen=True)
class Crawl:
    """A vertical constant-speed reference: hold (north, east), go down at ``speed`` to ``floor_z``.

    Duck-types :class:`flight.reference.MinJerk` (``sample``, ``goal_ned_m``, ``end_s``). The
    vertical speed blends from ``v0_down`` to ``speed`` over ``blend_s`` with the quintic
    smoothstep, so the acceleration starts and ends at zero.
    """

    start_s: float
    p0_ned_m: np.ndarray
    v0_down_mps: float
    speed_mps: float
    floor_z_ned_m: float
    blend_s: float

    @classmethod
    def plan(cls, start_s: float, p0_ned_m, v0_down_mps: float, speed_mps: float, floor_z_ned_m: float,
             a_max_mps2: float = 1.0) -> Crawl:
        p0 = np.asarray(p0_ned_m, dtype=float).reshape(3)
        v0 = float(v0_down_mps) if math.isfinite(v0_down_mps) else 0.0
        blend = max(0.3, 1.875 * abs(speed_mps - v0) / a_max_mps2)
        return cls(start_s, p0, v0, float(speed_mps), float(floor_z_ned_m), blend)

    @property
    def goal_ned_m(self) -> np.ndarray:
        return np.array([self.p0_ned_m[0], self.p0_ned_m[1], self.floor_z_ned_m])

    def _z(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tb, v0, vc = self.blend_s, self.v0_down_mps, self.speed_mps
        tau = np.clip(t / tb, 0.0, 1.0)
        s = tau**3 * (10 - 15 * tau + 6 * tau * tau)
        big_s = tau**4 * (2.5 - 3 * tau + tau * tau)  # the integral of s over tau
        ds = 30 * tau * tau * (1 - tau) ** 2
        in_blend = t < tb
        z_blend = self.p0_ned_m[2] + v0 * t + (vc - v0) * tb * big_s
        z_after = self.p0_ned_m[2] + v0 * tb + (vc - v0) * tb * 0.5 + vc * (t - tb)
        z = np.where(in_blend, z_blend, z_after)
        v = np.where(in_blend, v0 + (vc - v0) * s, vc)
        a = np.where(in_blend, (vc - v0) / tb * ds, 0.0)
        below = z >= self.floor_z_ned_m
        return np.where(below, self.floor_z_ned_m, z), np.where(below, 0.0, v), np.where(below, 0.0, a)

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.maximum(np.atleast_1d(np.asarray(t_s, dtype=float)) - self.start_s, 0.0)
        z, v, a = self._z(t)
        n = len(t)
        p = np.tile(self.p0_ned_m, (n, 1))
        p[:, 2] = z
        vel = np.zeros((n, 3))
        vel[:, 2] = v
        acc = np.zeros((n, 3))
        acc[:, 2] = a
        return p, vel, acc

    def leashed(self, now_s: float, z_ned_m: float, leash_m: float) -> Crawl:
        """This crawl, or where it has run more than ``leash_m`` below ``z_ned_m`` (the estimate), the same crawl
        started later so that it is ``leash_m`` below now: a vehicle held back (a barrier, a gust, the failure
        ladder) then follows at the crawl's speed instead of catching up at the plan's down-speed bound."""
        t = max(now_s - self.start_s, 0.0)
        target = z_ned_m + leash_m
        if float(self._z(np.array([t]))[0][0]) <= target:
            return self
        lo, hi = 0.0, t  # z is non-decreasing in t: bisect for z(t') = target
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if float(self._z(np.array([mid]))[0][0]) > target:
                hi = mid
            else:
                lo = mid
        return dataclasses.replace(self, start_s=now_s - lo)

    def reached_floor(self, now_s: float) -> bool:
        return bool(self._z(np.array([now_s - self.start_s]))[0][0] >= self.floor_z_ned_m)

    @property
    def end_s(self) -> float:
        return math.inf


def spool_thrust(t_since_contact_s: float, start_thrust_norm: float, cfg: LandingConfig) -> float:
    """Thrust during the spool-down: linear from the touchdown value to idle, then idle."""
    f = min(1.0, max(0.0, t_since_contact_s / cfg.spool_down_s))
    return float(start_thrust_norm + (min(cfg.idle_thrust_norm, start_thrust_norm) - start_thrust_norm) * f)
