"""The trained bundles shipped as package data: they load (checksums checked), say how they
were trained, and plan far better than the nearest-goal baseline on evaluation scenarios."""

import pytest

from agent.gatp import GatpRuntime, shipped_bundle
from bench.coverage import ARCHS, evaluate, gatp_policy
from sim.planning import PlanningParams, greedy_subgoals


@pytest.mark.parametrize("architecture", ARCHS)
def test_shipped_bundle_loads_and_records_its_training(architecture):
    path = shipped_bundle(architecture)
    assert path is not None, f"agent/models/{architecture} is not shipped"
    rt = GatpRuntime.load(path)
    assert rt.info.architecture == architecture
    training = rt.info.manifest["training"]
    assert training["config"]["architecture"] == architecture
    assert len(training["history"]) == training["config"]["epochs"] == training["epochs"]
    assert not training.get("partial", False)
    assert (path / "CARD.md").is_file()


def test_shipped_gatp_f1_beats_the_greedy_baseline():
    params = PlanningParams()
    rt = GatpRuntime.load(shipped_bundle("gatp-f1"))
    s_p = params.spatial_horizon_m  # as the benchmark plans
    gatp = evaluate(gatp_policy(rt, s_p), 10, 10, params)[:, -1].mean()
    greedy = evaluate(lambda pos, g: greedy_subgoals(pos, g, s_p), 10, 10, params)[:, -1].mean()
    # docs/planner.md: 95.1 % against 60.3 % over 200 scenarios; 10 scenarios leave a wide margin
    assert gatp >= 0.85 and gatp >= greedy + 0.2, (gatp, greedy)


@pytest.mark.parametrize("architecture", ARCHS)
def test_shipped_bundle_records_its_validation_and_test_results(architecture):
    """The manifest's metrics hold what `swarmd bench coverage --record-manifest` measured on both seed sets, with
    their seeds and command (docs/planner.md): validation chose things, test is reported once."""
    from sim.planning import evaluation_seed, validation_seed

    m = GatpRuntime.load(shipped_bundle(architecture)).info.manifest["metrics"]
    for key, seeds in (("validation", validation_seed), ("test", evaluation_seed)):
        rec = m[key]
        assert rec["scenarios"] == 200 and rec["seeds"].startswith(f"sim.planning.{seeds.__name__}(")
        assert rec["first_seed"]["10"] == seeds(10, 0) and "--record-manifest" in rec["command"]
        assert len(rec["coverage_pct"]["10"]) == len(rec["t_final_s"]) == 4
        assert "0.5" in rec["terminal_rule_coverage_pct"]
    assert {validation_seed(10, k) for k in range(200)}.isdisjoint(evaluation_seed(10, k) for k in range(200))


def test_shipped_gatp_f1_still_plans_as_its_manifest_recorded():
    """The guard: the shipped model, alone and with the terminal rule it flies with, on the first ten validation
    scenarios at N = 10 (never the test seeds), within the recorded tolerance of what the manifest recorded.
    A model, runtime or rule change that moves the planner shows here first."""
    from agent.terminal import DEFAULT_RADIUS_M
    from bench.coverage import GUARD_N, GUARD_SCENARIOS, guard_coverage_pct, with_terminal_rule
    from sim.planning import validation_seed

    rt = GatpRuntime.load(shipped_bundle("gatp-f1"))
    guard = rt.info.manifest["metrics"]["guard"]
    assert (guard["n"], guard["scenarios"]) == (GUARD_N, GUARD_SCENARIOS)
    params = PlanningParams()
    policy = gatp_policy(rt, params.spatial_horizon_m)
    alone = guard_coverage_pct(evaluate(policy, GUARD_N, GUARD_SCENARIOS, params, seeds=validation_seed))
    ruled = guard_coverage_pct(evaluate(with_terminal_rule(policy, DEFAULT_RADIUS_M), GUARD_N, GUARD_SCENARIOS,
                                        params, seeds=validation_seed))
    tol = guard["tolerance_points"]
    assert abs(alone - guard["coverage_pct"]) <= tol, (alone, guard)
    assert abs(ruled - guard["terminal_rule_coverage_pct"][f"{DEFAULT_RADIUS_M:g}"]) <= tol, (ruled, guard)
