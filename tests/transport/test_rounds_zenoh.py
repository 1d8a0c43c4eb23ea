"""Rounds run by separate processes over real Zenoh on 127.0.0.1 equal the centralized graph."""

import os

import numpy as np
import pytest

from agent.gatp import GatpRuntime
from bench import round_node
from tests.bundles import random_bundle


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return random_bundle(tmp_path_factory.mktemp("bundle"), seed=11)[1]


def run_nodes(tmp_path, bundle, robots, goals, port, extra=None, rounds=2, timeout=120, crashed=()):
    return round_node.run_nodes(tmp_path, bundle, robots, goals, port, rounds=rounds, extra=extra, crashed=crashed,
                                timeout_s=timeout)[0]


@pytest.mark.parametrize(("n", "bridge"), [(4, "poll"), (10, "poll"), (4, "callback")])
def test_processes_over_zenoh_equal_centralized(tmp_path, bundle, n, bridge):
    rng = np.random.default_rng(100 + n)
    robots, goals = rng.uniform(0, 20, (n, 2)), rng.uniform(0, 20, (n, 2))
    port = 31000 + (os.getpid() % 300) * 10 + n + (bridge == "callback")
    out = run_nodes(tmp_path, bundle, robots, goals, port, extra=lambda i, _: ["--bridge", bridge])
    central = GatpRuntime.load(bundle).swarm(robots, goals)
    for node in out:
        assert len(node["results"]) == 2
        for r in node["results"]:
            assert np.max(np.abs(np.array(r["s_tilde"]) - central[node["id"]])) <= 1e-5
            assert all(s["received"] == s["expected"] == 2 and not s["timed_out"] for s in r["layers"])
        assert node["rejected"] == {}
        assert node["bridge"] == bridge and len(node["msg_latency_ms"]) >= 2 * 2 * 2  # rounds x layers x M


def test_layer_delay_is_measured_and_within_deadline(tmp_path, bundle):
    rng = np.random.default_rng(7)
    robots, goals = rng.uniform(0, 20, (4, 2)), rng.uniform(0, 20, (4, 2))
    port = 31000 + (os.getpid() % 300) * 10 + 7
    out = run_nodes(tmp_path, bundle, robots, goals, port, rounds=3,
                    extra=lambda i, _: ["--delay", "0.1", "--deadline", "0.15", "--seed", str(i)])
    delays = []
    for node in out:
        for r in node["results"]:
            for s in r["layers"]:
                assert s["received"] == s["expected"] and not s["timed_out"]
                delays.append(s["comm_delay_s"])
    # the injected delay is applied and every layer still closes before its deadline; how close to 0.1 s the
    # median lands is the host's load, a benchmark's business. A layer's delay runs from this node's own publish,
    # and a neighbour that published its embedding a few ms earlier (its layer started sooner) is heard less
    # than 0.1 s after ours: CI saw 97.99 ms once. Without the injected delay these are ~1 ms
    assert min(delays) >= 0.100 - 0.015
    assert max(delays) <= 0.15


def test_neighbour_killed_mid_round(tmp_path, bundle):
    """Node 3 crashes 50 ms into the first round: the others finish within the deadline, liveliness
    reports the loss within the lease, nothing raises."""
    rng = np.random.default_rng(9)
    robots, goals = rng.uniform(0, 20, (5, 2)), rng.uniform(0, 20, (5, 2))
    port = 31000 + (os.getpid() % 300) * 10 + 8
    deadline = 0.3

    def extra(i, start_at):
        first = (np.floor(start_at / 0.5) + 1) * 0.5
        args = ["--deadline", str(deadline), "--linger", "2.0", "--delay", "0.1"]  # node 3 dies between layers
        return args + (["--die-at", str(first + 0.05)] if i == 3 else [])

    out = run_nodes(tmp_path, bundle, robots, goals, port, extra=extra, rounds=2, crashed={3})
    for node in out:
        assert len(node["results"]) == 2
        first = node["results"][0]
        assert all(np.isfinite(first["s_tilde"]))
        gone = [t for t, vid, kind in node["liveliness"] if vid == 3 and kind == "delete"]
        assert gone, f"node {node['id']} never saw node 3 leave"
    waited = [n for n in out if any(s["timed_out"] for s in n["results"][0]["layers"])]
    assert waited  # somebody had node 3 as a neighbour and timed out on it
    for n in waited:
        assert all(s["comm_delay_s"] <= deadline + 0.05 for s in n["results"][0]["layers"])
