"""``swarmd keys``: the swarm's TLS certificates and the operator keys that sign missions and commands
(docs/security.md).

    swarmd keys init --swarm lab --dir pki               # the swarm's CA: ca.pem, ca.key (0600: keep it offline)
    swarmd keys issue --vehicle 3 --dir pki              # vehicle-3.pem, vehicle-3.key: [security] of drone 3
    swarmd keys issue --operator alice --dir pki         # operator-alice.pem/.key: swarmd mission --tls-*
    swarmd keys list --dir pki                           # who holds a certificate, and until when
    swarmd keys operator --name alice --dir operators    # alice.key (0600) and alice.pub: signs what alice sends
    swarmd keys revoke --vehicle 3 --key alice.key --dir pki   # pki/revoked.json, signed: [security] revoked
    swarmd keys rotate --dir pki                         # a new CA; every identity not revoked reissued
    swarmd keys mavlink --vehicle 3 --dir keys           # mavlink-3.key (0600): drone 3's MAVLink 2 signing key
    swarmd keys mavlink-install --key keys/mavlink-3.key --connect serial:///dev/ttyACM0:57600 --sysid 3
                                                         # gives it to the vehicle (SETUP_SIGNING), then checks

The signing key stays with the operator (``swarmd mission --key``, ``swarmd command --key``); every drone
lists the public key under ``[security] operator_keys``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    from transport.signing import SigningKeyError, write_operator_key

    p = argparse.ArgumentParser(prog="swarmd keys", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    sub = p.add_subparsers(dest="what", required=True)
    init = sub.add_parser("init", help="the swarm's CA (TLS)")
    init.add_argument("--swarm", required=True)
    iss = sub.add_parser("issue", help="a TLS certificate and key from the swarm's CA")
    who = iss.add_mutually_exclusive_group(required=True)
    who.add_argument("--vehicle", type=int, help="a vehicle's id")
    who.add_argument("--operator", help="an operator's name")
    who.add_argument("--sim", action="store_true", help="the simulator (may put ground truth)")
    iss.add_argument("--days", type=int, default=365, help="validity (default 365)")
    lst = sub.add_parser("list", help="the certificates in the folder")
    op = sub.add_parser("operator", help="a new operator signing key pair (Ed25519)")
    op.add_argument("--name", required=True, help="the operator's name, carried in every record it signs")
    rv = sub.add_parser("revoke", help="add an identity to the swarm's deny list (revoked.json), signed")
    whom = rv.add_mutually_exclusive_group(required=True)
    whom.add_argument("--vehicle", type=int, help="a vehicle's id")
    whom.add_argument("--operator", help="an operator's name (its TLS certificate)")
    whom.add_argument("--sim", action="store_true", help="the simulator's certificate")
    rv.add_argument("--key", required=True, help="the signing operator's key (swarmd keys operator)")
    rot = sub.add_parser("rotate", help="a new CA: reissue every identity in the folder that is not revoked")
    rot.add_argument("--days", type=int, default=365, help="validity of the reissued certificates (default 365)")
    mk = sub.add_parser("mavlink", help="a new MAVLink 2 signing key for a vehicle's flight link")
    mk.add_argument("--vehicle", type=int, required=True, help="the vehicle's id")
    inst = sub.add_parser("mavlink-install", help="give a vehicle its MAVLink signing key (SETUP_SIGNING)")
    inst.add_argument("--key", required=True, help="the key file (swarmd keys mavlink)")
    inst.add_argument("--connect", required=True, help="the vehicle's link: serial://DEV:BAUD (USB), udpin://...")
    inst.add_argument("--sysid", type=int, default=1, help="the vehicle's MAVLink system id (default 1)")
    inst.add_argument("--old-key", default="", help="the key the vehicle has now, if any (a change is signed)")
    inst.add_argument("--timeout", type=float, default=10.0)
    for q in (init, iss, lst, op, mk, rv, rot):
        q.add_argument("--dir", default=".", help="the folder (default: here)")
    for q in (init, iss, op, mk):
        q.add_argument("--force", action="store_true", help="replace existing files")
    a = p.parse_args(argv)
    if a.what in ("mavlink", "mavlink-install"):
        try:
            return _mavlink(a)
        except (ValueError, OSError, TimeoutError) as e:  # LinkUrlError is a ValueError: one line each
            print(f"swarmd keys: {e}", file=sys.stderr)
            return 2
    if a.what != "operator":
        try:
            return _pki(a)
        except (ValueError, OSError) as e:  # PkiError, and a bad swarm or operator name: one line
            print(f"swarmd keys: {e}", file=sys.stderr)
            return 2
    try:
        priv, pub = write_operator_key(a.dir, a.name, force=a.force)
    except (SigningKeyError, OSError) as e:
        print(f"swarmd keys: {e}", file=sys.stderr)
        return 2
    print(f"swarmd keys: wrote {priv} (private, 0600: keep it with the operator) and {pub} (list it under "
          f"[security] operator_keys on every drone)")
    return 0


def _mavlink(a) -> int:
    from flight.mavlink_io import read_signing_key, write_signing_key

    if a.what == "mavlink":
        path = Path(a.dir) / f"mavlink-{a.vehicle}.key"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_signing_key(path, force=a.force)
        print(f"swarmd keys: wrote {path} (0600): give it to vehicle {a.vehicle} (swarmd keys mavlink-install) "
              f"and to its daemon ([link] signing_key_file)")
        return 0
    import asyncio

    from flight.io import LinkUrl
    from flight.signing_setup import install_signing_key

    key = read_signing_key("", a.key)
    old = read_signing_key("", a.old_key) if a.old_key else ""
    print("swarmd keys: " + asyncio.run(install_signing_key(LinkUrl.parse(a.connect), a.sysid, key, old,
                                                             a.timeout)))
    return 0


def _pki(a) -> int:
    from transport import pki

    if a.what == "init":
        pem, key = pki.init_ca(a.dir, a.swarm, force=a.force)
        print(f"swarmd keys: wrote {pem} (every peer's [security] ca_cert) and {key} (the CA's key, 0600: keep it "
              f"offline, it issues every identity of swarm {a.swarm!r})")
        return 0
    if a.what == "issue":
        if a.vehicle is not None:
            files = pki.issue(a.dir, "vehicle", str(a.vehicle), days=a.days, force=a.force)
        elif a.operator:
            files = pki.issue(a.dir, "operator", a.operator, days=a.days, force=a.force)
        else:
            files = pki.issue(a.dir, "sim", days=a.days, force=a.force)
        print(f"swarmd keys: wrote {files.cert} and {files.key} (0600), issued by {files.ca_cert}")
        return 0
    revoked_path = Path(a.dir) / "revoked.json"
    if a.what in ("revoke", "rotate"):
        return _revocation(a, pki, revoked_path)
    revoked = _read_revoked(revoked_path).names if revoked_path.exists() else ()
    for row in pki.list_certificates(a.dir):
        print(f"{row['file']:28s} {row['name']:40s} until {row['until']}{'  EXPIRED' if row['expired'] else ''}"
              f"{'  REVOKED' if row['name'] in revoked else ''}")
    return 0


def _read_revoked(path):
    from transport import revocation

    return revocation.parse(path.read_text(), str(path))


def _revocation(a, pki, path) -> int:
    from transport import revocation
    from transport.signing import Signer

    swarm = pki.swarm_of(a.dir)
    old = _read_revoked(path) if path.exists() else revocation.DenyList(swarm, 0, ())
    if a.what == "rotate":
        out = pki.rotate_ca(a.dir, frozenset(old.names), days=a.days)
        print(f"swarmd keys: a new CA in {Path(a.dir) / 'ca.pem'}; reissued {', '.join(out['reissued']) or 'nothing'}"
              f"{'; dropped (revoked) ' + ', '.join(out['dropped']) if out['dropped'] else ''}. Give every peer its "
              f"new certificate with {out['bundle']} as its ca_cert; once all have moved, ca.pem alone (old "
              f"certificates, revoked ones included, then no longer connect)")
        return 0
    if a.vehicle is not None:
        name = pki.common_name(swarm, "vehicle", str(a.vehicle))
    elif a.operator:
        name = pki.common_name(swarm, "operator", a.operator)
    else:
        name = pki.common_name(swarm, "sim")
    dl = revocation.sign(swarm, {*old.names, name}, old.seq + 1, Signer.from_file(a.key))
    revocation.write(path, dl)
    print(f"swarmd keys: {path} (sequence {dl.seq}, signed by {dl.operator}) revokes {', '.join(dl.names)}. Give it "
          f"to every drone ([security] revoked) and restart their daemons; `swarmd keys rotate` ends it for good")
    return 0
