"""The estimate's velocity held to its own position (sans-I/O, docs/flight.md#landing).

PX4's EKF2 fuses GPS velocity apart from position, and on SIH its velocity estimate ran 0.3-0.6 m/s off
for seconds while its position stood still (horizontally, hovering; vertically, sitting on the ground).
The landing bounds the plan's speeds (the crawl's 0.25 m/s sideways, 0.1 m/s up, 0.35 m/s down) on that
velocity, so a bias became a forced true motion: a crawl that had to keep an estimated -0.4 m/s within
+-0.25 m/s flew east at 0.15-0.65 m/s, and landings on PX4 ended 0.6-2.1 m from their goal.

A second-order observer of the position's own rate:
    p_hat' = (v - b) + k1 (p - p_hat),    b' = -k2 (p - p_hat)
so that b converges to the mean of v - dp/dt over about 2/omega: the part of the velocity estimate that the
position does not follow. ``corrected(v)`` = v - b. A position jump (an EKF reset) would pull b for a
second; the position-fault check (flight.position_fault) catches jumps before they reach here.
"""

from __future__ import annotations

import math

import numpy as np

# critically damped; the corrected velocity is the raw one above ~0.5 Hz and the position's rate below. At 0.8
# rad/s (b settling in ~5 s) the px4-sih profile's own vertical speed error (std 0.2 m/s, 3 s correlated) outran
# it: a crawl's true vertical speed wandered with std 0.14 m/s (0.07 on the mocap profile) and the failure
# ladder braked a crawl 0.7 m up on a speed 0.4 m/s off. 3 rad/s: 0.12 m/s at 100 Hz, and at the laptop
# swarm's 20 Hz px4-sih touchdowns of at most 0.69 m/s (12 seeds; 0.89 at 0.8 rad/s). Faster is not better at
# 20 Hz: at 6 rad/s the position's noise came through (0.98 m/s; on the mocap profile 0.81 against 0.62)
OMEGA_RADPS = 3.0
BIAS_MAX_MPS = 1.0  # more than this is not a bias but a fault (left to the position-fault check)


class VelocityBias:
    def __init__(self, omega_radps: float = OMEGA_RADPS) -> None:
        self.k1, self.k2 = 2.0 * omega_radps, omega_radps * omega_radps
        self.p_hat: np.ndarray | None = None
        self.bias = np.zeros(3)
        self._t: float | None = None

    def reset(self) -> None:
        self.p_hat, self.bias, self._t = None, np.zeros(3), None

    def shift(self, delta_ned_m: np.ndarray) -> None:
        """The position's frame moved by ``delta_ned_m`` (Px4Link.zero_down): move the tracked position with it,
        so that the re-referencing is not read as the position's own motion."""
        if self.p_hat is not None:
            self.p_hat = self.p_hat + np.asarray(delta_ned_m, dtype=float)

    def update(self, t_s: float, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray) -> np.ndarray:
        p, v = np.asarray(pos_ned_m, dtype=float), np.asarray(vel_ned_mps, dtype=float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return self.bias
        if self.p_hat is None or self._t is None or not math.isfinite(t_s):
            self.p_hat, self._t = p.copy(), t_s
            return self.bias
        dt = t_s - self._t
        self._t = t_s
        if not 0.0 < dt <= 0.5:  # a repeat, or a gap: restart the position, keep the bias
            self.p_hat = p.copy()
            return self.bias
        e = p - self.p_hat
        self.p_hat = self.p_hat + (v - self.bias + self.k1 * e) * dt
        self.bias = np.clip(self.bias - self.k2 * e * dt, -BIAS_MAX_MPS, BIAS_MAX_MPS)
        return self.bias

    def corrected(self, vel_ned_mps: np.ndarray) -> np.ndarray:
        return np.asarray(vel_ned_mps, dtype=float) - self.bias
