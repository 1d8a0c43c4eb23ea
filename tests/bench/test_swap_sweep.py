"""The virtual-time swap sweep behind the docs' closed-loop tables."""

import pytest

from bench import swap_sweep


def test_a_head_on_pair_reports_what_the_tables_need():
    # 10 s: the take-off now ends on height alone (flight/vehicle.py), so the swap can start from a hover that is
    # still settling sideways; the pair is then 0.42 m from its goals at 8 s and 0.03 m at 10 s
    r = swap_sweep.fly("riccati", 2, seed=1, rate_hz=25.0, nodes=10, duration_s=10.0)
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5
    assert r["goal_error_max_m"] <= 0.3 and r["not_flying"] == 0
    assert r["failed_qps"] == sum(r["failed_by_status"].values())
    assert 0.0 <= r["motor_saturation_max"] <= 0.01
    assert 0.5 <= r["speed_max_mps"] <= 5.0  # it flew, and was measured (the pair at 25 Hz: 3.44 m/s, over v_max)


def test_late_neighbours_and_staggered_departures_are_flown_and_reported():
    r = swap_sweep.fly("riccati", 2, seed=1, rate_hz=25.0, nodes=10, duration_s=8.0, neighbour_age_s=0.04,
                       goto_jitter_s=0.5)
    assert (r["neighbour_age_s"], r["goto_jitter_s"]) == (0.04, 0.5)
    assert r["violation_steps"] == 0 and r["goal_error_max_m"] <= 0.3


@pytest.mark.parametrize("argv", [["--seeds", "1,x"], ["--vehicles", "1"], ["--qp", "fast"],
                                  ["--neighbour-age", "-1"], ["--goto-jitter", "9"]])
def test_bad_arguments_exit_with_a_message(argv, capsys):
    with pytest.raises(SystemExit) as e:
        swap_sweep.main(argv)
    assert e.value.code == 2 and "error" in capsys.readouterr().err


def test_the_ten_drone_crossing_that_lost_separation_keeps_it():
    """Seed 2 of the 25 Hz sweep with the real-time test's feed age and staggered departures came to 0.41 m:
    the sink limiter raised the thrust of a plan that cut it while tilting, at the plan's tilt, and the vehicle
    accelerated sideways into a neighbour at 7 m/s^2 (docs/flight.md#dense-crossings). The goal check says the
    crossing was flown, not avoided; 15 s after take-off was marginal for it on most seeds (the last vehicle 0.26-0.30
    m out on seeds 1 and 4), and on this seed the observer's motor-lag model put it at 0.57 m then, 0.19 m at 20 s."""
    r = swap_sweep.fly("riccati", 10, seed=2, rate_hz=25.0, nodes=10, duration_s=20.0, neighbour_age_s=0.04,
                       goto_jitter_s=0.5)
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5, r
    assert r["not_flying"] == 0 and r["goal_error_max_m"] <= 0.3, r
