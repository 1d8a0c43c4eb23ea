"""Revocation: a deny list of certificate names, signed by an operator, that every peer enforces (sans-I/O).

Zenoh's TLS has no revocation list: a certificate of the swarm's CA connects until it expires. So the swarm
keeps its own list (docs/security.md#revocation): ``swarmd keys revoke`` writes ``revoked.json`` with the
names revoked, a sequence number and the operator's Ed25519 signature over both. A daemon given it
(``[security] revoked``) checks the signature against its operator keys, then leaves the revoked names out of
its access-control list, so nothing a revoked identity puts (beacons, embeddings, liveliness, missions,
commands) is delivered to it, and drops whatever still arrives under a revoked vehicle's keys. A list that is
unsigned, altered, signed by an unknown operator or for another swarm is refused in one line: the daemon does
not start on it. What revocation does not do: a revoked certificate
still completes the TLS handshake and can read the swarm's traffic (Zenoh's ACL cannot exclude one name
from a rule that allows every TLS link, and the operators allowed to read are not listed by name). Rotating
the CA (``swarmd keys rotate``) ends that.
"""

from __future__ import annotations

import base64
import json
import os
from dataclasses import dataclass
from pathlib import Path

from transport.pki import check_swarm, parse_common_name

FORMAT = "swarmd-revoked-1"


class RevocationError(ValueError):
    """A deny list that cannot be used; the message names the file and the reason."""


@dataclass(frozen=True)
class DenyList:
    swarm: str
    seq: int  # grows with every list ``swarmd keys revoke`` writes
    names: tuple[str, ...]  # certificate common names (transport.pki.common_name)
    operator: str = ""
    sig: bytes = b""

    def signed_bytes(self) -> bytes:
        return json.dumps([FORMAT, self.swarm, self.seq, sorted(self.names), self.operator],
                          separators=(",", ":")).encode()

    @property
    def vehicle_ids(self) -> frozenset[int]:
        out = set()
        for n in self.names:
            ident = parse_common_name(n)
            if ident is not None and ident.role == "vehicle":
                out.add(int(ident.name))
        return frozenset(out)

    def to_json(self) -> str:
        return json.dumps({"format": FORMAT, "swarm": self.swarm, "seq": self.seq, "revoked": sorted(self.names),
                           "operator": self.operator, "sig": base64.b64encode(self.sig).decode()}, indent=1) + "\n"


def sign(swarm: str, names, seq: int, signer) -> DenyList:
    """``signer``: a transport.signing.Signer (its name and Ed25519 key)."""
    check_swarm(swarm)
    bad = [n for n in names if (parse_common_name(n) is None or not n.startswith(f"swarmd.{swarm}."))]
    if bad:
        raise RevocationError(f"{bad[0]!r} is not a certificate name of swarm {swarm!r}")
    unsigned = DenyList(swarm, int(seq), tuple(sorted(set(names))), signer.name)
    return DenyList(unsigned.swarm, unsigned.seq, unsigned.names, signer.name,
                    signer.sign_bytes(unsigned.signed_bytes()))


def parse(text: str, where: str = "deny list") -> DenyList:
    try:
        try:
            d = json.loads(text)
        except ValueError:
            raise ValueError(f"not a {FORMAT} file (not JSON)") from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} file")
        names = d["revoked"]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ValueError("'revoked' must be a list of certificate names")
        return DenyList(str(d["swarm"]), int(d["seq"]), tuple(names), str(d.get("operator", "")),
                        base64.b64decode(d.get("sig", ""), validate=True))
    except (ValueError, KeyError, TypeError) as e:
        raise RevocationError(f"{where}: {e}") from None


def verify(dl: DenyList, swarm: str, operators: dict, where: str = "deny list") -> DenyList:
    """The list if an operator in ``operators`` (name -> Ed25519 public key) signed it for ``swarm``."""
    from cryptography.exceptions import InvalidSignature

    if dl.swarm != swarm:
        raise RevocationError(f"{where}: for swarm {dl.swarm!r}, not {swarm!r}")
    key = operators.get(dl.operator)
    if key is None:
        raise RevocationError(f"{where}: signed by {dl.operator or 'nobody'!r}, not one of this vehicle's "
                              f"operator keys ({', '.join(sorted(operators)) or 'none configured'})")
    try:
        key.verify(dl.sig, dl.signed_bytes())
    except InvalidSignature:
        raise RevocationError(f"{where}: the signature does not verify (altered, or another key)") from None
    bad = [n for n in dl.names if parse_common_name(n) is None]
    if bad:
        raise RevocationError(f"{where}: {bad[0]!r} is not a swarmd certificate name")
    return dl


def load(path: str | Path, swarm: str, operators: dict) -> DenyList:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise RevocationError(f"{path}: {e.strerror or e}") from None
    return verify(parse(text, str(path)), swarm, operators, str(path))


def write(path: str | Path, dl: DenyList) -> None:
    """Atomically (a daemon may be reading it)."""
    p = Path(path)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(dl.to_json())
    os.replace(tmp, p)


def pushed(payload: bytes, swarm: str, operators: dict, own_name: str = "") -> DenyList:
    """A deny list pushed over the swarm (``swarmd command deny-list``: the file's own bytes on
    ``swarmd/<swarm>/revoked/*``), checked as a file would be. RevocationError, one line, when it is not valid,
    or when it revokes ``own_name`` (this peer's certificate): a daemon never acts on its own revocation in
    flight, which would take it off the swarm mid-air; its operator lands it and replaces its certificate."""
    try:
        text = payload.decode()
    except UnicodeDecodeError:
        raise RevocationError("pushed deny list: not UTF-8 text") from None
    dl = verify(parse(text, "pushed deny list"), swarm, operators, "pushed deny list")
    if own_name and own_name in dl.names:
        raise RevocationError(f"pushed deny list {dl.seq}: revokes this vehicle itself ({own_name}); not taken")
    return dl
