"""The velocity held to its own position (flight/velocity_bias.py), and the landing that flies on it."""

import numpy as np
import pytest

from flight.lifecycle import FlightLifecycle
from flight.vehicle import Phase
from flight.velocity_bias import VelocityBias
from tests.flight.test_landing import fly, harness, run_lifecycle


@pytest.fixture(scope="module")
def nmpc():
    return harness(realism=False).sessions[0].ctrl.nmpc


def test_a_velocity_that_the_position_does_not_follow_is_found_as_a_bias():
    vb = VelocityBias()
    for k in range(800):  # standing still, the estimate saying 0.4 m/s west and 0.2 m/s up (PX4 SIH)
        vb.update(0.01 * k, np.zeros(3), np.array([0.0, -0.4, -0.2]))
    assert np.allclose(vb.bias, [0.0, -0.4, -0.2], atol=0.02)
    assert np.allclose(vb.corrected(np.array([0.0, -0.4, -0.2])), 0.0, atol=0.02)


def test_a_true_motion_is_not_a_bias_and_bad_samples_change_nothing():
    vb = VelocityBias()
    for k in range(800):  # flying east at 1 m/s, accelerating north: the velocity agrees with the position
        t = 0.01 * k
        vb.update(t, np.array([0.25 * t * t, t, 0.0]), np.array([0.5 * t, 1.0, 0.0]))
    assert np.abs(vb.bias).max() < 0.02
    before = vb.bias.copy()
    vb.update(8.01, np.array([np.nan, 0.0, 0.0]), np.zeros(3))
    vb.update(8.02, np.array([16.0, 8.02, 0.0]), np.array([0.0, np.inf, 0.0]))
    assert np.array_equal(vb.bias, before)


def test_a_landing_on_a_biased_velocity_estimate_stays_where_it_began(nmpc):
    """PX4's horizontal velocity estimate ran 0.4 m/s west while its position stood still. The crawl keeps the
    plan's sideways speed within 0.25 m/s: on the raw estimate it had to fly east at >= 0.15 m/s truly, and
    landings on PX4 SIH ended 0.6-2.1 m from their goals."""
    h, s = fly(nmpc, realism=False)
    h.world.endpoints[0].est_vel_bias_ned_mps = np.array([0.0, -0.4, 0.0])
    h.run_for(8.0)  # hovering on the biased estimate: the position loop holds it
    start = h.world.truth.pos_ned_m[0, :2].copy()
    life = FlightLifecycle(s, exit_when_landed=False)
    for d in life.request_stop(h.now_s, "test"):
        h.world.receive(0, d, h.now_s)
    assert run_lifecycle(h, life, 40.0) and s.phase is Phase.LANDED
    drift = np.linalg.norm(h.world.truth.pos_ned_m[0, :2] - start)
    assert drift < 0.3, drift


def test_in_flight_a_phantom_sink_does_not_lift_the_vehicle(nmpc):
    """PX4's vertical speed estimate can read a sink the position does not show (0.2-0.4 m/s on SIH). The sink
    limiter, judging the sink on that speed, raised the thrust and the vehicle climbed away from its own
    estimated altitude; on the simulator's px4-sih profile ten-drone missions then stopped completing. The
    controller flies on the velocity held to the position, from take-off on."""
    h, s = fly(nmpc, realism=False)
    h.world.endpoints[0].est_vel_bias_ned_mps = np.array([0.0, 0.0, 0.4])  # "sinking at 0.4 m/s"
    h.run_for(3.0)
    alts = []
    for _ in range(int(5.0 / h.tick_s)):
        h.step()
        alts.append((s.ground_z_ned_m or 0.0) - s.link.state.pos_ned_m[2])
    assert s.phase is Phase.FLYING and max(abs(a - 2.0) for a in alts) < 0.15, (min(alts), max(alts))
