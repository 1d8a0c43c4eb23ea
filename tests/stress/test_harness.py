"""The lockstep harness (stress/harness.py): real daemon cores in simulated time, deterministic under load."""

import subprocess
import sys

import pytest

from stress.harness import LockstepSwarm, run_one
from stress.scenario import load_scenario
from stress.stats import bootstrap_ci, paired_relative_increase, summarize


@pytest.fixture(scope="module")
def smoke():
    return load_scenario("smoke")


@pytest.fixture(scope="module")
def first_run(smoke):
    return run_one(smoke, "circle", 0.0, smoke.seed_list[0])


def test_smoke_covers_the_circle_safely_and_lands_everyone(first_run):
    r = first_run
    assert r["all_covered"] and 0 < r["coverage_time_s"] < 30, r
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5
    assert r["phases_at_end"] == ["landed"] * 3 and r["faults"] == 0
    assert r["planner_rounds_median"] > 5  # the GATP rounds ran over the simulated network
    assert r["compute"] == "live-2core"  # the shipped profile measured on live daemons


def test_the_same_seed_is_bit_identical_even_under_a_cpu_hog(smoke, first_run):
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        again = run_one(smoke, "circle", 0.0, smoke.seed_list[0])
    finally:
        hog.kill()
        hog.wait()
    assert again["trajectory_sha256"] == first_run["trajectory_sha256"]
    keep = {k: v for k, v in first_run.items() if k not in ("wall_s", "speed_x_real_time")}
    assert {k: v for k, v in again.items() if k not in ("wall_s", "speed_x_real_time")} == keep


def test_embedding_delay_reaches_the_rounds_and_changes_the_flight(smoke, first_run):
    h = LockstepSwarm(smoke, "circle", 0.6, smoke.seed_list[0])
    assert h.agents[0].backend.rules["emb"].delay_s == pytest.approx(0.3)  # D/2 per exchange
    assert h.agents[0].planner.cfg.layer_deadline_s == pytest.approx(0.4)  # D/2 + 0.1 s
    r = h.run()
    assert r["violation_steps"] == 0
    assert r["trajectory_sha256"] != first_run["trajectory_sha256"]


def test_bootstrap_and_paired_increase():
    lo, hi = bootstrap_ci([10.0, 12.0, 11.0, 13.0])
    assert 10.0 <= lo < 11.5 < hi <= 13.0
    assert summarize([5.0])["ci95"] == [5.0, 5.0]
    inc = paired_relative_increase({1: 10.0, 2: 20.0, 3: 30.0}, {1: 11.0, 2: 22.0, 3: 33.0, 4: 99.0})
    assert inc["n"] == 3 and inc["pct"] == pytest.approx(10.0) and inc["ci95"] == pytest.approx([10.0, 10.0])
