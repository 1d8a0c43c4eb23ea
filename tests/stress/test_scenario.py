"""Stress scenarios as data (stress/scenario.py): shipped files load, overrides apply, mistakes are one line."""

import pytest

from agent.configtree import ConfigError
from stress.scenario import SCENARIO_DIR, SEED_SETS, load_scenario, parse_override


@pytest.mark.parametrize("path", sorted(SCENARIO_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_loads(path):
    sc = load_scenario(path.stem)
    assert sc.name == path.stem and sc.cells() and sc.seed_list


def test_overrides_by_dotted_key_with_toml_values():
    sc = load_scenario("smoke", ["agents=5", "control.rate_hz=100", "delays_total_s=[0, 0.2]", "planner=hungarian"])
    assert (sc.agents, sc.control.rate_hz, sc.delays_total_s, sc.planner) == (5, 100.0, (0.0, 0.2), "hungarian")
    assert sc.cells() == [("circle", 0.0), ("circle", 0.2)]


def test_seed_sets_are_disjoint_and_test_is_the_default():
    sc = load_scenario("smoke", ["seeds=3"])
    assert sc.seed_list == [SEED_SETS["test"] + k for k in range(3)]
    v = load_scenario("smoke", ["seeds=3", "seed_set=validation"]).seed_list
    assert not set(v) & set(sc.seed_list)


@pytest.mark.parametrize("overrides, message", [
    (["bogus=1"], "scenario.bogus: unknown key"),
    (["network.loss=1.5"], "scenario.network"),
    (["network.streams=[\"video\"]"], "unknown stream 'video'"),
    (["tasks=[\"square\"]"], "tasks must be"),
    (["agents=0"], "agents must be"),
    (["control.rate_hz=5"], "rate_hz must be in [20, 250]"),
    (["estimator=px4-sih", "realism=false"], "needs realism"),
    (["compute=measured"], "no compute profile 'measured'"),
    (["noequals"], "expected KEY=VALUE"),
])
def test_mistakes_are_one_line_naming_the_key(overrides, message):
    with pytest.raises(ConfigError) as e:
        load_scenario("smoke", overrides)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_unknown_scenario_names_the_shipped_ones(tmp_path):
    with pytest.raises(ConfigError, match="shipped: .*smoke"):
        load_scenario("no-such-scenario")
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_scenario(str(tmp_path / "missing.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("agents = [\n")
    with pytest.raises(ConfigError):
        load_scenario(str(bad))


def test_parse_override_bare_words_are_strings():
    assert parse_override("planner=hungarian") == ("planner", "hungarian")
    assert parse_override("seeds = 4") == ("seeds", 4)
