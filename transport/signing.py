"""Operator signatures on missions and commands (docs/security.md), sans-I/O.

An operator holds an Ed25519 key; the daemons hold the operators' public keys. A mission or a command
carries the operator's name (``sender``) and an Ed25519 signature over its canonical bytes (every field
but the signature, msgpack, in a fixed order), so a process that can reach the swarm's Zenoh but holds
no operator key cannot estop, land or re-task it. The cryptography is the ``cryptography`` library's;
nothing here is hand-written crypto.

:class:`Verifier` is the daemon's side: a known operator, a valid signature, a sequence number above the
last one accepted from that operator (persisted by the caller, so a restart does not reopen replays),
and a stamp within ``window_s`` of the daemon's swarm clock. Commands that reduce risk (hold, land,
estop) from a valid operator are accepted outside the window (a drone whose clock is off must still
obey ``land``), but never twice.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import msgpack

from transport.wire import Command, Mission

RISK_REDUCING = ("hold", "land", "estop")
DEFAULT_WINDOW_S = 30.0


class SigningKeyError(ValueError):
    """A key file that cannot be used; the message names the file and the reason."""


def signing_bytes(rec) -> bytes:
    """The bytes an operator signs: the record's type and every field but ``sig``, in declaration order."""
    if not isinstance(rec, (Mission, Command)):
        raise TypeError(f"only missions and commands are signed, not {type(rec).__name__}")
    fields = []
    for f in dataclasses.fields(rec):
        if f.name == "sig":
            continue
        v = getattr(rec, f.name)
        if hasattr(v, "tolist"):
            v = v.tolist()
        fields.append([f.name, v])
    return msgpack.packb([type(rec).__name__, fields], use_bin_type=True)


def load_private_key(path: str | Path):
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    try:
        key = serialization.load_pem_private_key(Path(path).read_bytes(), password=None)
    except FileNotFoundError:
        raise SigningKeyError(f"{path}: no such key file") from None
    except (ValueError, TypeError) as e:
        raise SigningKeyError(f"{path}: not a PEM private key ({e})") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise SigningKeyError(f"{path}: not an Ed25519 key")
    return key


def load_public_key(path: str | Path):
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    try:
        key = serialization.load_pem_public_key(Path(path).read_bytes())
    except FileNotFoundError:
        raise SigningKeyError(f"{path}: no such key file") from None
    except (ValueError, TypeError) as e:
        raise SigningKeyError(f"{path}: not a PEM public key ({e})") from None
    if not isinstance(key, Ed25519PublicKey):
        raise SigningKeyError(f"{path}: not an Ed25519 key")
    return key


def write_operator_key(directory: str | Path, name: str, *, force: bool = False) -> tuple[Path, Path]:
    """A new operator key pair: ``<name>.key`` (0600) and ``<name>.pub``; refuses to overwrite unless forced."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    if not name or len(name) > 32 or not all(c.isalnum() or c in "-_." for c in name):
        raise SigningKeyError(f"operator name {name!r}: 1-32 letters, digits, '-', '_' or '.'")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    priv, pub = d / f"{name}.key", d / f"{name}.pub"
    for p in (priv, pub):
        if p.exists() and not force:
            raise SigningKeyError(f"{p}: exists; pass --force to replace it")
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    fd = os.open(priv, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    os.chmod(priv, 0o600)
    pub.write_bytes(key.public_key().public_bytes(serialization.Encoding.PEM,
                                                  serialization.PublicFormat.SubjectPublicKeyInfo))
    return priv, pub


class Signer:
    """The operator's side: signs missions and commands under its name."""

    def __init__(self, name: str, private_key) -> None:
        self.name = name
        self._key = private_key

    @classmethod
    def from_file(cls, path: str | Path) -> Signer:
        return cls(Path(path).stem, load_private_key(path))

    def sign_bytes(self, data: bytes) -> bytes:
        """An Ed25519 signature over ``data`` (the deny list's canonical bytes: transport.revocation)."""
        return self._key.sign(data)

    def sign(self, rec):
        rec = dataclasses.replace(rec, sender=self.name, sig=b"")
        return dataclasses.replace(rec, sig=self._key.sign(signing_bytes(rec)))


class Verifier:
    """The daemon's side. ``operators``: name -> public key; ``last_seq``: name -> the last sequence number
    accepted (the caller persists :attr:`last_seq` after every accepted record)."""

    def __init__(self, operators: dict, *, window_s: float = DEFAULT_WINDOW_S, last_seq: dict | None = None) -> None:
        self.operators = dict(operators)
        self.window_s = window_s
        self.last_seq: dict[str, int] = dict(last_seq or {})
        self.rejected: dict[str, int] = {}

    def check(self, rec, now_s: float) -> str | None:
        """None if ``rec`` may be acted on (and its sequence number is then recorded), else why not."""
        why = self._why(rec, now_s)
        if why is None:
            self.last_seq[rec.sender] = rec.seq
        else:
            kind = why.split(":", 1)[0]
            self.rejected[kind] = self.rejected.get(kind, 0) + 1
        return why

    def _why(self, rec, now_s: float) -> str | None:
        from cryptography.exceptions import InvalidSignature

        key = self.operators.get(rec.sender)
        if key is None:
            return f"unknown_operator: {rec.sender!r} is not an operator of this swarm"
        if not rec.sig:
            return f"unsigned: from {rec.sender!r}"
        try:
            key.verify(rec.sig, signing_bytes(rec))
        except InvalidSignature:
            return f"bad_signature: from {rec.sender!r}"
        if rec.seq <= self.last_seq.get(rec.sender, -1):
            return f"replay: sequence {rec.seq} from {rec.sender!r} is not above {self.last_seq[rec.sender]}"
        if isinstance(rec, Command) and rec.command in RISK_REDUCING:
            return None
        # a mission stays valid for its own time limit (daemons re-publish it for late joiners), a command not
        late_s = self.window_s + (rec.time_limit_s if isinstance(rec, Mission) else 0.0)
        if not -self.window_s <= now_s - rec.stamp_s <= late_s:
            return f"stale: stamped {rec.stamp_s - now_s:+.1f} s from now (window {self.window_s:g} s)"
        return None


def load_replay_state(path: str | Path) -> dict[str, int]:
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError):
        return {}
    return {str(k): int(v) for k, v in data.items() if isinstance(v, int)} if isinstance(data, dict) else {}


def save_replay_state(path: str | Path, last_seq: dict[str, int]) -> None:
    """Atomically: a crash mid-write must not reopen every replay."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(".tmp")
    tmp.write_text(json.dumps(last_seq))
    os.replace(tmp, p)
