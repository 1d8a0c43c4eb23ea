"""Position faults, sans-I/O (docs/design.md §9): an estimate that freezes or jumps, and what the vehicle
flies then.

A state estimate can go wrong without going stale: PX4 keeps streaming LOCAL_POSITION_NED while its
estimator has frozen, or resets it to a place metres away. Closing the NMPC's loop on it would fly the
vehicle, at full authority, towards where the estimate says it is not. :class:`EstimateCheck` watches
every new sample:

- a **jump**: the position is farther from where the previous sample predicts it (position plus mean
  velocity times the gap) than ``jump_m``, widened by what the vehicle can accelerate in the gap;
- a **freeze**: position and velocity unchanged, bit for bit, for ``freeze_s`` in the air (a live
  estimator's output always moves in its low bits; two messages of one sample are not a freeze). Not
  in a landing's crawl, where the vehicle may already rest on the ground (and a noiseless simulated
  estimate is constant there).

A fault is latched for the rest of the flight, and the position is never used again. After a position
jump the velocity is still watched: it must keep changing (not frozen) and stay continuous (no step
larger than the vehicle can accelerate). While it does, the vehicle flies :class:`VelocityDescent`: a
velocity loop alone, no position in it, that brakes and lands as the landing does (descent, crawl,
contact from the vertical speed and the thrust), its height dead-reckoned from the last good sample
through the velocity. When the velocity is
not usable (a freeze, or a velocity step), nothing the estimate says can close a loop: PX4's own Land
takes the vehicle, since PX4 has sensors the companion does not see (barometer, IMU), like PX4's
Descend. An open-loop, attitude-only descent was measured first and dropped: in the simulator's 1 m/s
gusts it touched down at a median 2.3-2.6 m/s, up to 6.7 m/s after climbing 2.6-3.9 m unseen (8
validation seeds). The neighbours get the last good sample, flagged, with its own stamp: its age grows,
so they treat the vehicle as lost (full responsibility, a radius that grows to its cap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PositionFaultConfig:
    jump_m: float = 0.5  # a sample this far from the previous one's prediction is a jump ...
    accel_max_mps2: float = 10.0  # ... plus what the vehicle can accelerate in the gap (0.5 a dt^2)
    velocity_step_mps: float = 1.0  # a velocity change larger than this plus accel_max * gap is a step
    freeze_s: float = 0.3  # position and velocity (or velocity alone, after a jump) unchanged this long: frozen
    max_gap_s: float = 1.0  # a longer gap between samples restarts the test (a stale estimate is the ladder's)
    # the velocity loop's gains, chosen on 8 validation seeds in the harness's gusts (jump scenario): 2/s and 3/s^2
    # touched down at a median 0.87 m/s, mostly the sideways drift a loop without position lets gusts build
    speed_gain_per_s: float = 6.0  # proportional, every axis
    speed_integral_per_s2: float = 6.0  # integral, vertical (the thrust trim, slow gusts)

    def __post_init__(self) -> None:
        if not (self.jump_m > 0 and self.accel_max_mps2 >= 0 and self.velocity_step_mps > 0
                and self.freeze_s > 0 and self.max_gap_s > 0):
            raise ValueError("position_fault: jump_m, velocity_step_mps, freeze_s and max_gap_s must be > 0, "
                             "accel_max_mps2 >= 0")
        if not (0.0 < self.speed_gain_per_s <= 10.0 and 0.0 <= self.speed_integral_per_s2 <= 20.0):
            raise ValueError("position_fault: speed_gain_per_s in (0, 10], speed_integral_per_s2 in [0, 20]")


@dataclass(frozen=True)
class GoodSample:
    stamp_s: float
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    sample_s: float = math.nan  # the autopilot's own sample time, NaN if not sent


class EstimateCheck:
    def __init__(self, cfg: PositionFaultConfig = PositionFaultConfig()) -> None:
        self.cfg = cfg
        self.last_good: GoodSample | None = None  # the last sample before a position fault
        self.fault: str | None = None  # latched: what was found first
        self.velocity_fault: str | None = None  # latched: the velocity is unusable too
        self._prev: GoodSample | None = None  # the previous distinct sample
        self._unchanged_since_s: float | None = None

    def reset(self) -> None:
        """On the ground, before a take-off: a new flight, a fresh test."""
        self.__init__(self.cfg)

    @property
    def velocity_ok(self) -> bool:
        return self.velocity_fault is None

    def update(self, stamp_s: float, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray, *,
               sample_s: float = math.nan, still_possible: bool = False) -> bool:
        """One sample of the estimate (call only with new ones, in the air), received at ``stamp_s``. True when
        this sample found a fault (the first position fault, or the velocity's after it). ``sample_s``: when the
        autopilot sampled it, on its own clock: the jump and step tests take the gap the vehicle flew from it
        (a backlog read in one burst has receipts 1 ms apart for samples up to 0.25 s apart); the freeze test
        keeps receipt time, which runs on whatever the estimator does. ``still_possible``: the vehicle may be
        resting on the ground (a landing's crawl), where a noiseless estimate is constant: no freeze test."""
        c = self.cfg
        if self.velocity_fault is not None:
            return False
        p, v = np.asarray(pos_ned_m, float), np.asarray(vel_ned_mps, float)
        prev = self._prev
        here = GoodSample(stamp_s, p.copy(), v.copy(), sample_s)
        dt_sample = sample_s - prev.sample_s if prev is not None else math.nan
        if prev is None or not (0.0 <= stamp_s - prev.stamp_s <= c.max_gap_s):
            self._accept(here)
            return False
        # the autopilot's gap where it is plausible; else (not sent, or a sample clock gone wrong) the receipt's,
        # so that a broken time_usec can never switch the test off
        dt = dt_sample if 0.0 <= dt_sample <= c.max_gap_s else stamp_s - prev.stamp_s
        same_v = np.array_equal(v, prev.vel_ned_mps)
        if same_v and (self.fault is not None or np.array_equal(p, prev.pos_ned_m)):
            if still_possible:
                self._unchanged_since_s = None
                return False
            since = self._unchanged_since_s if self._unchanged_since_s is not None else prev.stamp_s
            self._unchanged_since_s = since
            if stamp_s - since < c.freeze_s:
                return False  # the same sample again, so far
            what = "velocity" if self.fault is not None else "position and velocity"
            return self._found(f"estimate frozen: {what} unchanged for {stamp_s - since:.2f} s in flight",
                               velocity=True)
        self._unchanged_since_s = None
        dv = float(np.linalg.norm(v - prev.vel_ned_mps))
        if dv > c.velocity_step_mps + c.accel_max_mps2 * dt:
            return self._found(f"estimate's velocity stepped {dv:.2f} m/s in {dt * 1e3:.0f} ms", velocity=True)
        if self.fault is None:
            off = float(np.linalg.norm(p - (prev.pos_ned_m + 0.5 * (prev.vel_ned_mps + v) * dt)))
            if off > c.jump_m + 0.5 * c.accel_max_mps2 * dt * dt:
                self._prev = here
                return self._found(f"estimate jumped {off:.2f} m in {dt * 1e3:.0f} ms (limit {c.jump_m:g} m)",
                                   velocity=False)
        self._accept(here)
        return False

    def _accept(self, s: GoodSample) -> None:
        self._prev = s
        if self.fault is None:
            self.last_good = s

    def _found(self, why: str, *, velocity: bool) -> bool:
        if self.fault is None:
            self.fault = why
        if velocity:
            self.velocity_fault = why
        return True


class VelocityDescent:
    """The landing on the velocity alone (no position in it): the height is dead-reckoned from the last good
    sample through the live velocity, so the descent is the landing's own (``descent_speed_mps`` above the
    crawl height, ``crawl_speed_mps`` below it, a contact looked for only in the crawl), while the horizontal
    velocity is braked to zero. Returns the acceleration to command (NED, m/s^2), within the tilt limit."""

    def __init__(self, cfg: PositionFaultConfig, good: GoodSample, now_s: float, ground_z_ned_m: float, *,
                 descent_speed_mps: float, crawl_speed_mps: float, crawl_height_m: float, floor_depth_m: float,
                 tilt_accel_max_mps2: float) -> None:
        self.cfg = cfg
        self.speeds_mps = (descent_speed_mps, crawl_speed_mps)
        self.crawl_height_m, self.floor_depth_m = crawl_height_m, floor_depth_m
        self._a_h_max = tilt_accel_max_mps2
        # where the vehicle is now, had it flown on at its last good velocity since that sample
        self.height_m = ground_z_ned_m - float(good.pos_ned_m[2] + good.vel_ned_mps[2] * max(0.0, now_s - good.stamp_s))
        self._int_z = 0.0
        self._t_s = now_s

    @property
    def crawling(self) -> bool:
        return self.height_m <= self.crawl_height_m

    @property
    def below_floor(self) -> bool:
        """Deeper than every ground the vertical budget allows, and still no contact."""
        return self.height_m < -self.floor_depth_m

    def step(self, now_s: float, vel_ned_mps: np.ndarray) -> np.ndarray:
        c = self.cfg
        v = np.asarray(vel_ned_mps, float)
        dt = max(0.0, now_s - self._t_s)
        self._t_s = now_s
        self.height_m -= float(v[2]) * dt
        err = np.array([0.0, 0.0, self.speeds_mps[1] if self.crawling else self.speeds_mps[0]]) - v
        # on the ground the contact test needs the thrust at 0.6 x hover or less, a command of >= 3.9 m/s^2 down;
        # with the integral bounded at 0.5 (3 m/s^2) the crawl's speed error had to supply the rest, which it did
        # at 0.2 m/s (4.2) but not at 0.15 (3.9): a vehicle sat armed on the ground (the estimate-jump stress
        # test). Down, the bound is 1.0 (6 m/s^2), as in the failure ladder's braking descent
        self._int_z = float(np.clip(self._int_z + err[2] * dt, -0.5, 1.0))
        a = c.speed_gain_per_s * err
        a[2] += c.speed_integral_per_s2 * self._int_z
        h = float(np.linalg.norm(a[:2]))
        if h > self._a_h_max:
            a[:2] *= self._a_h_max / h
        return a
