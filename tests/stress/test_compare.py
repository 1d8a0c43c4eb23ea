"""`swarmd stress --compare`: two run folders, seed by seed (stress/compare.py)."""

import json

import pytest

from stress.cli import main
from stress.compare import compare, table


def _run(task, seed, t, covered=True, sep=0.8, delay=0.0):
    return {"task": task, "delay_total_s": delay, "seed": seed, "coverage_time_entered_s": t, "all_covered": covered,
            "min_separation_m": sep, "violation_steps": 0, "fallback_ticks_pct": 1.0}


def test_the_difference_is_paired_by_seed_and_the_completion_agreement_counted():
    a = [_run("circle", s, 10.0 + s) for s in range(10)]
    b = [_run("circle", s, 10.0 + s - 1.0, covered=s != 3) for s in range(10)]  # b is 1 s faster on every seed
    c = compare(a, b)["cells"][0]
    assert c["n"] == 10 and c["difference_s"]["mean"] == pytest.approx(1.0)
    # every pair differs by exactly 1 s: the seed-to-seed spread (9 s) does not widen a paired CI
    assert c["difference_s"]["ci95"] == pytest.approx([1.0, 1.0])
    assert c["completion_agreement"] == pytest.approx(0.9) and c["completion"] == [1.0, 0.9]
    assert "**no**" in table(compare(a, b), "harness", "live")  # the CI does not hold zero


def test_only_common_seeds_and_cells_are_compared():
    a = [_run("circle", s, 12.0) for s in range(5)] + [_run("zone", 1, 9.0)]
    b = [_run("circle", s, 12.5) for s in range(3, 8)]
    cells = compare(a, b)["cells"]
    assert [(x["task"], x["seeds"]) for x in cells] == [("circle", [3, 4])]
    with pytest.raises(ValueError, match="nothing to compare"):
        compare(a, [_run("circle", 99, 1.0)])


def _folder(tmp_path, name, runs):
    d = tmp_path / name / "runs"
    d.mkdir(parents=True)
    for r in runs:
        (d / f"{r['task']}-D0-s{r['seed']}.json").write_text(json.dumps(r))
    return str(tmp_path / name)


def test_the_cli_prints_the_table_writes_it_and_refuses_bad_folders_in_one_line(tmp_path, capsys):
    a = _folder(tmp_path, "harness", [_run("zone", s, 11.0 + 0.1 * s) for s in range(6)])
    b = _folder(tmp_path, "live", [_run("zone", s, 11.0 + 0.1 * (5 - s)) for s in range(6)])
    assert main(["--compare", a, b, "--out", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    assert "| zone | 0 | 6 |" in out and "harness - live" in out and "| yes |" in out
    saved = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert saved["cells"][0]["difference_s"]["mean"] == pytest.approx(0.0, abs=1e-9)
    assert main(["--compare", a, str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert "holds no runs" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    other = _folder(tmp_path, "other", [_run("circle", 40, 10.0)])
    assert main(["--compare", a, other]) == 2
    assert "nothing to compare" in capsys.readouterr().err


def test_a_reader_that_closes_the_pipe_ends_the_command_quietly(tmp_path):
    """`swarmd stress --compare A B | head -1`: the reader goes away before the table is written. The command ends
    with the shell's SIGPIPE status and no traceback (Python's default is a BrokenPipeError traceback)."""
    import os
    import subprocess
    import sys

    a = _folder(tmp_path, "harness", [_run("zone", s, 11.0 + 0.1 * s) for s in range(6)])
    b = _folder(tmp_path, "live", [_run("zone", s, 11.0) for s in range(6)])
    r, w = os.pipe()
    os.close(r)  # no reader at all: the first write fails with EPIPE
    try:
        p = subprocess.run([sys.executable, "-m", "agent.cli", "stress", "--compare", a, b], stdout=w,
                           stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(w)
    assert p.returncode == 141, p.stderr
    assert "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr
