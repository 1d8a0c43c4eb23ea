"""PX4 v1.16's multicopter land detector, sans-I/O (src/modules/land_detector, MulticopterLandDetector).

Why it is modelled closely: a companion that flies attitude/thrust setpoints can only
complete a landing if its thrust on the ground satisfies *this* rule; an earlier simulator
declared "landed" after 0.3 s of ground contact whatever the thrust, and hid a landing
that never completed on PX4 (the vehicle stayed armed at ~0.3 thrust, IN_AIR).

The chain, each stage a hysteresis that turns true only after its condition held for
LNDMC_TRIG_TIME / 3 (0.33 s) and turns false at once:

- ground contact: low throttle (thrust <= MPC_THR_MIN + 30 % of (hover - MPC_THR_MIN);
  60 % where the hover-thrust estimator runs, i.e. in PX4's own climb-rate modes), no
  vertical movement (|v_z| < LNDMC_Z_VEL_MAX, x2.5 once landed), no horizontal movement
  (|v_xy| <= LNDMC_XY_VEL_MAX); in a climb-rate mode (Hold, Land) a descent must also be
  commanded until maybe-landed;
- maybe landed: ground contact, no free fall (specific force >= 2 m/s^2, 0.3 s), no
  rotation (|w_xy| <= LNDMC_ROT_MAX, x2.5 once landed) and thrust at the minimum: in
  offboard attitude/rate mode (no climb-rate control) thrust <= MPC_MANTHR_MIN + 0.01,
  in a climb-rate mode thrust <= MPC_THR_MIN + 10 % of (hover - MPC_THR_MIN);
- landed: maybe landed, held.

Disarmed, every stage is true. Each time is multiplied by ``hysteresis_factor`` (3, as PX4
does while its range finder is observable but invalid, which is what SIH measured). Not
modelled: the distance-sensor "close to ground" check and the 8 s no-vertical-estimate path
(the simulator always has a vertical velocity estimate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class LandDetectorParams:
    trig_time_s: float = 1.0  # LNDMC_TRIG_TIME
    z_vel_max_mps: float = 0.25  # LNDMC_Z_VEL_MAX
    xy_vel_max_mps: float = 1.5  # LNDMC_XY_VEL_MAX
    rot_max_deg: float = 20.0  # LNDMC_ROT_MAX
    thr_min_norm: float = 0.12  # MPC_THR_MIN
    manthr_min_norm: float = 0.08  # MPC_MANTHR_MIN
    freefall_acc_mps2: float = 2.0
    freefall_time_s: float = 0.3
    # PX4 triples the three hysteresis times while a range finder is observable but not valid (SIH's, on the
    # ground). Measured on PX4 v1.16 SIH with swarmd's landing: 2.4 s from idle thrust to "landed" (1 s x 2
    # stages plus the telemetry path), so 3 here; 1 is PX4 without a range finder
    hysteresis_factor: int = 3


@dataclass(frozen=True)
class LandInputs:
    """One update's inputs, as PX4's detector sees them (estimate, setpoint, mode)."""

    armed: bool
    thrust_norm: float  # the collective thrust the inner loops are flying
    vel_ned_mps: tuple[float, float, float]
    rate_xy_radps: float  # |(roll rate, pitch rate)|
    specific_force_mps2: float  # accelerometer norm (about g at rest on the ground, about 0 falling)
    climb_rate_control: bool  # PX4 controls the climb rate (Hold, Land, Position); False in offboard attitude
    descent_commanded: bool  # climb-rate modes: a descent >= 1.1 LNDMC_Z_VEL_MAX is commanded


class _Hysteresis:
    """PX4's systemlib::Hysteresis with a delay only from false to true."""

    def __init__(self, state: bool, delay_s: float) -> None:
        self.state = state
        self.delay_s = delay_s
        self._requested = state
        self._since_s = 0.0

    def update(self, want: bool, now_s: float) -> bool:
        if want != self.state:
            if want != self._requested:
                self._requested = want
                self._since_s = now_s
        else:
            self._requested = self.state
        if self._requested != self.state:
            delay = self.delay_s if self._requested else 0.0
            if now_s >= self._since_s + delay:
                self.state = self._requested
        return self.state


class LandDetector:
    def __init__(self, params: LandDetectorParams = LandDetectorParams(), hover_thrust_norm: float = 0.5) -> None:
        self._freefall = _Hysteresis(False, params.freefall_time_s)
        self._contact = _Hysteresis(True, 0.0)
        self._maybe = _Hysteresis(True, 0.0)
        self._landed = _Hysteresis(True, 0.0)
        self.configure(params, hover_thrust_norm)

    def configure(self, params: LandDetectorParams, hover_thrust_norm: float) -> None:
        """New parameters (PARAM_SET in flight), thresholds and hysteresis times both, as PX4 re-reads them."""
        self.p = params
        self.hover = hover_thrust_norm
        t = params.trig_time_s / 3.0 * params.hysteresis_factor
        self._freefall.delay_s = params.freefall_time_s
        for h in (self._contact, self._maybe, self._landed):
            h.delay_s = t

    @property
    def ground_contact(self) -> bool:
        return self._contact.state

    @property
    def maybe_landed(self) -> bool:
        return self._maybe.state

    @property
    def landed(self) -> bool:
        return self._landed.state

    def update(self, now_s: float, x: LandInputs) -> bool:
        """Advance to ``now_s`` (PX4 runs it at 100 Hz); returns ``landed``."""
        p = self.p
        self._freefall.update(x.specific_force_mps2 < p.freefall_acc_mps2, now_s)
        self._contact.update(self._ground_contact(x), now_s)
        self._maybe.update(self._maybe_landed(x), now_s)
        self._landed.update(not x.armed or self._maybe.state, now_s)
        return self._landed.state

    def _ground_contact(self, x: LandInputs) -> bool:
        p = self.p
        vz_max = p.z_vel_max_mps * (2.5 if self._landed.state else 1.0)
        vertical = not abs(x.vel_ned_mps[2]) < vz_max
        horizontal = math.hypot(x.vel_ned_mps[0], x.vel_ned_mps[1]) > p.xy_vel_max_mps
        share = 0.6 if x.climb_rate_control else 0.3  # PX4 relaxes it where the hover-thrust estimate is valid
        low_throttle = x.thrust_norm <= p.thr_min_norm + (self.hover - p.thr_min_norm) * share
        contact = low_throttle
        if x.climb_rate_control and not self._maybe.state and not self._landed.state:
            contact = contact and x.descent_commanded
        return not x.armed or (contact and not horizontal and not vertical)

    def _maybe_landed(self, x: LandInputs) -> bool:
        p = self.p
        if x.climb_rate_control:
            min_thrust = p.thr_min_norm + (self.hover - p.thr_min_norm) * 0.1
        else:
            min_thrust = p.manthr_min_norm + 0.01
        rot_max = math.radians(p.rot_max_deg) * (2.5 if self._landed.state else 1.0)
        return not x.armed or (x.thrust_norm <= min_thrust and not self._freefall.state
                               and not x.rate_xy_radps > rot_max and self._contact.state)
