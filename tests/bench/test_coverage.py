import json

import torch

from bench.coverage import main
from learn.export import export_bundle
from learn.models import ModelSpec, Planner


def test_quick_coverage_benchmark_writes_json_table_and_plots(tmp_path, capsys):
    torch.manual_seed(0)
    bundle = export_bundle(Planner(ModelSpec()), tmp_path / "b", world_m=20.0, n_goals=5, n_robots=3,
                           spatial_horizon_m=4.0)
    out = tmp_path / "out"
    assert main(["--quick", "--scenarios", "3", "--bundle", f"untrained={bundle}", "--out", str(out)]) == 0
    res = json.loads((out / "coverage.json").read_text())
    rows = res["results"]
    assert set(rows) == {"untrained", "expert (Hungarian)", "greedy (nearest goal)"}
    cov = {name: r["coverage_pct"]["10"][-1] for name, r in rows.items()}
    assert cov["expert (Hungarian)"] >= cov["greedy (nearest goal)"]
    assert (out / "coverage_vs_tf.png").stat().st_size > 1000 and (out / "coverage_vs_n.png").exists()
    assert "| untrained |" in (out / "coverage.md").read_text()
    assert "scenario 3/3" in capsys.readouterr().out  # progress is shown
