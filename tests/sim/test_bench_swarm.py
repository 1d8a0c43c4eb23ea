"""``swarmd bench swarm --point-mass-only``: the planner's coverage time on the launch layouts, no flight stack."""

import json

from sim.bench_swarm import main


def test_point_mass_only_writes_both_worlds_per_seed(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["--point-mass-only", "--runs", "2", "--tasks", "circle", "--planner", "hungarian",
                 "--out", str(out)]) == 0
    res = json.loads((out / "swarm_point_mass.json").read_text())
    assert [(r["task"], r["seed"]) for r in res["runs"]] == [("circle", 0), ("circle", 1)]
    for r in res["runs"]:
        # the assignment covers every goal; the reference decelerates into every subgoal, so it is slower
        assert 0 < r["planner_point_mass_s"] < r["planner_min_jerk_s"] < 20
    table = (out / "swarm_point_mass.md").read_text()
    assert "| circle | point mass | 2 | 2 |" in table and "min-jerk reference, ideal tracking" in table
