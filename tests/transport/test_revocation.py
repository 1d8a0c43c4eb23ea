"""Revocation and CA rotation (transport/revocation.py, transport/pki.py, ``swarmd keys revoke`` / ``rotate``), on
real Zenoh sessions over mutual TLS on 127.0.0.1: a revoked vehicle's certificate still connects but nothing it
puts is delivered; a deny list that is not an operator's is refused in one line; after a rotation the peers move
over on the CA bundle, and with the new CA alone the revoked certificate no longer connects."""

import itertools
import json
import os
import subprocess
import sys
import time
from collections import Counter

import pytest

from agent.daemon import impaired
from transport import pki, revocation
from transport.backend import SessionConfig, open_backend
from transport.signing import Signer, load_public_key, write_operator_key

_PORTS = itertools.count(33447 + (os.getpid() % 500) * 10)
V3 = "swarmd.lab.vehicle.3"


@pytest.fixture()
def lab(tmp_path):
    d = tmp_path / "pki"
    pki.init_ca(d, "lab")
    files = {k: pki.issue(d, "vehicle", str(k)) for k in (3, 4, 5)}
    priv, pub = write_operator_key(tmp_path / "ops", "alice")
    return {"dir": d, "files": files, "signer": Signer.from_file(priv), "ops": {"alice": load_public_key(pub)},
            "tmp": tmp_path}


def _session(port, files, *, listen=False, revoked=frozenset()):
    ep = (f"tls/127.0.0.1:{port}",)
    tls, acl = pki.session_security(files, "lab", "vehicle", revoked=revoked)
    return open_backend(SessionConfig(listen=ep if listen else (), connect=() if listen else ep, tls=tls,
                                      acl_json=acl, lease_ms=1000))


def _heard(sub, senders, rounds=15):
    """Each sender puts its own beacon ``rounds`` times; what ``sub`` got, by key."""
    for _ in range(rounds):
        for s, k in senders:
            s.publish(f"swarmd/lab/beacon/{k}", b"b")
        time.sleep(0.2)
    time.sleep(0.5)
    return Counter(k for k, _ in sub.drain())


def test_a_deny_list_is_an_operators_and_refused_in_one_line_otherwise(lab):
    dl = revocation.sign("lab", [V3], 1, lab["signer"])
    path = lab["tmp"] / "revoked.json"
    revocation.write(path, dl)
    got = revocation.load(path, "lab", lab["ops"])
    assert got.names == (V3,) and got.vehicle_ids == {3} and got.seq == 1
    tampered = json.loads(path.read_text())
    tampered["revoked"] = []  # someone un-revokes vehicle 3
    bad = lab["tmp"] / "tampered.json"
    bad.write_text(json.dumps(tampered))
    _, pub = write_operator_key(lab["tmp"] / "ops", "mallory")
    for args, why in (((bad, "lab", lab["ops"]), "does not verify"),
                      ((path, "other", lab["ops"]), "for swarm 'lab', not 'other'"),
                      ((path, "lab", {"mallory": load_public_key(pub)}), "signed by 'alice', not one of"),
                      ((lab["tmp"] / "none.json", "lab", lab["ops"]), "No such file"),
                      ((pub, "lab", lab["ops"]), "not a swarmd-revoked-1 file")):
        with pytest.raises(revocation.RevocationError) as e:
            revocation.load(*args)
        assert why in str(e.value) and "\n" not in str(e.value), str(e.value)
    with pytest.raises(revocation.RevocationError, match="not a certificate name of swarm"):
        revocation.sign("lab", ["swarmd.other.vehicle.3"], 2, lab["signer"])
    with pytest.raises(pki.PkiError, match="is revoked"):  # a daemon whose own certificate is revoked stays down
        pki.session_security(lab["files"][3], "lab", "vehicle", "3", revoked=frozenset({V3}))


def test_nothing_a_revoked_vehicle_puts_is_delivered(lab):
    """Vehicle 4 runs with the deny list (the ACL leaves vehicle 3 out, and the daemon's gate drops its keys):
    vehicle 3's certificate still completes the handshake (Zenoh's TLS has no revocation), but none of its
    beacons, spoofed or not, nor its liveliness token, reach vehicle 4; vehicle 5's do."""
    from agent.config import load_agent_config

    port = next(_PORTS)
    v4_raw = _session(port, lab["files"][4], listen=True, revoked=frozenset({V3}))
    v4 = impaired(load_agent_config(None, id=4, swarm="lab"), v4_raw, time.monotonic, frozenset({3}))
    got = v4.subscribe("swarmd/lab/**", capacity=1024)
    live = v4.liveliness("swarmd/lab/alive/*")
    v3 = _session(port, lab["files"][3])
    v5 = _session(port, lab["files"][5])
    tokens = [v3.declare_token("swarmd/lab/alive/3"), v5.declare_token("swarmd/lab/alive/5")]
    try:
        deadline = time.monotonic() + 20
        while not _heard(got, [(v5, 5)], rounds=1) and time.monotonic() < deadline:
            pass  # TLS handshakes take a while on a loaded host
        heard = _heard(got, [(v3, 3), (v5, 5)])
        v3.publish("swarmd/lab/beacon/5", b"v3 spoofs 5")
        time.sleep(0.5)
        spoofed = [p for _, p in got.drain() if p == b"v3 spoofs 5"]
        alive = {k for k, kind in live.drain() if kind == b"put"}
    finally:
        for t in tokens:
            t.undeclare()
        for s in (v3, v5, v4):
            s.close()
    assert heard["swarmd/lab/beacon/5"] >= 14 and heard["swarmd/lab/beacon/3"] == 0, heard
    assert spoofed == [] and "swarmd/lab/alive/3" not in alive and "swarmd/lab/alive/5" in alive, alive


def test_rotation_moves_the_swarm_to_a_new_ca_and_then_the_revoked_certificate_no_longer_connects(lab):
    d = lab["dir"]
    old3 = {k: (lab["tmp"] / f"old-vehicle-3{s}") for k, s in (("cert", ".pem"), ("key", ".key"))}
    for k, s in (("cert", ".pem"), ("key", ".key")):
        old3[k].write_bytes((d / f"vehicle-3{s}").read_bytes())
    old5 = {s: (d / f"vehicle-5{s}").read_bytes() for s in (".pem", ".key")}
    out = pki.rotate_ca(d, frozenset({V3}))
    assert set(out["reissued"]) == {"swarmd.lab.vehicle.4", "swarmd.lab.vehicle.5"} and out["dropped"] == [V3]
    assert not (d / "vehicle-3.pem").exists()
    bundle = out["bundle"]
    for s, data in old5.items():  # vehicle 5 has not moved yet: its old certificate, and the bundle
        (lab["tmp"] / f"old-vehicle-5{s}").write_bytes(data)
    old_v5 = pki.TlsFiles(bundle, str(lab["tmp"] / "old-vehicle-5.pem"), str(lab["tmp"] / "old-vehicle-5.key"))
    new_v4 = pki.TlsFiles(bundle, str(d / "vehicle-4.pem"), str(d / "vehicle-4.key"))
    assert pki.check(old_v5, "lab").name == "5" and pki.check(new_v4, "lab").name == "4"
    port = next(_PORTS)
    v4 = _session(port, new_v4, listen=True)
    got = v4.subscribe("swarmd/lab/**", capacity=1024)
    v5 = _session(port, old_v5)
    try:
        deadline = time.monotonic() + 20
        while not _heard(got, [(v5, 5)], rounds=1) and time.monotonic() < deadline:
            pass
        assert _heard(got, [(v5, 5)])["swarmd/lab/beacon/5"] >= 14  # across the move: the bundle trusts both
    finally:
        v5.close()
        v4.close()
    # everyone moved: the new CA alone; vehicle 3's old (revoked) certificate cannot connect at all
    only_new = pki.TlsFiles(str(d / "ca.pem"), str(d / "vehicle-4.pem"), str(d / "vehicle-4.key"))
    with pytest.raises(pki.PkiError, match="not issued by the CA"):
        pki.check(pki.TlsFiles(str(d / "ca.pem"), str(old3["cert"]), str(old3["key"])), "lab")
    port = next(_PORTS)
    v4 = _session(port, only_new, listen=True)
    got = v4.subscribe("swarmd/lab/**", capacity=1024)
    import zenoh  # vehicle 3 as its thief would run it: the old CA and its old certificate, no checks of ours

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    c.insert_json5("transport/link/tls", json.dumps(pki.tls_json(
        pki.TlsFiles(str(d / "ca-previous.pem"), str(old3["cert"]), str(old3["key"])))))
    thief = zenoh.open(c)
    try:
        for _ in range(15):
            thief.put("swarmd/lab/beacon/3", b"b")
            time.sleep(0.2)
        time.sleep(0.5)
        assert [k for k, _ in got.drain() if k.endswith("/3")] == []
    finally:
        thief.close()
        v4.close()


def test_swarmd_keys_revoke_and_rotate_and_a_daemon_refusing_a_bad_list(lab, tmp_path):
    env = {**os.environ, "PYTHONPATH": os.getcwd()}

    def keys(*args):
        p = subprocess.run([sys.executable, "-m", "agent.cli", "keys", *args], capture_output=True, text=True,
                           timeout=60, env=env)
        return p.returncode, (p.stdout + p.stderr).strip()

    d, key = str(lab["dir"]), str(lab["tmp"] / "ops" / "alice.key")
    assert keys("revoke", "--vehicle", "3", "--key", key, "--dir", d)[0] == 0
    rc, out = keys("revoke", "--vehicle", "5", "--key", key, "--dir", d)
    assert rc == 0 and "sequence 2" in out, out
    assert set(revocation.load(lab["dir"] / "revoked.json", "lab", lab["ops"]).names) == {V3, "swarmd.lab.vehicle.5"}
    rc, out = keys("list", "--dir", d)
    assert [ln.split()[0] for ln in out.splitlines() if ln.endswith("REVOKED")] == ["vehicle-3.pem", "vehicle-5.pem"]
    rc, out = keys("rotate", "--dir", d)
    assert rc == 0 and "reissued swarmd.lab.vehicle.4" in out and "dropped (revoked)" in out, out
    rc, out = keys("revoke", "--vehicle", "3", "--key", str(tmp_path / "none.key"), "--dir", d)
    assert rc == 2 and len(out.splitlines()) == 1 and "no such key file" in out
    # a daemon given a list it cannot verify does not start (one line, exit 2)
    (tmp_path / "forged.json").write_text((lab["dir"] / "revoked.json").read_text().replace('"seq": 2', '"seq": 9'))
    toml = tmp_path / "drone4.toml"
    toml.write_text(f'id = 4\nswarm = "lab"\n[transport]\nbackend = "memory"\n[security]\n'
                    f'operator_keys = ["{lab["tmp"] / "ops" / "alice.pub"}"]\nrevoked = "{tmp_path / "forged.json"}"\n')
    p = subprocess.run([sys.executable, "-m", "agent.cli", "agent", "--config", str(toml)], capture_output=True,
                       text=True, timeout=60, env=env)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "does not verify" in lines[0], p.stderr


def test_a_reload_takes_a_new_deny_list_in_flight(lab):
    """SIGHUP's work (agent.daemon.reload_transport): the daemon reads its deny list again and restarts its
    session; from then on vehicle 3 is not heard, with no restart of the daemon. A list it cannot verify is
    refused and the session it had flies on."""
    from agent.config import load_agent_config
    from agent.daemon import open_transport, reload_transport

    path = lab["tmp"] / "revoked.json"
    revocation.write(path, revocation.sign("lab", [], 1, lab["signer"]))
    port = next(_PORTS)
    f4 = lab["files"][4]
    cfg = load_agent_config(None, id=4, swarm="lab", **{
        "security.ca_cert": f4.ca_cert, "security.cert": f4.cert, "security.key": f4.key,
        "security.operator_keys": [str(lab["tmp"] / "ops" / "alice.pub")], "security.revoked": str(path),
        "security.replay_state": str(lab["tmp"] / "replay.json"),
        "transport.listen": [f"tls/127.0.0.1:{port}"], "transport.multicast_scouting": False})
    tr = open_transport(cfg)
    got = tr.backend.subscribe("swarmd/lab/beacon/*", capacity=1024)
    v3 = _session(port, lab["files"][3])
    try:
        deadline = time.monotonic() + 20
        while not _heard(got, [(v3, 3)], rounds=1) and time.monotonic() < deadline:
            pass
        assert _heard(got, [(v3, 3)])["swarmd/lab/beacon/3"] >= 14
        revocation.write(path, revocation.sign("lab", [V3], 2, lab["signer"]))
        assert "revoked: swarmd.lab.vehicle.3" in reload_transport(cfg, tr)
        time.sleep(1.0)
        got.drain()
        assert _heard(got, [(v3, 3)])["swarmd/lab/beacon/3"] == 0
        path.write_text(path.read_text().replace('"seq": 2', '"seq": 3'))  # tampered: not the operator's
        with pytest.raises(revocation.RevocationError, match="does not verify"):
            reload_transport(cfg, tr)
        assert tr.session.restarts == 1 and 3 in tr.revoked  # the session and the list it had, kept
    finally:
        v3.close()
        tr.session.close()
