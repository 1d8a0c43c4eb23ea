"""The simulator's estimator-error profiles (sim/realism.py): the px4-sih bias has the statistics measured on
PX4 SIH, the reported velocity error is the bias's rate, and PX4's Hold flies the estimate, so a vehicle put
in Hold on the ground while armed lifts off when the estimate drifts (as it did on PX4 v1.16)."""

import numpy as np
import pytest

from sim.commander import NavState
from sim.config import load_sim_config
from sim.realism import ESTIMATOR_PROFILES, EstimatorDrift
from sim.world import SimWorld


def test_px4_sih_profile_statistics_match_the_measurements():
    """PX4's log of 48 flights (tools/px4_estimator_fit.py, docs/simulator.md#estimator): the height error at
    arming std 0.33 m; in the air, with the height zeroed at arming as the session does, 3-D p50/p99 0.40/0.88 m,
    horizontal p50 0.28 m. And the zeroed p99 stays within the px4-sih barrier budget it stands for."""
    from flight.safety import ESTIMATE_P99_M
    d = EstimatorDrift(ESTIMATOR_PROFILES["px4-sih"], 2000, np.random.default_rng(4))
    for _ in range(1000):  # 10 s on the pad, then armed
        d.step(0.01)
    at_arming = d.position_error.copy()
    h, e3 = [], []
    for k in range(3000):
        d.step(0.01)
        if k >= 230 and k % 50 == 0:
            err = d.position_error - np.array([0.0, 0.0, 1.0]) * at_arming[:, 2:3]
            h.append(np.hypot(err[:, 0], err[:, 1]))
            e3.append(np.linalg.norm(err, axis=1))
    h, e3 = np.concatenate(h), np.concatenate(e3)
    assert 0.28 <= at_arming[:, 2].std() <= 0.38
    assert 0.20 <= np.median(h) <= 0.32 and 0.33 <= np.median(e3) <= 0.45
    assert 0.80 <= np.percentile(e3, 99) <= ESTIMATE_P99_M["px4-sih"]


def test_px4_sih_height_error_changes_as_slowly_as_pxs():
    """The height error's change over 1 s, which a landing's true speed inherits (an estimate held on a crawl at
    0.2 m/s sinks at 0.2 minus this): |change| p50/p95/p99 0.06/0.17/0.21 m in the air on 48 PX4 SIH logs
    (tools/px4_estimator_fit.py)."""
    d = EstimatorDrift(ESTIMATOR_PROFILES["px4-sih"], 500, np.random.default_rng(5))
    z = []
    for _ in range(3000):
        d.step(0.01)
        z.append(d.bias[:, 2].copy())
    z = np.array(z)
    r = np.abs(z[100:] - z[:-100])  # over 1 s
    assert 0.03 <= np.median(r) <= 0.06 and 0.12 <= np.percentile(r, 95) <= 0.18 and np.percentile(r, 99) <= 0.23


def test_mocap_profile_adds_no_bias():
    d = EstimatorDrift(ESTIMATOR_PROFILES["mocap"], 4, np.random.default_rng(0))
    d.step(1.0)
    assert not d.enabled and np.all(d.bias == 0) and np.all(d.rate == 0)


def test_reported_position_and_velocity_errors_are_consistent():
    """Horizontally the reported velocity's error is the position error's derivative: integrating it gives the
    position error's change (one consistent state, not two independent noises)."""
    d = EstimatorDrift(ESTIMATOR_PROFILES["px4-sih"], 200, np.random.default_rng(1))
    b0, integ = d.bias.copy(), np.zeros((200, 3))
    for _ in range(100):
        d.step(0.01)
        integ += d.velocity_error * 0.01
    change = (d.bias - b0)[:, :2]
    assert np.percentile(np.abs(change - integ[:, :2]), 95) < 0.2 * np.percentile(np.abs(change), 95)


def test_px4_sih_vertical_speed_error_wanders_as_measured():
    """Vertically PX4's EKF2 speed wandered by 0.22-0.25 m/s (std, > 3 s correlated) while the vehicle sat on the
    ground (tools/px4_swarm.py, two SIH instances): the profile's own vertical velocity error, which the
    position error does not integrate (its stationary spread stays the measured one)."""
    d = EstimatorDrift(ESTIMATOR_PROFILES["px4-sih"], 2000, np.random.default_rng(2))
    v, z = [], []
    for k in range(3000):
        d.step(0.01)
        if k % 50 == 0:
            v.append(d.velocity_error[:, 2].copy())
            z.append(d.bias[:, 2].copy())
    v, z = np.array(v), np.array(z)
    assert 0.18 <= v.std() <= 0.26 and 0.35 <= np.percentile(np.abs(v), 95) <= 0.5
    assert np.corrcoef(v[:-2].ravel(), v[2:].ravel())[0, 1] > 0.7  # 1 s apart: still mostly the same error
    assert 0.5 <= np.percentile(np.abs(z), 99) <= 0.9  # the wander alone (the pad offset comes on top)


def test_hold_entered_on_the_ground_while_armed_lifts_off_when_the_estimate_drifts():
    cfg = load_sim_config(vehicles=1, failsafe_action="hold", offboard_loss_timeout_s=0.5,
                          **{"realism.enabled": True, "realism.estimator": "px4-sih", "realism.gust_sigma_mps": 0.0})
    w = SimWorld(cfg)
    c = w.commanders[0]
    t = 0.0
    for _ in range(150):  # OFFBOARD on the ground at 0.3 thrust: armed, never landed (PX4's detector)
        t += 0.01
        w.set_offboard_setpoint(0, t, np.array([1.0, 0, 0, 0]), np.zeros(3), 0.3)
        if abs(t - 0.5) < 1e-6:
            c.set_mode(t, NavState.OFFBOARD)
            assert c.arm(t, force=False) == 0
            w.on_armed(0)
        w.advance(t)
    assert c.armed and not c.landed and w.truth.on_ground[0]
    for _ in range(100):  # the companion stops: offboard loss -> Hold, on the ground
        t += 0.01
        w.advance(t)
    assert c.nav_state is NavState.AUTO_LOITER and c.armed
    d = w.est_drift
    d.enabled = False  # freeze the random drift (no velocity error), then move the estimate 0.6 m down
    d.bias[0, 2] += 0.6
    d.rate[:] = d.bias / d.p.bias_tau_s
    for _ in range(800):
        t += 0.01
        w.advance(t)
    assert -w.truth.pos_ned_m[0][2] == pytest.approx(0.6, abs=0.15)  # lifted to hold the drifted estimate
    assert c.armed and not c.landed
