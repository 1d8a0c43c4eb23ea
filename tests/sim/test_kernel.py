"""The CasADi tick kernel computes the same flight as the numpy reference."""

import math

import numpy as np
import pytest

from flight import quaternion as quat
from sim.commander import NavState
from sim.config import load_sim_config
from sim.world import SimWorld


def scripted(engine: str, wind: bool):
    cfg = load_sim_config(vehicles=3, engine=engine, **{"realism.enabled": wind, "realism.pos_noise_m": 0.0})
    w = SimWorld(cfg)
    for i in range(3):
        c = w.commanders[i]
        c.on_setpoint(0.0)
        c.set_mode(0.0, NavState.OFFBOARD)
        c.arm(0.0, force=True)
    h = w.airframe.hover_thrust_norm
    trace = []
    t = 0.0
    for k in range(1, 2501):  # 10 s at 250 Hz ticks
        t = k * 0.004
        # vehicle 0: climb then attitude steps; 1: body rates incl. saturating demands; 2: climb, then Land
        w.set_offboard_setpoint(0, t, quat.from_euler(0.3 * math.sin(t), 0.2 * (t > 3), 0.5 * t),
                                None, 0.7 if t < 1.5 else h)
        w.set_offboard_setpoint(1, t, None, np.array([3.0 * (2 < t < 2.5), -4.0 * (3 < t < 3.2), 2.0]),
                                0.95 if t < 1.0 else h)
        if t < 1.5:
            w.set_offboard_setpoint(2, t, quat.from_euler(0, 0, 0), None, 0.6)
        elif k == 400:
            w.commanders[2].land(t)
        w.advance(t)
        trace.append(np.concatenate([w.truth.pos_ned_m.ravel(), w.truth.q_nb.ravel(), w.truth.motor_norm.ravel()]))
    return w, np.array(trace)


@pytest.mark.parametrize("wind", [False, True])
def test_kernel_matches_numpy_reference(wind):
    w_np, a = scripted("numpy", wind)
    w_ca, b = scripted("casadi", wind)
    d = np.abs(a - b)
    pos, q, motors = d[:, :9].reshape(-1, 3, 3), d[:, 9:21].reshape(-1, 3, 4), d[:, 21:].reshape(-1, 3, 4)
    assert pos.max() < 1e-6
    for v in (0, 2):  # attitude steps, climb and Land: the same numbers
        assert q[:, v].max() < 1e-9 and motors[:, v].max() < 1e-9
    # Vehicle 1 saturates its yaw axis. The rate loop's saturation flags are comparisons at 1e-6;
    # a rounding-level flip freezes one implementation's yaw integrator a tick earlier, which
    # shows in its yaw only, at this size.
    assert q[:, 1].max() < 1e-2 and motors[:, 1].max() < 1e-3
    assert w_np.commanders[2].landed and w_ca.commanders[2].landed
    assert w_np.separation.min_distance_m == pytest.approx(w_ca.separation.min_distance_m, abs=1e-9)
    assert w_np.saturated_steps[[0, 2]].tolist() == w_ca.saturated_steps[[0, 2]].tolist()
    assert w_np.saturated_steps[1] == pytest.approx(w_ca.saturated_steps[1], rel=0.1)
    assert w_np.airborne_steps[[0, 2]].tolist() == w_ca.airborne_steps[[0, 2]].tolist()
    assert w_np.airborne_steps[1] == pytest.approx(w_ca.airborne_steps[1], rel=0.05)
    assert w_ca.saturated_steps[1] > 0  # the scenario really saturates
    assert np.allclose(w_np.max_touchdown_speed_mps[[0, 2]], w_ca.max_touchdown_speed_mps[[0, 2]], atol=1e-9)
