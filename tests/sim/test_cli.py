"""The swarmd command line: dispatcher, `swarmd sim run`, clear errors."""

import json
import subprocess
import sys

import pytest

SWARMD = [sys.executable, "-m", "agent.cli"]


def run(*args, timeout=60):
    return subprocess.run([*SWARMD, *args], capture_output=True, text=True, timeout=timeout)


def test_dispatcher_lists_commands():
    r = run("--help")
    assert r.returncode == 0 and "sim" in r.stdout


def test_unknown_command_is_one_clear_line():
    r = run("frobnicate")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "unknown command 'frobnicate'" in r.stderr


def test_sim_run_writes_run_folder(tmp_path, ports):
    out = tmp_path / "run"
    r = run("sim", "run", "--vehicles", "2", "--duration", "1.5", "--out", str(out), "--quiet",
            "--bind-base", str(ports["bind_base_port"]), "--send-base", str(ports["send_base_port"]),
            "--feed-base", str(ports["feed.base_port"]))
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["vehicles"] == 2 and summary["sim_time_s"] == pytest.approx(1.5, abs=0.01)
    assert summary["separation"]["min_distance_m"] == pytest.approx(2.0)
    lines = (out / "trajectory.csv").read_text().splitlines()
    assert lines[0].startswith("t_s,id,north_m") and len(lines) > 40


@pytest.mark.parametrize("args,message", [
    (["--vehicles", "0"], "vehicles must be in"),
    (["--vehicles", "45"], "port layout overlaps"),
    (["--config", "/nonexistent.toml"], "no such config file"),
])
def test_sim_config_errors_are_one_line(args, message):
    r = run("sim", "run", "--duration", "0.1", *args)
    assert r.returncode == 2
    assert message in r.stderr and r.stderr.strip().count("\n") == 0, r.stderr
    assert "Traceback" not in r.stderr


def test_port_in_use_is_a_clear_error(tmp_path, ports):
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", ports["bind_base_port"]))
    try:
        r = run("sim", "run", "--vehicles", "1", "--duration", "0.2", "--out", str(tmp_path / "x"),
                "--bind-base", str(ports["bind_base_port"]), "--send-base", str(ports["send_base_port"]),
                "--feed-base", str(ports["feed.base_port"]))
    finally:
        s.close()
    assert r.returncode == 1 and "cannot bind" in r.stderr and "Traceback" not in r.stderr


def test_demo_flies_and_lands(tmp_path, ports):
    r = run("sim", "demo", "--vehicles", "2", "--hover", "1", "--out", str(tmp_path / "demo"), "--quiet",
            "--bind-base", str(ports["bind_base_port"]), "--send-base", str(ports["send_base_port"]),
            "--feed-base", str(ports["feed.base_port"]), timeout=90)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "all vehicles took off, hovered, landed and disarmed" in r.stdout
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert all(not v["armed"] and v["landed"] for v in summary["final_state"])
    assert summary["separation"]["violation_steps"] == 0


def test_sigint_stops_cleanly_and_writes_summary(tmp_path, ports):
    import signal
    import time

    out = tmp_path / "run"
    p = subprocess.Popen([*SWARMD, "sim", "run", "--vehicles", "1", "--quiet", "--out", str(out),
                          "--bind-base", str(ports["bind_base_port"]), "--send-base", str(ports["send_base_port"]),
                          "--feed-base", str(ports["feed.base_port"])], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.5)
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, stderr
    assert "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sim_time_s"] > 0.5


def test_a_command_whose_extra_is_missing_says_how_to_install_it(monkeypatch, capsys):
    """``swarmd train`` without the ``train`` extra: one line naming the extra, exit 2, no traceback."""
    import builtins

    from agent import cli

    real_import = builtins.__import__

    def no_torch(name, *args, **kwargs):
        if name == "torch" or name.startswith("torch."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(sys.modules, "learn.train", raising=False)
    monkeypatch.delitem(sys.modules, "torch", raising=False)
    monkeypatch.setattr(builtins, "__import__", no_torch)
    assert cli.main(["train", "--help"]) == 2
    err = capsys.readouterr().err
    assert "needs the 'train' extra" in err and "pip install" in err and err.count("\n") == 1
