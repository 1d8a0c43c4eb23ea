"""The planner's local terminal rule (agent/terminal.py)."""

import numpy as np

from agent.terminal import swarm_terminal, take_near_goal

GOALS = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])


def test_a_robot_takes_the_goal_near_it_that_no_neighbour_is_nearer_to():
    sub = np.array([2.0, 2.0])  # the planner left it short of goal 0
    got = take_near_goal(np.array([0.6, 0.0]), sub, {2: np.array([5.2, 0.0])}, GOALS, 1.0)
    assert np.array_equal(got, GOALS[0]) and got is not GOALS[0]


def test_a_nearer_neighbour_keeps_its_goal_and_the_next_near_goal_is_taken_instead():
    own = np.array([2.5, 0.0])  # 2.5 m from goals 0 and 1
    nb = {7: np.array([0.3, 0.0])}  # on goal 0
    assert np.array_equal(take_near_goal(own, np.zeros(2), nb, GOALS, 3.0), GOALS[1])
    nb[8] = np.array([4.8, 0.1])  # and one on goal 1: nothing to take, the planner's subgoal stands
    sub = np.array([9.0, 1.0])
    assert take_near_goal(own, sub, nb, GOALS, 3.0) is sub


def test_off_or_out_of_reach_the_planners_subgoal_stands():
    sub = np.array([1.0, 1.0])
    assert take_near_goal(np.array([0.5, 0.0]), sub, {}, GOALS, 0.0) is sub  # radius 0: the paper's planner
    assert take_near_goal(np.array([2.5, 0.0]), sub, {}, GOALS, 1.0) is sub
    assert take_near_goal(np.array([0.5, 0.0]), sub, {}, np.zeros((0, 2)), 1.0) is sub
    assert np.array_equal(take_near_goal(np.array([0.5, 0.0, -2.0]), sub, {}, GOALS, 1.0), GOALS[0])  # NED own


def test_two_robots_never_both_take_one_goal_and_each_keeps_its_own():
    pos = np.array([[0.4, 0.0], [0.9, 0.0], [5.5, 0.0]])
    subs = np.array([[3.0, 0.0], [3.0, 0.0], [7.0, 0.0]])
    out = swarm_terminal(pos, subs, GOALS, 1.0)
    assert np.array_equal(out[0], GOALS[0])  # the nearer of the two takes goal 0
    assert np.array_equal(out[1], subs[1])  # the other keeps its subgoal (no other goal within 1 m)
    assert np.array_equal(out[2], GOALS[1])
    assert np.array_equal(swarm_terminal(pos, subs, GOALS, 0.0), subs)


def test_an_idle_robot_on_no_goal_takes_the_uncovered_goal_its_matching_gives_it():
    """The planner leaves it standing (subgoal on itself) 4 m from any goal, with goal 2 beyond what it observes:
    it goes there; a robot standing on a goal stays; a robot the planner moves is left to the planner."""
    own = np.array([4.0, 3.0])
    peers = {2: np.array([0.05, 0.0]), 3: np.array([5.0, 0.1])}  # on goals 0 and 1
    assert np.array_equal(take_near_goal(own, own.copy(), peers, GOALS, 0.5), GOALS[2])
    moving = own + [1.0, 0.0]
    assert take_near_goal(own, moving, peers, GOALS, 0.5) is moving
    on_goal = np.array([5.1, 0.0])
    assert np.array_equal(take_near_goal(on_goal, on_goal, {2: np.array([0.0, 0.0])}, GOALS, 0.5), GOALS[1])
    assert take_near_goal(own, own, peers, GOALS, 0.0) is own  # off: the paper's planner


def test_two_idle_robots_agree_on_who_takes_which_uncovered_goal():
    pos = np.array([[9.0, 3.0], [4.0, 3.0], [0.0, 0.1]])  # two idle, one on goal 0
    out = swarm_terminal(pos, pos.copy(), GOALS, 0.5)
    assert np.array_equal(out[0], GOALS[2]) and np.array_equal(out[1], GOALS[1])  # nearest pairs first
    assert np.array_equal(out[2], GOALS[0])
