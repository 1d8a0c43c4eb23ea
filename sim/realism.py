"""Disturbances and imperfections: wind with Ornstein-Uhlenbeck gusts, estimate noise,
and a draining battery (sans-I/O, seeded, vectorized)."""

from __future__ import annotations

import math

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
