"""The swarm's own PKI for Zenoh over mutual TLS, and the access-control list every peer enforces
(docs/security.md#transport).

A swarm has one CA (``swarmd keys init``). Every vehicle, operator and simulator gets a certificate from it
(``swarmd keys issue``) whose common name says who it is, in names no public CA issues:
``swarmd.<swarm>.vehicle.<id>``, ``swarmd.<swarm>.operator.<name>``, ``swarmd.<swarm>.sim``. Zenoh then runs
with TLS on every link, requires a client certificate signed by this CA (mTLS: nobody without one connects),
and every peer enforces an ACL on what it receives (in peer mode a peer's own ACL is the only one on its
links): vehicle K may put only its own streams (``swarmd/<swarm>/<stream>/K``) and the addressed clock
exchange, only operators may put missions and commands, only the simulator ground truth. Zenoh also trusts
the public web roots (eclipse-zenoh/zenoh#2764), which is why the ACL's subjects are names only this CA
issues.

The files: ``ca.pem`` and ``ca.key`` (the CA: keep ``ca.key`` offline), ``<name>.pem`` and ``<name>.key`` per
identity; private keys are written 0600, nothing is overwritten unless asked. ECDSA P-256 keys, signed with
SHA-256, through the ``cryptography`` library.
"""

from __future__ import annotations

import datetime as dt
import os
import re
from dataclasses import dataclass
from pathlib import Path

from transport.keys import STREAMS, check_swarm

MAX_VEHICLE_ID = 250  # the ACL names every vehicle id a swarm may have (agent.config: id in [1, 250])
_OPERATOR = re.compile(r"^[A-Za-z0-9_.-]{1,32}$")  # the signing keys' operator names (transport.signing)
# what vehicle K may put: its own streams under .../K; pings and pongs are keyed by their addressee
VEHICLE_OWN_STREAMS = ("beacon", "emb", "status", "alive", "mission", "debug")
VEHICLE_ADDRESSED_STREAMS = ("ping", "pong")
OPERATOR_STREAMS = ("mission", "cmd", "revoked")  # revoked: a deny list pushed (docs/security.md)
SIM_STREAMS = ("truth",)
assert set(VEHICLE_OWN_STREAMS + VEHICLE_ADDRESSED_STREAMS + OPERATOR_STREAMS + SIM_STREAMS) == set(STREAMS)


class PkiError(ValueError):
    """TLS material that cannot be used; the message names the file and the reason, in one line."""


@dataclass(frozen=True)
class Identity:
    swarm: str
    role: str  # "vehicle" | "operator" | "sim"
    name: str  # the vehicle id as text, the operator's name, or "sim"

    @property
    def common_name(self) -> str:
        return common_name(self.swarm, self.role, self.name)


def common_name(swarm: str, role: str, name: str = "") -> str:
    check_swarm(swarm)
    if role == "vehicle":
        if not (name.isdigit() and 1 <= int(name) <= MAX_VEHICLE_ID):
            raise PkiError(f"vehicle id {name!r} must be in [1, {MAX_VEHICLE_ID}]")
        return f"swarmd.{swarm}.vehicle.{int(name)}"
    if role == "operator":
        if not _OPERATOR.match(name):
            raise PkiError(f"operator name {name!r} must be 1-32 letters, digits, '.', '_' or '-'")
        return f"swarmd.{swarm}.operator.{name}"
    if role == "sim":
        return f"swarmd.{swarm}.sim"
    if role == "ca":
        return f"swarmd.{swarm}.ca"
    raise PkiError(f"unknown role {role!r}")


def parse_common_name(cn: str) -> Identity | None:
    parts = cn.split(".")
    if len(parts) < 3 or parts[0] != "swarmd":
        return None
    swarm, role, rest = parts[1], parts[2], ".".join(parts[3:])
    try:
        ident = Identity(swarm, role, "sim" if role == "sim" else rest)
        return ident if ident.common_name == cn and role != "ca" else None
    except ValueError:
        return None


@dataclass(frozen=True)
class TlsFiles:
    """The three files a peer runs with: the swarm's CA certificate and its own certificate and key."""

    ca_cert: str
    cert: str
    key: str


# --- making the files ---------------------------------------------------------------------------
def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write(path: Path, data: bytes, *, private: bool, force: bool) -> None:
    if path.exists() and not force:
        raise PkiError(f"{path}: exists (pass --force to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(path, flags, 0o600 if private else 0o644)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(path, 0o600 if private else 0o644)  # also when it existed with looser bits


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _cert_pem(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def init_ca(folder: str | Path, swarm: str, *, days: int = 3650, force: bool = False) -> tuple[Path, Path]:
    """A new CA for ``swarm``: ``ca.pem`` and ``ca.key`` (0600) in ``folder``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    folder = Path(folder)
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name(common_name(swarm, "ca"))
    now = _now()
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    for p in (folder / "ca.pem", folder / "ca.key"):
        if p.exists() and not force:
            raise PkiError(f"{p}: exists (pass --force to replace it)")
    _write(folder / "ca.key", _key_pem(key), private=True, force=force)
    _write(folder / "ca.pem", _cert_pem(cert), private=False, force=force)
    return folder / "ca.pem", folder / "ca.key"


def _load_ca(folder: Path):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    pem, key = folder / "ca.pem", folder / "ca.key"
    for p in (pem, key):
        if not p.is_file():
            raise PkiError(f"{p}: no such file (make the swarm's CA first: swarmd keys init --swarm NAME)")
    try:
        cert = x509.load_pem_x509_certificate(pem.read_bytes())
    except ValueError:
        raise PkiError(f"{pem}: not a PEM certificate") from None
    try:
        ca_key = serialization.load_pem_private_key(key.read_bytes(), password=None)
    except (ValueError, TypeError):
        raise PkiError(f"{key}: not an unencrypted PEM private key") from None
    return cert, ca_key


def swarm_of(folder: str | Path) -> str:
    """The swarm whose CA is in ``folder``; PkiError naming the file otherwise."""
    return ca_swarm(_load_ca(Path(folder))[0])


def check_ca(folder: str | Path, swarm: str) -> None:
    """The folder holds a CA (certificate and key) for ``swarm``; PkiError naming the file otherwise."""
    ca_of = ca_swarm(_load_ca(Path(folder))[0])
    if ca_of != swarm:
        raise PkiError(f"{Path(folder) / 'ca.pem'}: this CA is swarm {ca_of!r}'s, not {swarm!r}'s")


def ca_swarm(ca_cert) -> str:
    from cryptography.x509.oid import NameOID

    cn = ca_cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    text = cn[0].value if cn else ""
    m = re.match(r"^swarmd\.([A-Za-z0-9_-]{1,32})\.ca$", str(text))
    if not m:
        raise PkiError(f"CA common name {text!r} is not a swarmd CA's")
    return m.group(1)


def issue(folder: str | Path, role: str, name: str = "", *, days: int = 365, force: bool = False,
          into: str | Path | None = None) -> TlsFiles:
    """A certificate and key from the CA in ``folder`` for a vehicle (``name`` = its id), an operator or the
    simulator: ``<file stem>.pem`` and ``<file stem>.key`` (0600), in ``into`` (default: ``folder``)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    if not 1 <= days <= 3650:
        raise PkiError(f"--days {days}: must be in [1, 3650]")
    folder = Path(folder)
    ca_cert, ca_key = _load_ca(folder)
    swarm = ca_swarm(ca_cert)
    cn = common_name(swarm, role, name)
    stem = {"vehicle": f"vehicle-{name}", "operator": f"operator-{name}", "sim": "sim"}[role]
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName([x509.DNSName(cn)]), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    out = Path(into) if into is not None else folder
    pem, kp = out / f"{stem}.pem", out / f"{stem}.key"
    for p in (pem, kp):
        if p.exists() and not force:
            raise PkiError(f"{p}: exists (pass --force to replace it)")
    _write(kp, _key_pem(key), private=True, force=force)
    _write(pem, _cert_pem(cert), private=False, force=force)
    return TlsFiles(str(folder / "ca.pem"), str(pem), str(kp))


def rotate_ca(folder: str | Path, revoked: frozenset[str] = frozenset(), *, days: int = 365) -> dict:
    """A new CA for the swarm in ``folder``, and a new certificate from it for every identity that has one there
    and is not ``revoked``; the old CA stays as ``ca-previous.pem`` and ``ca-bundle.pem`` holds both, for the
    peers to trust while they move over (docs/security.md#rotation). Returns {"reissued": [...], "dropped": [...],
    "bundle": path}."""
    folder = Path(folder)
    old_cert, _ = _load_ca(folder)
    swarm = ca_swarm(old_cert)
    rows = [r for r in list_certificates(folder) if r["file"] not in ("ca.pem", "ca-previous.pem", "ca-bundle.pem")]
    idents = [(r["file"], parse_common_name(r["name"])) for r in rows]
    idents = [(f, i) for f, i in idents if i is not None and i.swarm == swarm]
    old_pem = (folder / "ca.pem").read_bytes()
    init_ca(folder, swarm, force=True)
    (folder / "ca-previous.pem").write_bytes(old_pem)
    (folder / "ca-bundle.pem").write_bytes((folder / "ca.pem").read_bytes() + old_pem)
    out: dict = {"reissued": [], "dropped": [], "bundle": str(folder / "ca-bundle.pem")}
    for f, ident in idents:
        if ident.common_name in revoked:
            for suffix in (".pem", ".key"):  # its old certificate must not be mistaken for a current one
                (folder / f).with_suffix(suffix).unlink(missing_ok=True)
            out["dropped"].append(ident.common_name)
            continue
        issue(folder, ident.role, "" if ident.role == "sim" else ident.name, days=days, force=True)
        out["reissued"].append(ident.common_name)
    return out


def run_pki(run_dir: str | Path, swarm: str, vehicles, operator: str, ca_folder: str | Path | None = None,
            *, days: int = 30) -> dict[str, TlsFiles]:
    """What one launch host needs (``swarmd launch``), in ``run_dir``: its vehicles', its operator's and its
    simulator's certificates, from the CA in ``ca_folder`` (hosts of one swarm share it), or from a throwaway
    CA made in ``run_dir`` for this run."""
    run_dir = Path(run_dir)
    if ca_folder is None:
        init_ca(run_dir, swarm, days=days, force=True)
        ca_folder = run_dir
    check_ca(ca_folder, swarm)
    out = {f"vehicle-{k}": issue(ca_folder, "vehicle", str(k), days=days, force=True, into=run_dir) for k in vehicles}
    out["operator"] = issue(ca_folder, "operator", operator, days=days, force=True, into=run_dir)
    out["sim"] = issue(ca_folder, "sim", days=days, force=True, into=run_dir)
    return out


def list_certificates(folder: str | Path) -> list[dict]:
    """Every certificate in ``folder``: file, common name, end of validity, expired or not."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    rows = []
    now = _now()
    for p in sorted(Path(folder).glob("*.pem")):
        try:
            c = x509.load_pem_x509_certificate(p.read_bytes())
        except ValueError:
            continue
        cn = c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        rows.append({"file": p.name, "name": str(cn[0].value) if cn else "", "expired": now > c.not_valid_after_utc,
                     "until": f"{c.not_valid_after_utc:%Y-%m-%d}"})
    if not rows:
        raise PkiError(f"{folder}: no certificates (swarmd keys init --swarm NAME --dir {folder})")
    return rows


# --- checking them --------------------------------------------------------------------------------
def check(files: TlsFiles, swarm: str, *, now: dt.datetime | None = None) -> Identity:
    """The identity these files give on ``swarm``, or PkiError naming the file and why not: missing, not PEM,
    expired or not yet valid, not issued by this CA, for another swarm, or a key that is not the certificate's."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import NameOID

    now = now or _now()
    loaded = {}
    for what, path in (("CA certificate", files.ca_cert), ("certificate", files.cert), ("key", files.key)):
        p = Path(path)
        if not p.is_file():
            raise PkiError(f"{p}: no such file (the {what})")
        data = p.read_bytes()
        try:
            loaded[what] = (serialization.load_pem_private_key(data, password=None) if what == "key"
                            else x509.load_pem_x509_certificates(data) if what == "CA certificate"
                            else x509.load_pem_x509_certificate(data))
        except (ValueError, TypeError):
            raise PkiError(f"{p}: not a PEM {'private key' if what == 'key' else 'certificate'}") from None
    # the CA file may hold two CAs while the swarm moves to a new one (swarmd keys rotate: ca-bundle.pem)
    cas, cert, key = loaded["CA certificate"], loaded["certificate"], loaded["key"]
    for what, path, c in [*(("CA certificate", files.ca_cert, ca) for ca in cas), ("certificate", files.cert, cert)]:
        if now < c.not_valid_before_utc:
            raise PkiError(f"{path}: the {what} is not valid before {c.not_valid_before_utc:%Y-%m-%d %H:%M} UTC")
        if now > c.not_valid_after_utc:
            raise PkiError(f"{path}: the {what} expired on {c.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    for ca in cas:
        ca_of = ca_swarm(ca)
        if ca_of != swarm:
            raise PkiError(f"{files.ca_cert}: this CA is swarm {ca_of!r}'s, not {swarm!r}'s")
    from cryptography.exceptions import InvalidSignature

    issued = False
    for ca in cas:
        try:
            cert.verify_directly_issued_by(ca)
            issued = True
        except (InvalidSignature, ValueError, TypeError):
            pass
    if not issued:
        raise PkiError(f"{files.cert}: not issued by the CA in {files.ca_cert}")
    if cert.public_key().public_numbers() != key.public_key().public_numbers():
        raise PkiError(f"{files.key}: not the key of {files.cert}")
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    ident = parse_common_name(str(cn[0].value)) if cn else None
    if ident is None:
        raise PkiError(f"{files.cert}: common name {cn[0].value if cn else ''!r} is not a swarmd identity")
    if ident.swarm != swarm:
        raise PkiError(f"{files.cert}: issued for swarm {ident.swarm!r}, not {swarm!r}")
    return ident


# --- what Zenoh runs with -------------------------------------------------------------------------
def tls_json(files: TlsFiles) -> dict:
    """``transport/link/tls``: this CA only, mutual TLS. Names are not checked against the address (a drone's
    address changes with the network); who a peer is comes from its certificate's name, which the ACL uses."""
    return {"root_ca_certificate": files.ca_cert, "listen_private_key": files.key, "listen_certificate": files.cert,
            "enable_mtls": True, "connect_private_key": files.key, "connect_certificate": files.cert,
            "verify_name_on_connect": False}


_DECLARATIONS = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query",
                 "declare_queryable", "reply"]


def acl_json(swarm: str, max_vehicle_id: int = MAX_VEHICLE_ID, revoked: frozenset[str] = frozenset()) -> dict:
    """``access_control``, deny by default, judged on what this peer receives from each certificate name.
    ``revoked`` names (transport.revocation) get no policy: nothing they put is delivered here."""
    check_swarm(swarm)
    root = f"swarmd/{swarm}"
    put = ["put", "delete"]
    rules = [
        {"id": "send", "messages": put + ["liveliness_token"], "flows": ["egress"], "permission": "allow",
         "key_exprs": [f"{root}/**"]},
        {"id": "declare", "messages": _DECLARATIONS, "flows": ["ingress", "egress"], "permission": "allow",
         "key_exprs": [f"{root}/**"]},
        {"id": "addressed", "messages": put, "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{root}/{s}/*" for s in VEHICLE_ADDRESSED_STREAMS]},
        {"id": "operator", "messages": put, "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{root}/{s}/*" for s in OPERATOR_STREAMS]},
        {"id": "sim", "messages": put, "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{root}/{s}/*" for s in SIM_STREAMS]},
    ]
    # every link is TLS with a certificate of this CA (mTLS): what anyone may send and declare is judged by the
    # link's protocol, so that a peer not named here (another host's operator) still receives; what each may put
    # into this peer is judged by its certificate's name
    subjects = [{"id": "swarm", "link_protocols": ["tls"]},
                {"id": "operators", "cert_common_names": []}]
    policies = [{"rules": ["send", "declare"], "subjects": ["swarm"]}]
    if common_name(swarm, "sim") not in revoked:
        subjects.append({"id": "simulator", "cert_common_names": [common_name(swarm, "sim")]})
        policies.append({"rules": ["sim"], "subjects": ["simulator"]})
    for k in range(1, max_vehicle_id + 1):
        if common_name(swarm, "vehicle", str(k)) in revoked:
            continue
        rules.append({"id": f"own-{k}", "messages": put + ["liveliness_token"], "flows": ["ingress"],
                      "permission": "allow", "key_exprs": [f"{root}/{s}/{k}" for s in VEHICLE_OWN_STREAMS]})
        subjects.append({"id": f"vehicle-{k}", "cert_common_names": [common_name(swarm, "vehicle", str(k))]})
        policies.append({"rules": ["addressed", f"own-{k}"], "subjects": [f"vehicle-{k}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def acl_with_operators(swarm: str, operators: tuple[str, ...], max_vehicle_id: int = MAX_VEHICLE_ID,
                       revoked: frozenset[str] = frozenset()) -> dict:
    """The ACL with the operators who may put missions and commands, by name (``swarmd keys issue --operator``)."""
    acl = acl_json(swarm, max_vehicle_id, revoked)
    ops = next(s for s in acl["subjects"] if s["id"] == "operators")
    operators = tuple(o for o in operators if common_name(swarm, "operator", o) not in revoked)
    if operators:
        ops["cert_common_names"] = [common_name(swarm, "operator", o) for o in operators]
        acl["policies"].append({"rules": ["operator"], "subjects": ["operators"]})
    else:
        acl["subjects"].remove(ops)
    return acl


def session_security(files: TlsFiles | None, swarm: str, role: str, name: str | None = None,
                     operators: tuple[str, ...] = (), revoked: frozenset[str] = frozenset()
                     ) -> tuple[TlsFiles | None, str]:
    """What a process of ``role`` (and ``name``, if given) runs its Zenoh session with: its checked TLS files and
    the ACL it enforces (JSON), or (None, "") without TLS. PkiError: the files are not usable, or are another
    identity's (a daemon never starts half-secured, or as someone else)."""
    import json

    if files is None:
        return None, ""
    ident = check(files, swarm)
    if ident.role != role or (name is not None and ident.name != name):
        want = common_name(swarm, role, name) if name is not None else f"an {role}'s" if role[0] in "aeiou" \
            else f"a {role}'s"
        raise PkiError(f"{files.cert}: this is {ident.common_name}'s certificate, not {want}")
    if ident.common_name in revoked:
        raise PkiError(f"{files.cert}: {ident.common_name} is revoked (the deny list): it may not join the swarm")
    return files, json.dumps(acl_with_operators(swarm, operators, revoked=revoked))
