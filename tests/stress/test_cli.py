"""``swarmd stress`` end to end on the smoke scenario: results per run, resume, summary table and CI."""

import json

from stress.cli import main


def test_smoke_writes_runs_and_summary_and_resumes(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["smoke", "--jobs", "1", "--out", str(out), "--set", "seeds=2"]) == 0
    runs = sorted(p.name for p in (out / "runs").glob("*.json"))
    assert runs == ["circle-D0-s2000.json", "circle-D0-s2001.json"]
    s = json.loads((out / "summary.json").read_text())
    (cell,) = s["cells"]
    assert cell["runs"] == 2 and cell["violation_steps"] == 0 and cell["completion_rate"] == 1.0
    lo, hi = cell["coverage_time_s"]["ci95"]
    assert lo <= cell["coverage_time_s"]["mean"] <= hi
    md = (out / "summary.md").read_text()
    assert "| circle | 0 | 2 | 100 % |" in md and "compute = 'live-2core'" in md
    capsys.readouterr()
    # a second call with the same folder runs nothing again
    assert main(["smoke", "--jobs", "1", "--out", str(out), "--set", "seeds=2"]) == 0
    assert "(2 already done)" in capsys.readouterr().out


def test_bad_scenario_is_exit_2_with_one_line(capsys, tmp_path):
    assert main(["smoke", "--set", "agents=-1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarmd stress: scenario") and err.count("\n") == 1
