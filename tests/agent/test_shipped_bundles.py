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
