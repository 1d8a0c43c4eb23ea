"""Computation in simulated time (stress/compute.py): profiles, draws, fitting, and overruns in the harness."""

import json

import numpy as np
import pytest

from stress.compute import ComputeProfile, fit_from_launch
from stress.harness import LockstepSwarm
from stress.scenario import load_scenario


def test_draws_follow_the_stored_quantiles():
    p = ComputeProfile("t", "test", (1.0, 50.0, 99.0), (0.5, 1.0, 20.0))
    rng = np.random.default_rng(0)
    x = np.array([p.draw_s(rng) for _ in range(20000)]) * 1e3
    # the stored quantiles are the CDF: P(x <= q_p) = p
    assert np.mean(x <= 1.0) == pytest.approx(0.50, abs=0.01)
    assert np.mean(x <= 0.5 + 1e-12) == pytest.approx(0.01, abs=0.003)
    assert np.mean(x < 20.0) == pytest.approx(0.99, abs=0.003)
    assert x.min() >= 0.5 and x.max() <= 20.0


@pytest.mark.parametrize("pct, ms", [((50.0,), (1.0,)), ((50.0, 10.0), (1.0, 2.0)), ((10.0, 50.0), (2.0, 1.0)),
                                     ((10.0, 50.0), (1.0, float("nan")))])
def test_bad_profiles_are_refused(pct, ms):
    with pytest.raises(ValueError, match="compute profile"):
        ComputeProfile("t", "test", pct, ms)


def test_fit_averages_the_agents_quantiles(tmp_path):
    for k, scale in enumerate((1.0, 3.0)):
        q = {"1": 0.4 * scale, "50": 1.0 * scale, "99": 10.0 * scale}
        (tmp_path / f"agent{k + 1}.json").write_text(json.dumps({"ticks": {"solved_tick_ms_quantiles": q}}))
    (tmp_path / "agent9.json").write_text("{}")  # an agent that reported nothing is skipped
    p = fit_from_launch(tmp_path, "fit")
    assert p.pct == (1.0, 50.0, 99.0) and p.tick_ms == pytest.approx((0.8, 2.0, 20.0))
    with pytest.raises(ValueError, match="no agent report"):
        fit_from_launch(tmp_path / "empty", "fit")


def test_unknown_profile_in_a_scenario_is_one_line():
    from agent.configtree import ConfigError

    with pytest.raises(ConfigError, match="no compute profile 'fast'"):
        load_scenario("smoke", ["compute=fast"])


def test_slow_ticks_overrun_and_the_ladder_keeps_everyone_safe():
    """Half the solved ticks take longer than the 50 ms slot: overruns and late slots are counted, the
    failure ladder flies them, and nobody comes closer than d_safe."""
    sc = load_scenario("smoke", ["compute=zero", "time_limit_s=20"])
    slow = ComputeProfile("slow", "test", (1.0, 50.0, 99.0), (5.0, 50.0, 80.0))
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0], profile=slow)
    r = h.run()
    assert r["overruns"] > 20 and r["late_slots"] > 20 and r["compute"] == "slow"
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5
