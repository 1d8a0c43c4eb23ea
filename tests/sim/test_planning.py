import numpy as np
import pytest

from sim.planning import (
    PlanningParams,
    clamp_norm,
    covered_fraction,
    evaluation_seed,
    expert_subgoals,
    greedy_subgoals,
    move_toward,
    random_scenario,
    rollout_coverage,
)


def test_scenarios_are_seeded_spread_and_in_the_area():
    a = random_scenario(30, np.random.default_rng(3))
    b = random_scenario(30, np.random.default_rng(3))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    for pts in a:
        assert np.all((pts >= 0) & (pts <= 20))
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 99
        assert d.min() >= 0.5
    with pytest.raises(ValueError, match="cannot place"):
        random_scenario(2000, np.random.default_rng(0))


def test_expert_assigns_one_robot_per_goal_and_clamps_to_horizon():
    pos = np.array([[0.0, 0.0], [10.0, 0.0]])
    goals = np.array([[10.0, 1.0], [0.0, 1.0]])
    s = expert_subgoals(pos, goals, 4.0)
    assert np.allclose(s, [[0.0, 1.0], [10.0, 1.0]])
    far = expert_subgoals(np.zeros((1, 2)), np.array([[10.0, 0.0]]), 4.0)
    assert np.allclose(far, [[4.0, 0.0]])


def test_greedy_collides_on_the_nearest_goal():
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    goals = np.array([[0.5, 0.0], [10.0, 0.0]])
    assert np.allclose(greedy_subgoals(pos, goals, 4.0), [[0.5, 0.0], [0.5, 0.0]])


def test_point_mass_motion_and_coverage():
    p = move_toward(np.zeros((1, 2)), np.array([[1.0, 0.0]]), 0.2)
    assert np.allclose(p, [[0.2, 0.0]])
    assert np.allclose(move_toward(p, p, 0.2), p)  # at the subgoal: stays
    assert covered_fraction(np.array([[0.0, 0.0]]), np.array([[0.1, 0.0], [5.0, 5.0]]), 0.2) == 0.5
    assert np.allclose(clamp_norm(np.array([[3.0, 4.0]]), 1.0), [[0.6, 0.8]])


def test_rollout_follows_design_timing():
    # one robot 3 m from its goal at 2 m/s: covered at 1.5 s (within 0.2 m at 1.4 s)
    params = PlanningParams()
    cov = rollout_coverage(lambda p, g: expert_subgoals(p, g, 4.0), np.zeros((1, 2)), np.array([[3.0, 0.0]]),
                           [1.0, 1.4, 2.0], params)
    assert cov == [0.0, 1.0, 1.0]


def test_expert_beats_greedy_on_evaluation_seeds():
    exp, gr = [], []
    for k in range(10):
        s, g = random_scenario(10, np.random.default_rng(evaluation_seed(10, k)))
        exp.append(rollout_coverage(lambda p, q: expert_subgoals(p, q, 4.0), s, g, [40.0])[0])
        gr.append(rollout_coverage(lambda p, q: greedy_subgoals(p, q, 4.0), s, g, [40.0])[0])
    assert np.mean(exp) > 0.95 and np.mean(gr) < np.mean(exp)
    assert evaluation_seed(10, 0) >= 2 ** 31


def test_time_to_cover_all_is_the_first_instant_every_goal_is_covered():
    from sim.planning import time_to_cover_all

    start, goal = np.zeros((1, 2)), np.array([[3.1, 0.0]])
    toward = lambda pos, goals: expert_subgoals(pos, goals, 4.0)  # noqa: E731
    # 0.2 m per 0.1 s step: 0.3 m left after 14 steps, 0.1 m (< c) after 15
    assert time_to_cover_all(toward, start, goal) == pytest.approx(1.5)
    assert time_to_cover_all(lambda pos, goals: pos, start, goal, t_max_s=5.0) is None  # a planner that never moves
    two = np.array([[3.0, 0.0], [3.0, 1.0]])  # one robot cannot cover two goals 1 m apart at once
    assert time_to_cover_all(toward, start, two, t_max_s=5.0) is None


def test_min_jerk_cover_time_is_slower_than_the_point_mass_and_bounded_by_the_rest_to_rest_plan():
    from bench.swarm import _min_jerk_cover_time
    from sim.planning import PlanningParams, time_to_cover_all

    start, goal = np.zeros((1, 2)), np.array([[3.0, 0.0]])
    toward = lambda pos, goals: expert_subgoals(pos, goals, 4.0)  # noqa: E731
    t = _min_jerk_cover_time(toward, start, goal, PlanningParams(), 10.0)
    # rest to rest over 3 m at v_max 2: T = 1.875 * 3 / 2 = 2.81 s; covered (0.2 m short) a little before
    assert time_to_cover_all(toward, start, goal) < t <= 2.82
