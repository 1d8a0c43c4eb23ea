"""The swarm's PKI and Zenoh over mutual TLS with the ACL (transport/pki.py), on real Zenoh sessions on 127.0.0.1:
rogue peers without a certificate or with another CA's are not heard, a vehicle cannot put another's streams or a
command, an operator can; bad TLS material is refused in one line naming the file."""

import datetime as dt
import itertools
import json
import os
import stat
import time
from collections import Counter

import pytest

from transport import pki
from transport.backend import SessionConfig, open_backend

_PORTS = itertools.count(29447 + (os.getpid() % 500) * 10)


@pytest.fixture(scope="module")
def swarm_pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    pki.init_ca(d, "lab")
    files = {k: pki.issue(d, "vehicle", str(k)) for k in (3, 4)}
    files["alice"] = pki.issue(d, "operator", "alice")
    files["sim"] = pki.issue(d, "sim")
    other = tmp_path_factory.mktemp("rogue-pki")
    pki.init_ca(other, "lab")  # the same swarm name, another CA
    files["rogue"] = pki.issue(other, "vehicle", "3")
    files["dir"] = d
    return files


def _until_heard(sub, senders, timeout_s=20.0):
    """Each (session, key) warm-up message reaches ``sub`` (TLS handshakes take a while on a loaded host), then
    the subscription is emptied; the counted phase starts on links that are up."""
    waiting = dict(senders)
    end = time.monotonic() + timeout_s
    while waiting and time.monotonic() < end:
        for s, key in list(waiting.items()):
            s.publish(key, b"warm-up")
        time.sleep(0.2)
        seen = {k for k, p in sub.drain() if p == b"warm-up"}
        waiting = {s: k for s, k in waiting.items() if k not in seen}
    assert not waiting, f"never heard {sorted(waiting.values())} within {timeout_s} s"
    time.sleep(0.3)
    sub.drain()


def _session(port, files, *, listen=False, operators=("alice",)):
    ep = (f"tls/127.0.0.1:{port}",)
    acl = json.dumps(pki.acl_with_operators("lab", operators))
    return open_backend(SessionConfig(listen=ep if listen else (), connect=() if listen else ep, tls=files,
                                      acl_json=acl, lease_ms=1000))


def test_only_the_swarms_certificates_connect_and_each_puts_only_what_its_role_may(swarm_pki):
    port = next(_PORTS)
    v4 = _session(port, swarm_pki[4], listen=True)  # the receiving daemon
    got = v4.subscribe("swarmd/lab/**", capacity=1024)
    v3 = _session(port, swarm_pki[3])
    alice = _session(port, swarm_pki["alice"])
    sim = _session(port, swarm_pki["sim"])
    rogue_ca = _session(port, swarm_pki["rogue"])  # a certificate from another CA, for "vehicle 3"
    # no certificate at all: plain TCP, and TLS that trusts the swarm's CA but has no certificate to show
    no_cert = open_backend(SessionConfig(connect=(f"tcp/127.0.0.1:{port}",), lease_ms=1000))
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    c.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": swarm_pki[3].ca_cert,
                                                     "verify_name_on_connect": False}))
    tls_no_cert = zenoh.open(c)
    try:
        _until_heard(got, [(v3, "swarmd/lab/status/3"), (alice, "swarmd/lab/cmd/0"), (sim, "swarmd/lab/truth/0")])
        attempts = [  # (who, key, payload): what each may and may not put into vehicle 4
            (v3.publish, "beacon/3", b"v3 own beacon"), (v3.publish, "ping/4", b"v3 ping to 4"),
            (v3.publish, "beacon/4", b"v3 spoofs 4"), (v3.publish, "cmd/0", b"v3 command"),
            (v3.publish, "mission/0", b"v3 mission as 0"), (alice.publish, "cmd/0", b"alice command"),
            (alice.publish, "beacon/3", b"alice beacon"), (sim.publish, "truth/0", b"sim truth"),
            (sim.publish, "cmd/0", b"sim command"), (rogue_ca.publish, "beacon/3", b"rogue CA"),
            (rogue_ca.publish, "cmd/0", b"rogue CA command"), (no_cert.publish, "cmd/0", b"no certificate"),
            (tls_no_cert.put, "cmd/0", b"TLS, no certificate"),
            (v3.publish, "revoked/0", b"v3 deny list"), (alice.publish, "revoked/0", b"alice deny list")]
        for _ in range(5):
            for put, key, payload in attempts:
                put(f"swarmd/lab/{key}", payload)
            time.sleep(0.1)
        time.sleep(0.5)
        heard = Counter(p for _, p in got.drain())
    finally:
        tls_no_cert.close()
        for s in (no_cert, rogue_ca, sim, alice, v3, v4):
            s.close()
    assert heard == {b"v3 own beacon": 5, b"v3 ping to 4": 5, b"alice command": 5, b"sim truth": 5,
                     b"alice deny list": 5}, heard  # only an operator may push a deny list


def test_an_operator_not_named_on_the_vehicle_cannot_command_it_but_hears_it(swarm_pki):
    """Another host's launcher is an operator this vehicle does not take orders from, but it must still hear
    the vehicle's status and beacons (what a peer sends is judged by the link, TLS from this CA)."""
    port = next(_PORTS)
    v4 = _session(port, swarm_pki[4], listen=True, operators=())
    got = v4.subscribe("swarmd/lab/**")
    alice = _session(port, swarm_pki["alice"])
    hears = alice.subscribe("swarmd/lab/**")
    try:
        _until_heard(hears, [(v4, "swarmd/lab/status/4")])
        got.drain()
        for _ in range(5):
            alice.publish("swarmd/lab/cmd/0", b"alice command")
            v4.publish("swarmd/lab/status/4", b"v4 status")
            time.sleep(0.1)
        time.sleep(0.5)
        assert [p for _, p in got.drain()] == [b"v4 status"] * 5  # its own only (local delivery)
        assert [p for k, p in hears.drain() if k == "swarmd/lab/status/4"] == [b"v4 status"] * 5
    finally:
        alice.close()
        v4.close()


def test_the_files_are_private_and_never_overwritten_unless_forced(swarm_pki, tmp_path):
    d = swarm_pki["dir"]
    for name in ("ca.key", "vehicle-3.key", "operator-alice.key"):
        assert stat.S_IMODE(os.stat(d / name).st_mode) == 0o600
    with pytest.raises(pki.PkiError, match="exists"):
        pki.issue(d, "vehicle", "3")
    with pytest.raises(pki.PkiError, match="exists"):
        pki.init_ca(d, "lab")
    with pytest.raises(pki.PkiError, match=r"\[1, 250\]"):
        pki.issue(d, "vehicle", "251")
    with pytest.raises(pki.PkiError, match="swarmd keys init"):
        pki.issue(tmp_path, "vehicle", "1")  # no CA here
    rows = pki.list_certificates(d)
    assert {r["name"] for r in rows} >= {"swarmd.lab.ca", "swarmd.lab.vehicle.3", "swarmd.lab.operator.alice"}


def test_bad_material_is_refused_in_one_line_naming_the_file(swarm_pki, tmp_path):
    v3, v4, rogue = swarm_pki[3], swarm_pki[4], swarm_pki["rogue"]
    assert pki.check(v3, "lab") == pki.Identity("lab", "vehicle", "3")
    cases = [
        (pki.TlsFiles(v3.ca_cert, str(tmp_path / "nope.pem"), v3.key), "nope.pem: no such file"),
        (pki.TlsFiles(v3.ca_cert, v3.key, v3.key), "not a PEM certificate"),
        (pki.TlsFiles(v3.ca_cert, v3.cert, v4.key), "not the key of"),
        (pki.TlsFiles(v3.ca_cert, rogue.cert, rogue.key), "not issued by the CA"),
    ]
    for files, why in cases:
        with pytest.raises(pki.PkiError, match=why) as e:
            pki.check(files, "lab")
        assert "\n" not in str(e.value)
    with pytest.raises(pki.PkiError, match="swarm 'lab''s, not 'field''s"):
        pki.check(v3, "field")
    later = dt.datetime.now(dt.UTC) + dt.timedelta(days=400)
    with pytest.raises(pki.PkiError, match="vehicle-3.pem: the certificate expired"):
        pki.check(v3, "lab", now=later)


def test_the_acl_names_every_vehicle_and_only_this_ca_issues_those_names():
    acl = pki.acl_with_operators("lab", ("alice",))
    names = {n for s in acl["subjects"] for n in s.get("cert_common_names", [])}
    assert "swarmd.lab.vehicle.1" in names and "swarmd.lab.vehicle.250" in names and "swarmd.lab.sim" in names
    assert "swarmd.lab.operator.alice" in names and acl["default_permission"] == "deny"
    assert pki.parse_common_name("swarmd.lab.vehicle.7") == pki.Identity("lab", "vehicle", "7")
    for not_ours in ("example.com", "swarmd.lab.vehicle.07", "swarmd.lab.ca", "swarmd.lab.pilot.x"):
        assert pki.parse_common_name(not_ours) is None


def test_every_peer_hears_every_daemon_in_a_mesh_even_one_that_only_connects(swarm_pki, tmp_path):
    """The ACL judges a message by the link it arrives on, so a message relayed by a third peer arrives under
    the relay's certificate and is refused; every pair needs its own link. Zenoh's gossip opens each pair's link
    from one side, so an observer that only connected heard 2 of 3 daemons, or none: with TLS a peer always
    listens (an ephemeral port when none is given)."""
    files = pki.run_pki(tmp_path, "lab", [1, 2, 3], "launch-1")
    base = next(_PORTS)
    for _ in range(3):
        next(_PORTS)

    def sess(listen, f, role, name=None):
        tls, acl = pki.session_security(f, "lab", role, name)
        connect = () if listen == base else (f"tls/127.0.0.1:{base}",)
        return open_backend(SessionConfig(listen=(f"tls/127.0.0.1:{listen}",) if listen else (), connect=connect,
                                          tls=tls, acl_json=acl, lease_ms=1000))

    launcher = sess(base, files["operator"], "operator")
    daemons = [sess(base + k, files[f"vehicle-{k}"], "vehicle", str(k)) for k in (1, 2, 3)]
    observer = sess(None, files["operator"], "operator")  # connects only
    subs = [s.subscribe("swarmd/lab/status/*") for s in (launcher, observer, *daemons)]
    heard = [set() for _ in subs]
    try:
        end = time.monotonic() + 12.0  # links form within a few seconds; the missing ones never did
        while time.monotonic() < end and not all(h == {"1", "2", "3"} for h in heard):
            for k, d in zip((1, 2, 3), daemons):
                d.publish(f"swarmd/lab/status/{k}", b"up")
            time.sleep(0.1)
            for h, s in zip(heard, subs):
                h.update(k.rsplit("/", 1)[1] for k, _ in s.drain())
        heard = [sorted(h) for h in heard]
    finally:
        for s in (observer, *daemons, launcher):
            s.close()
    assert heard == [["1", "2", "3"]] * 5, heard
