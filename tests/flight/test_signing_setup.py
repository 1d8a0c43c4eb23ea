"""``swarmd keys mavlink`` and ``mavlink-install`` (flight/signing_setup.py) against the simulator's PX4 signing,
over real UDP on 127.0.0.1: the first key goes in unsigned, a change only signed with the old key."""

import os
import subprocess
import sys

ENV = {**os.environ, "PYTHONPATH": os.getcwd()}


def _keys(*args):
    p = subprocess.run([sys.executable, "-m", "agent.cli", "keys", *args], capture_output=True, text=True,
                       timeout=60, env=ENV)
    return p.returncode, (p.stdout + p.stderr).strip()


def test_a_key_is_installed_verified_and_changed_only_with_the_old_one(sim_factory, tmp_path):
    sim = sim_factory(vehicles=1)
    url = f"udpin://{sim.server.cfg.host}:{sim.server.cfg.send_base_port}"
    assert _keys("mavlink", "--vehicle", "1", "--dir", str(tmp_path))[0] == 0
    assert _keys("mavlink", "--vehicle", "2", "--dir", str(tmp_path))[0] == 0
    k1, k2 = tmp_path / "mavlink-1.key", tmp_path / "mavlink-2.key"
    rc, out = _keys("mavlink-install", "--key", str(k1), "--connect", url, "--sysid", "1")
    assert rc == 0 and "signs with the new key" in out, out
    assert sim.world.endpoints[0].signing.secret_key == bytes.fromhex(k1.read_text().strip())
    rc, out = _keys("mavlink-install", "--key", str(k2), "--connect", url, "--timeout", "2")
    assert rc == 2 and len(out.splitlines()) == 1 and "kept its old key" in out, out  # an unsigned change: refused
    rc, out = _keys("mavlink-install", "--key", str(k2), "--connect", url, "--old-key", str(k1))
    assert rc == 0, out
    assert sim.world.endpoints[0].signing.secret_key == bytes.fromhex(k2.read_text().strip())
    rc, out = _keys("mavlink-install", "--key", str(tmp_path / "none.key"), "--connect", url)
    assert rc == 2 and "No such file" in out and len(out.splitlines()) == 1
