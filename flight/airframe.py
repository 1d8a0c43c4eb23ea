"""The one airframe definition shared by the simulator and (later) the NMPC.

Defaults are PX4 v1.16 SIH quadx (docs/design.md §4). Motor order and signs are PX4's
quad-x: motor k's normalized command u_k in [0, 1] produces thrust T_max * u_k along
body -z and the torques of ``mixer_matrix``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GRAVITY_MPS2 = 9.80665  # PX4 CONSTANTS_ONE_G

# Per-motor torque signs (PX4 quad-x, docs/design.md §4).
ROLL_SIGNS = (-1.0, 1.0, 1.0, -1.0)
PITCH_SIGNS = (1.0, -1.0, 1.0, -1.0)
YAW_SIGNS = (1.0, 1.0, -1.0, -1.0)


class AirframeError(ValueError):
    """An airframe parameter is out of its physical range."""


@dataclass(frozen=True)
class Airframe:
    mass_kg: float = 1.0
    inertia_kgm2: tuple[float, float, float] = (0.025, 0.025, 0.030)
    motor_thrust_max_n: float = 5.0
    motor_torque_max_nm: float = 0.1
    arm_length_m: float = 0.2  # lever per axis (x and y)
    motor_time_constant_s: float = 0.05
    drag_linear_n_per_mps: float = 1.0
    drag_angular_nm_per_radps: float = 0.025
    gravity_mps2: float = field(default=GRAVITY_MPS2)

    def __post_init__(self) -> None:
        positive = {
            "mass_kg": self.mass_kg,
            "motor_thrust_max_n": self.motor_thrust_max_n,
            "motor_torque_max_nm": self.motor_torque_max_nm,
            "arm_length_m": self.arm_length_m,
            "motor_time_constant_s": self.motor_time_constant_s,
            "gravity_mps2": self.gravity_mps2,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise AirframeError(f"airframe.{name} must be a positive finite number, got {value!r}")
        for name in ("drag_linear_n_per_mps", "drag_angular_nm_per_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise AirframeError(f"airframe.{name} must be >= 0, got {value!r}")
        if len(self.inertia_kgm2) != 3 or not all(math.isfinite(j) and j > 0 for j in self.inertia_kgm2):
            raise AirframeError(f"airframe.inertia_kgm2 must be three positive numbers, got {self.inertia_kgm2!r}")
        if 4.0 * self.motor_thrust_max_n <= self.mass_kg * self.gravity_mps2:
            raise AirframeError("airframe cannot hover: 4 * motor_thrust_max_n <= mass_kg * gravity_mps2")

    @property
    def hover_thrust_norm(self) -> float:
        """Collective normalized thrust that balances gravity (linear thrust model)."""
        return self.mass_kg * self.gravity_mps2 / (4.0 * self.motor_thrust_max_n)

    @property
    def hover_motor_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_mps2 / 4.0

    def inertia_diag(self) -> np.ndarray:
        return np.asarray(self.inertia_kgm2, dtype=float)

    def mixer_matrix(self) -> np.ndarray:
        """4x4 map from motor commands u (0..1) to [total thrust N, tau_x, tau_y, tau_z N m] in FRD."""
        lt = self.arm_length_m * self.motor_thrust_max_n
        return np.array(
            [
                [self.motor_thrust_max_n] * 4,
                [lt * s for s in ROLL_SIGNS],
                [lt * s for s in PITCH_SIGNS],
                [self.motor_torque_max_nm * s for s in YAW_SIGNS],
            ]
        )


SIH_QUADX = Airframe()
