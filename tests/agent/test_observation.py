import numpy as np
import pytest

from agent.observation import (
    ObservationError,
    ObservationSpec,
    build_observation,
    build_observations,
    neighbour_graph,
    subgoal_from_output,
)

SPEC = ObservationSpec()


def test_layout_nearest_first_and_padding():
    own = [10.0, 10.0]
    goals = [[12.0, 10.0], [10.0, 11.0]]  # 2 of 5 goals known
    others = [[10.0, 14.0]]
    o = build_observation(SPEC, own, goals, others)
    assert o.shape == (SPEC.dim,) == (26,)
    assert np.allclose(o[:2], [0.5, 0.5])
    assert np.allclose(o[2:6], [0.0, 1 / 40, 2 / 40, 0.0])  # nearest goal first
    assert np.allclose(o[6:12], 0.0)
    assert np.allclose(o[12:17], [1, 1, 0, 0, 0])
    assert np.allclose(o[17:19], [0.0, 4 / 40]) and np.allclose(o[19:23], 0.0)
    assert np.allclose(o[23:26], [1, 0, 0])


def test_bad_inputs():
    with pytest.raises(ObservationError, match="non-finite"):
        build_observation(SPEC, [np.nan, 0.0], [[1.0, 1.0]], [])
    with pytest.raises(ObservationError, match="north, east"):
        build_observation(SPEC, [1.0, 2.0, 3.0], [[1.0, 1.0]], [])


def test_neighbour_graph_ties_by_id_and_small_teams():
    p = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [5.0, 0.0]])
    idx, mask = neighbour_graph(p, 2)
    assert idx[0].tolist() == [1, 2] and mask.all()  # equal distances: lower id first
    idx, mask = neighbour_graph(p[:2], 2)
    assert mask.tolist() == [[1, 0], [1, 0]] and idx[:, 0].tolist() == [1, 0]
    idx, mask = neighbour_graph(p[:1], 2)
    assert mask.sum() == 0


def test_batch_equals_single():
    rng = np.random.default_rng(1)
    r, g = rng.uniform(0, 20, (6, 2)), rng.uniform(0, 20, (6, 2))
    batch = build_observations(SPEC, r, g)
    assert np.allclose(batch[3], build_observation(SPEC, r[3], g, np.delete(r, 3, axis=0)))


def test_subgoal_scaling_for_any_horizon():
    assert np.allclose(subgoal_from_output([1.0, 1.0], [0.5, 0.0], 4.0), [3.0, 1.0])
    assert np.allclose(subgoal_from_output([0.0, 0.0], [1.0, 1.0], 2.0), [2 / np.sqrt(2)] * 2)
