"""A daemon with operator keys (agent/security.py, docs/security.md) acts only on missions and commands
signed by one of its operators: on its own cores, a virtual clock and the in-memory transport."""

import json

from flight.vehicle import Phase
from tests.agent.test_agent_core import AgentLoop
from transport import keys
from transport.signing import Signer, write_operator_key
from transport.wire import encode


def test_a_secured_daemon_ignores_a_rogue_and_obeys_its_operator_once(tmp_path):
    priv, pub = write_operator_key(tmp_path / "ops", "alice")
    rogue_priv, _ = write_operator_key(tmp_path / "rogue", "alice")  # the operator's name, not its key
    alice, rogue = Signer.from_file(priv), Signer.from_file(rogue_priv)
    state = tmp_path / "replay.json"
    lp = AgentLoop([(5.0, 5.0)], config={"security.operator_keys": [str(pub)], "security.replay_state": str(state)})
    agent = lp.agents[0]
    assert agent.authority.secured
    lp.mission([(9.0, 5.0)], mission_id="rogue-mission")  # unsigned: never flown
    lp.run(3.0)
    assert lp.phase(0) is Phase.READY and agent.plan is None
    lp.mission([(9.0, 5.0)], signer=alice)
    assert lp.run(30.0, until=lambda: lp.phase(0) is Phase.FLYING)
    lp.run(1.0)
    lp.command(1, "estop")  # unsigned
    lp.command(1, "estop", signer=rogue)  # forged
    lp.run(1.0)
    assert lp.phase(0) is Phase.FLYING and lp.fl.world.commanders[0].armed
    land = lp.command(1, "hold", signer=alice)
    lp.run(1.0)
    assert agent.held_by_command and agent.last_command == "hold from alice"
    assert json.loads(state.read_text()) == {"alice": land.seq}  # kept for the next start
    agent.held_by_command = False
    agent._cmd_seen.clear()  # as after a restart: only the persisted state stands between it and a replay
    lp.bus.publish(keys.key("t", "cmd", 0), encode(land))
    lp.run(1.0)
    assert not agent.held_by_command
    refused = agent.authority.rejected.counts
    assert refused == {"unknown_operator": 2, "bad_signature": 1, "replay": 1}, refused  # unsigned: no operator


def test_a_bad_operator_key_is_a_one_line_config_error(tmp_path):
    import subprocess
    import sys

    (tmp_path / "ops.pub").write_text("nope")
    cfg = tmp_path / "d.toml"
    cfg.write_text(f'[security]\noperator_keys = ["{tmp_path / "ops.pub"}"]\n[transport]\nbackend = "memory"\n')
    p = subprocess.run([sys.executable, "-m", "agent.cli", "agent", "--config", str(cfg)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and "security.operator_keys" in p.stderr and "not a PEM public key" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_swarmd_keys_writes_a_private_key_and_refuses_to_overwrite(tmp_path):
    import os
    import stat
    import subprocess
    import sys

    run = lambda *a: subprocess.run([sys.executable, "-m", "agent.cli", "keys", *a], capture_output=True, text=True,
                                    timeout=60)
    p = run("operator", "--name", "alice", "--dir", str(tmp_path))
    assert p.returncode == 0 and "alice.key" in p.stdout
    assert stat.S_IMODE(os.stat(tmp_path / "alice.key").st_mode) == 0o600 and (tmp_path / "alice.pub").exists()
    p = run("operator", "--name", "alice", "--dir", str(tmp_path))
    assert p.returncode == 2 and "exists; pass --force" in p.stderr and "Traceback" not in p.stderr
    assert run("operator", "--name", "alice", "--dir", str(tmp_path), "--force").returncode == 0
