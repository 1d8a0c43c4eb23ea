"""The round core against the centralized swarm graph, with losses and dead neighbours."""

import numpy as np
import pytest

from agent.gatp import GatpRuntime
from agent.observation import ObservationSpec, build_observation, neighbour_graph
from agent.rounds import RoundConfig, RoundEngine, round_id
from tests.bundles import random_bundle
from transport.wire import Embedding


@pytest.fixture(scope="module")
def runtime(tmp_path_factory):
    return GatpRuntime.load(random_bundle(tmp_path_factory.mktemp("b"), seed=3)[1])


def run_swarm(rt, robots, goals, cfg, deliver=lambda msg, to: True, dead=(), max_t=2.0, dt=0.01):
    n = len(robots)
    idx, mask = neighbour_graph(robots, rt.info.neighbours)
    engines = {i: RoundEngine(i, rt, cfg) for i in range(n) if i not in dead}
    outbox = []
    for i, e in engines.items():
        obs = build_observation(ObservationSpec(), robots[i], goals, np.delete(robots, i, axis=0))
        nb = [int(j) if m else -1 for j, m in zip(idx[i], mask[i])]
        outbox += e.start_round(7, obs, nb, 0.0, 0.0)
    results = {}
    t = 0.0
    while t < max_t and len(results) < len(engines):
        for msg in outbox:
            for j, e in engines.items():
                if j != msg.vehicle_id and deliver(msg, j):
                    e.on_embedding(msg)
        outbox = []
        t += dt
        for i, e in engines.items():
            out, done = e.poll(t, t)
            outbox += out
            for d in done:
                results[i] = d
    return results


@pytest.mark.parametrize("n", [4, 10])
def test_rounds_equal_centralized_graph(runtime, n):
    rng = np.random.default_rng(n)
    robots, goals = rng.uniform(0, 20, (n, 2)), rng.uniform(0, 20, (n, 2))
    res = run_swarm(runtime, robots, goals, RoundConfig(layer_deadline_s=2.0))
    central = runtime.swarm(robots, goals)
    local = np.stack([res[i].s_tilde for i in range(n)])
    assert np.max(np.abs(local - central)) <= 1e-5
    assert all(s.received == s.expected == 2 and not s.timed_out for r in res.values() for s in r.layers)


def test_dead_neighbour_times_out_and_everyone_finishes(runtime):
    rng = np.random.default_rng(1)
    robots, goals = rng.uniform(0, 20, (6, 2)), rng.uniform(0, 20, (6, 2))
    cfg = RoundConfig(layer_deadline_s=0.1)
    res = run_swarm(runtime, robots, goals, cfg, dead={2})
    assert set(res) == {0, 1, 3, 4, 5}
    for r in res.values():
        assert r.finished_s - r.started_s <= 2 * cfg.layer_deadline_s + 0.02
        assert all(np.isfinite(r.s_tilde))
    idx, _ = neighbour_graph(robots, 2)
    waited = [i for i in res if 2 in idx[i]]
    assert waited and all(res[i].layers[0].timed_out and res[i].layers[0].received == 1 for i in waited)


def test_loss_fraction_of_full_layers(runtime):
    rng = np.random.default_rng(5)
    robots, goals = rng.uniform(0, 20, (10, 2)), rng.uniform(0, 20, (10, 2))
    drop = np.random.default_rng(0)
    full = total = 0
    for _ in range(40):
        res = run_swarm(runtime, robots, goals, RoundConfig(layer_deadline_s=0.05),
                        deliver=lambda msg, to: drop.random() >= 0.3)
        for r in res.values():
            for s in r.layers:
                total += 1
                full += s.received == s.expected
    assert abs(full / total - 0.7 ** 2) < 0.05


def test_old_rounds_discarded_and_round_id():
    assert round_id(10.74, 0.5) == 21 and round_id(-0.1, 0.5) == -1


def test_next_deadline_tracks_the_layer_being_collected(runtime):
    """What an event-driven adapter sleeps until: the current layer's start plus the deadline."""
    cfg = RoundConfig(layer_deadline_s=0.1)
    e = RoundEngine(0, runtime, cfg)
    assert e.next_deadline_s() is None
    obs = build_observation(ObservationSpec(), np.zeros(2), np.ones((3, 2)), np.ones((2, 2)))
    e.start_round(3, obs, [1, 2], 5.0, 5.0)
    assert e.next_deadline_s() == pytest.approx(5.1)
    e.poll(5.05, 5.05)  # nothing arrived yet: still layer 0
    assert e.next_deadline_s() == pytest.approx(5.1)
    e.poll(5.11, 5.11)  # layer 0 timed out; layer 1 started now
    assert e.next_deadline_s() == pytest.approx(5.21)
    e.poll(5.22, 5.22)  # the last layer timed out: the round is done
    assert e.next_deadline_s() is None and e.active_rounds == []


def test_a_missed_neighbour_is_explained_by_what_came_of_its_message(runtime):
    """Every (round, layer, neighbour) aggregated without gets a cause. Round 10 (two layers, deadline 0.1 s):
    neighbour 2's layer 0 comes after we gave up, published after our deadline (sender late); neighbour 1's layer 1
    never comes, its layer 0 did (lost). Round 12: neighbour 5's layer 0 comes late, published before our deadline
    (arrived late), its layer 1 never (lost); neighbour 4 never sends anything (not started, both layers)."""
    cfg = RoundConfig(period_s=0.5, layer_deadline_s=0.1)
    e = RoundEngine(0, runtime, cfg)
    assert e.layers == 2
    obs = build_observation(ObservationSpec(), np.zeros(2), np.ones((3, 2)), np.ones((2, 2)))
    h = np.zeros(runtime.info.features, dtype=np.float32)
    e.start_round(10, obs, [1, 2], 5.0, 5.0)
    e.on_embedding(Embedding(1, 10, 0, 1, 5.01, h))
    e.poll(5.11, 5.11)  # layer 0 aggregated without 2
    e.on_embedding(Embedding(2, 10, 0, 1, 5.15, h))  # published after 5.11
    assert e.miss_causes["sender_late"] == 1
    e.on_embedding(Embedding(2, 10, 1, 2, 5.16, h))
    _, done = e.poll(5.22, 5.22)  # layer 1: 2's came in time (5.16); 1's never
    assert len(done) == 1 and done[0].layers[0].missing == (2,) and done[0].layers[1].missing == (1,)
    e.start_round(12, obs, [4, 5], 6.0, 6.0)
    e.poll(6.11, 6.11)
    e.poll(6.22, 6.22)
    assert e.open_misses() == 5 and e.miss_causes["lost"] == 0  # may still come
    e.on_embedding(Embedding(5, 12, 0, 1, 6.05, h))  # a late one published in time: arrived late, and 5 is heard
    assert e.miss_causes["arrived_late"] == 1
    e.poll(7.6, 7.6)  # rounds 10 and 12 are past waiting for
    assert e.open_misses() == 0
    assert e.miss_causes == {"sender_late": 1, "arrived_late": 1, "not_started": 2, "lost": 2}
