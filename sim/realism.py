"""Disturbances and imperfections: wind with Ornstein-Uhlenbeck gusts, estimate noise,
and a draining battery (sans-I/O, seeded, vectorized)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.config import RealismConfig

CELL_FULL_V = 4.2
CELL_EMPTY_V = 3.5
INTERNAL_RESISTANCE_OHM = 0.03
AVIONICS_CURRENT_A = 0.5
# Electrical power per newton of thrust at hover for a small quad (about 10 W/N).
POWER_PER_THRUST_W_PER_N = 10.0


class Wind:
    """Mean wind plus an OU gust per vehicle and axis: dg = -g/tau dt + sigma sqrt(2/tau) dW."""

    def __init__(self, cfg: RealismConfig, n: int, rng: np.random.Generator) -> None:
        self.enabled = cfg.enabled
        self.mean = np.asarray(cfg.wind_mean_ned_mps, dtype=float) if cfg.enabled else np.zeros(3)
        self.sigma = cfg.gust_sigma_mps if cfg.enabled else 0.0
        self.tau = cfg.gust_tau_s
        self.gust = np.zeros((n, 3))
        self._rng = rng

    def step(self, dt_s: float) -> np.ndarray:
        if self.sigma > 0.0:
            a = math.exp(-dt_s / self.tau)
            self.gust = a * self.gust + self.sigma * math.sqrt(1.0 - a * a) * self._rng.standard_normal(self.gust.shape)
        return self.mean + self.gust


@dataclass(frozen=True)
class EstimatorProfile:
    """The error of the position estimate against truth: a second-order Gauss-Markov bias per vehicle and axis,
    so that the reported position and velocity errors agree (the velocity error is the bias's rate), and an
    optional vertical velocity error of its own."""

    bias_sigma_ne_m: float  # stationary std of each horizontal axis's bias
    bias_sigma_d_m: float  # and of the vertical one
    bias_tau_s: float  # correlation time of the bias
    rate_tau_s: float  # correlation time of its rate
    # and a vertical velocity error of its own, beyond the bias's rate (a second-order Gauss-Markov process of
    # this std and correlation time): PX4's EKF2 fuses GPS velocity apart from position, and on SIH its vertical
    # speed wandered by 0.22-0.25 m/s (std, > 3 s correlated) while the vehicle sat on the ground
    vel_sigma_d_mps: float = 0.0
    vel_tau_s: float = 3.0
    # the vertical bias's rate correlation time where it differs from the horizontal ones (None: rate_tau_s)
    rate_tau_d_s: float | None = None
    # and a constant vertical offset per vehicle, drawn once (std): what EKF2's height had drifted on the pad
    # before arming and then carried for the flight, apart from its wander in the air
    pad_sigma_d_m: float = 0.0


# "mocap": only the white noise of RealismConfig (a motion-capture-like estimate, the paper's flights).
# "px4-sih": fitted to PX4 v1.16 SIH's EKF2 against SIH ground truth (docs/px4.md, tools/px4_conformance.py).
ESTIMATOR_PROFILES = {
    "mocap": EstimatorProfile(0.0, 0.0, 1.0, 1.0),
    # Fitted to PX4's estimate error in 48 PX4 SIH logs as the daemon flies it (the height zeroed on the pad):
    # `python tools/px4_estimator_fit.py runs/px4-*` prints PX4's and this profile's figures side by side
    # (docs/simulator.md#estimator). The pad offset is what EKF2's height drifted on the ground before arming;
    # the vertical wander is a little faster than PX4's (harsher).
    "px4-sih": EstimatorProfile(bias_sigma_ne_m=0.21, bias_sigma_d_m=0.25, bias_tau_s=5.0, rate_tau_s=1.5,
                                vel_sigma_d_mps=0.2, vel_tau_s=3.0, rate_tau_d_s=1.5, pad_sigma_d_m=0.22),
}


class EstimatorDrift:
    """b' = r - b / tau_b with r an OU process (tau_r): Var(b) = sigma_r^2 tau_b^2 tau_r / (tau_b + tau_r), so
    sigma_r is chosen for the profile's stationary bias std; both start from their stationary distribution
    (PX4's estimate is already off on the ground)."""

    def __init__(self, profile: EstimatorProfile, n: int, rng: np.random.Generator) -> None:
        self.p = profile
        self._rng = rng
        sig_b = np.array([profile.bias_sigma_ne_m, profile.bias_sigma_ne_m, profile.bias_sigma_d_m])
        tb = profile.bias_tau_s
        tr = np.array([profile.rate_tau_s, profile.rate_tau_s,
                       profile.rate_tau_s if profile.rate_tau_d_s is None else profile.rate_tau_d_s])
        self._rate_tau_s = tr
        self.sigma_rate = sig_b / (tb * np.sqrt(tr / (tb + tr)))
        self.enabled = bool(np.any(sig_b > 0))
        self.bias = rng.standard_normal((n, 3)) * sig_b if self.enabled else np.zeros((n, 3))
        # the rate's stationary std given the bias: start it from its own marginal
        self.rate = rng.standard_normal((n, 3)) * self.sigma_rate if self.enabled else np.zeros((n, 3))
        self.pad = np.zeros((n, 3))
        if profile.pad_sigma_d_m > 0:
            self.pad[:, 2] = rng.standard_normal(n) * profile.pad_sigma_d_m
        # the vertical velocity's own error: the same process, its "bias" a speed (smooth: its rate is correlated)
        self._vel = EstimatorDrift(EstimatorProfile(0.0, profile.vel_sigma_d_mps, profile.vel_tau_s,
                                                    profile.vel_tau_s / 4), n, rng) \
            if profile.vel_sigma_d_mps > 0 else None

    @property
    def position_error(self) -> np.ndarray:
        """What the estimate's position is off by, (n, 3): the wandering bias and the pad's constant offset."""
        return self.bias + self.pad

    @property
    def velocity_error(self) -> np.ndarray:
        """What the estimate's velocity is off by: d(bias)/dt, consistent with the position error, plus the
        profile's own vertical velocity error."""
        v = self.rate - self.bias / self.p.bias_tau_s
        return v if self._vel is None else v + self._vel.bias

    def step(self, dt_s: float) -> None:
        if not self.enabled or dt_s <= 0:
            return
        if self._vel is not None:
            self._vel.step(dt_s)
        a = np.exp(-dt_s / self._rate_tau_s)
        noise = self._rng.standard_normal(self.rate.shape)
        self.rate = a * self.rate + self.sigma_rate * np.sqrt(1.0 - a * a) * noise
        self.bias = self.bias + (self.rate - self.bias / self.p.bias_tau_s) * dt_s  # not the velocity's own error


class Battery:
    """Coulomb-counting battery: current from electrical power of the thrust produced."""

    def __init__(self, cfg: RealismConfig, n: int) -> None:
        self.enabled = cfg.enabled
        self.cells = cfg.battery_cells
        self.capacity_mah = cfg.battery_capacity_mah
        self.scale = cfg.battery_drain_scale if cfg.enabled else 0.0
        self.consumed_mah = np.zeros(n)
        self.current_a = np.zeros(n)

    def step(self, thrust_n: np.ndarray, powered: np.ndarray, dt_s: float) -> None:
        v = self.voltage_v()
        power_w = POWER_PER_THRUST_W_PER_N * thrust_n * powered
        self.current_a = (AVIONICS_CURRENT_A + power_w / np.maximum(v, 1.0)) * self.scale
        self.consumed_mah = np.minimum(self.consumed_mah + self.current_a * dt_s / 3.6, self.capacity_mah)

    def remaining(self) -> np.ndarray:
        return np.clip(1.0 - self.consumed_mah / self.capacity_mah, 0.0, 1.0)

    def voltage_v(self) -> np.ndarray:
        cell = CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * self.remaining()
        return self.cells * cell - INTERNAL_RESISTANCE_OHM * self.current_a
