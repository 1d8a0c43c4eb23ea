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


def test_a_deny_list_pushed_over_the_swarm_is_taken_once_and_only_an_operators_newer_one(tmp_path):
    """`swarmd command deny-list` (agent.security.DenyListInbox): the file's bytes on swarmd/<swarm>/revoked/*.
    A newer list signed by an operator waits for the daemon to write and reload; the same list again is
    acknowledged and not taken twice; an older one never un-revokes; a tampered one, one signed by a key the
    vehicle does not hold, and one that revokes this vehicle itself are refused and counted."""
    from transport import revocation

    priv, pub = write_operator_key(tmp_path / "ops", "alice")
    mallory_priv, _ = write_operator_key(tmp_path / "rogue", "mallory")
    alice, mallory = Signer.from_file(priv), Signer.from_file(mallory_priv)
    path = tmp_path / "revoked.json"
    revocation.write(path, revocation.sign("t", [], 1, alice))
    lp = AgentLoop([(5.0, 5.0)], config={"security.operator_keys": [str(pub)], "security.revoked": str(path),
                                         "security.replay_state": str(tmp_path / "replay.json")})
    agent = lp.agents[0]
    inbox = agent.deny_lists
    assert inbox is not None and inbox.held.seq == 1 and inbox.pending is None

    def push(dl_or_text):
        text = dl_or_text if isinstance(dl_or_text, str) else dl_or_text.to_json()
        lp.bus.publish(keys.key("t", "revoked", 0), text.encode())
        lp.run(0.2)

    v3 = "swarmd.t.vehicle.3"
    two = revocation.sign("t", [v3], 2, alice)
    push(two)
    assert inbox.pending == two and agent.last_command == "deny-list 2 from alice"
    assert any("revokes swarmd.t.vehicle.3" in t for t in lp.events(0, "deny_list"))
    assert inbox.take() == two and inbox.pending is None
    inbox.written(two)  # what the daemon does once the file is written (then it reloads)
    agent.last_command = ""
    push(two)  # pushes repeat: acknowledged again, not taken again
    assert inbox.pending is None and agent.last_command == "deny-list 2 from alice"
    agent.last_command = ""
    push(revocation.sign("t", [], 1, alice))  # an older list: vehicle 3 stays revoked
    push(revocation.sign("t", [], 2, alice))  # sequence 2 is already another list's
    tampered = json.loads(revocation.sign("t", [v3], 3, alice).to_json())
    tampered["revoked"] = []
    push(json.dumps(tampered))
    push(revocation.sign("t", [], 4, mallory))
    push(revocation.sign("t", ["swarmd.t.vehicle.1"], 5, alice))  # its own certificate
    push("not a list")
    assert inbox.pending is None and inbox.held == two and agent.last_command == ""
    assert agent.authority.rejected.counts["deny list"] == 5, agent.authority.rejected.counts
    assert lp.phase(0) is Phase.READY  # none of it touched the flight
