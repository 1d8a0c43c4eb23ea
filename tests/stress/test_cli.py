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
    # valid keys, but a swarm its field cannot hold: refused before any run starts, not as a worker's traceback
    assert main(["fig5", "--set", "agents=50", "--set", "estimator=px4-sih", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarmd stress: scenario (circle") and "no room for 50" in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_sigterm_writes_the_summary_of_what_is_done_and_leaves_no_worker_behind(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    p = subprocess.Popen([sys.executable, "-m", "agent.cli", "stress", "smoke", "--seeds", "6", "--jobs", "2",
                          "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    workers: set[str] = set()
    end = time.monotonic() + 60
    while time.monotonic() < end and len(workers) < 2:
        workers |= set(subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split())
        time.sleep(0.2)
    assert len(workers) >= 2  # the pool is up and computing
    time.sleep(1.0)
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 130, out[-1500:]
    assert "interrupted" in out and (tmp_path / "summary.json").exists()
    time.sleep(0.5)
    def running(pid: str) -> bool:  # a zombie (dead, not yet reaped by init) does not count
        try:
            return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    assert [w for w in workers if running(w)] == []
