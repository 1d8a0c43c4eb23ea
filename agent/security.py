"""Whether a mission or a command may be acted on (docs/security.md): the daemon's use of the operator
signatures in ``transport.signing``, with the replay state kept across restarts."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from agent.config import SecuritySection
from transport.counters import RejectCounter
from transport.signing import SigningKeyError, Verifier, load_public_key, load_replay_state, save_replay_state

log = logging.getLogger("swarmd.security")


def default_state_path(swarm: str, vehicle_id: int) -> Path:
    base = os.environ.get("STATE_DIRECTORY") or str(Path.home() / ".local" / "state" / "swarmd")
    return Path(base.split(":")[0]) / f"replay-{swarm}-{vehicle_id}.json"


def operator_public_keys(cfg: SecuritySection) -> dict:
    """Operator name (the key file's stem) -> Ed25519 public key; ValueError in one line naming the file."""
    keys = {}
    for path in cfg.operator_keys:
        try:
            keys[Path(path).stem] = load_public_key(path)
        except SigningKeyError as e:
            raise ValueError(f"security.operator_keys: {e}") from None
    return keys


def deny_list(cfg: SecuritySection, swarm: str):
    """The swarm's deny list (transport.revocation.DenyList), checked against the operators' keys, or None.
    RevocationError (a ValueError, one line naming the file) if it is not signed by one of them."""
    if not cfg.revoked:
        return None
    from transport import revocation

    dl = revocation.load(cfg.revoked, swarm, operator_public_keys(cfg))
    if dl.names:
        log.info("revoked (%s, sequence %d, signed by %s): %s", cfg.revoked, dl.seq, dl.operator, ", ".join(dl.names))
    return dl


class Authority:
    """``admit(rec, now_s)`` is None when ``rec`` may be acted on, else why not (counted and logged). With no
    operator keys configured every record is admitted: the swarm is not authenticated (said once at start)."""

    def __init__(self, cfg: SecuritySection, swarm: str, vehicle_id: int, *, save=save_replay_state) -> None:
        self.rejected = RejectCounter(f"vehicle {vehicle_id} operator records", log)
        self._save = save
        self.verifier: Verifier | None = None
        self.state_path: Path | None = None
        if not cfg.operator_keys:
            return
        keys = operator_public_keys(cfg)
        self.state_path = Path(cfg.replay_state) if cfg.replay_state else default_state_path(swarm, vehicle_id)
        self.verifier = Verifier(keys, window_s=cfg.window_s, last_seq=load_replay_state(self.state_path))

    @property
    def secured(self) -> bool:
        return self.verifier is not None

    def admit(self, rec, now_s: float) -> str | None:
        if self.verifier is None:
            return None
        why = self.verifier.check(rec, now_s)
        if why is None:
            try:
                self._save(self.state_path, self.verifier.last_seq)
            except OSError as e:  # acting on it is still right; the next restart may accept a replay of it
                log.warning("cannot keep the replay state in %s: %s", self.state_path, e)
            return None
        self.rejected.add(why.split(":", 1)[0], now_s, why)
        return why


class DenyListInbox:
    """Deny lists pushed over the swarm (``swarmd command deny-list``; docs/security.md#pushed), sans-I/O. A
    valid list newer than the one held waits in ``pending``; the daemon writes it to its ``[security] revoked``
    file and reloads, as a SIGHUP would. Older lists never un-revoke anyone, and lists that are not an operator's
    (or that revoke this vehicle itself) are counted in ``rejected`` and logged."""

    def __init__(self, cfg: SecuritySection, swarm: str, vehicle_id: int, rejected: RejectCounter) -> None:
        from transport.pki import common_name

        self.swarm = swarm
        self.own_name = common_name(swarm, "vehicle", str(vehicle_id))
        self.operators = operator_public_keys(cfg)
        self.held = deny_list(cfg, swarm)  # the file's, checked at start as the transport's was
        self.pending = None
        self.rejected = rejected

    @property
    def newest(self):
        return self.pending if self.pending is not None else self.held

    def offer(self, payload: bytes, now_s: float) -> str | None:
        """What the daemon acknowledges in its status ("deny-list SEQ from OPERATOR": a list it holds or took
        now), or None: refused (counted and logged), or older than the one held."""
        from transport import revocation

        try:
            dl = revocation.pushed(payload, self.swarm, self.operators, self.own_name)
        except revocation.RevocationError as e:
            self.rejected.add("deny list", now_s, str(e))
            return None
        have = self.newest
        if have is not None and dl.seq <= have.seq:
            if dl.seq == have.seq and set(dl.names) != set(have.names):
                self.rejected.add("deny list", now_s, f"pushed deny list {dl.seq}: that sequence number is "
                                                      "already another list's")
                return None
            if dl.seq < have.seq:
                return None  # a repeat of an older push: the newer list stands
        else:
            self.pending = dl
        return f"deny-list {dl.seq} from {dl.operator}"

    def take(self):
        """The list to write and reload with, once. ``held`` becomes it when the daemon has written it
        (``written``); a list that could not be written is not held, so the next push of it is taken again."""
        dl, self.pending = self.pending, None
        return dl

    def written(self, dl) -> None:
        self.held = dl
