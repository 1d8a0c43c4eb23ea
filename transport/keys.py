"""Key expressions, one namespace per swarm: ``swarmd/<swarm>/<stream>/<id>``."""

from __future__ import annotations

import re

STREAMS = ("beacon", "emb", "status", "ping", "pong", "mission", "cmd", "alive", "truth", "debug", "revoked")
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


class KeyExprError(ValueError):
    pass


def check_swarm(swarm: str) -> str:
    if not _NAME.match(swarm):
        raise KeyExprError(f"swarm name {swarm!r} must be 1-32 letters, digits, '_' or '-'")
    return swarm


def key(swarm: str, stream: str, ident: int | str) -> str:
    if stream not in STREAMS:
        raise KeyExprError(f"unknown stream {stream!r}")
    return f"swarmd/{check_swarm(swarm)}/{stream}/{ident}"


def all_of(swarm: str, stream: str) -> str:
    return key(swarm, stream, "*")


def parse(key_expr: str) -> tuple[str, str, str]:
    """(swarm, stream, id) of a concrete key; raises on anything else."""
    parts = str(key_expr).split("/")
    if len(parts) != 4 or parts[0] != "swarmd" or parts[2] not in STREAMS or not parts[3]:
        raise KeyExprError(f"not a swarmd key: {key_expr!r}")
    return parts[1], parts[2], parts[3]
