"""The versioned msgpack wire schema, one place for every message swarmd sends.

Every payload is a msgpack array ``[version, type, body]`` with ``body`` a map of short
keys. ``decode`` enforces limits (size, shapes, finite values, ranges, and that the
vehicle id in the payload equals the id in the key) and raises :class:`WireError` with a
``kind`` the receiver counts; nothing malformed gets past it.

hd: the ids the sender hears; al: its height above its own take-off ground (m).

| type | body keys | stream |
|---|---|---|
| beacon | id, seq, t (swarm s), p (3 f, swarm NED m), v (3 f, m/s), mode; hd, al (optional) | 20 Hz beacon |
| emb | id, round, layer, seq, t, h (F float32 as bytes) | GATP embeddings |
| status | id, seq, t, state, info (small map) | health, telemetry |
| ping / pong | id, seq, t, to; pong adds ts (ping's t), tr (receiver time) | clock offset, keyed `ping/<to>` |
| mission | mid, seq, t, task, goals (G x 2 f), alt, limit, params; from, sig (optional) | retrievable by late joiners |
| cmd | id (target, -1 all), seq, t, cmd (hold/land/estop), from; sig (optional) | commands |

``from`` and ``sig`` on missions and commands are the operator and its Ed25519 signature (transport/signing.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgpack
import numpy as np

WIRE_VERSION = 1
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_FEATURES = 1024
MAX_GOALS = 2000
MAX_STR = 64
MAX_INFO_ITEMS = 32
MAX_ID = 65535
MAX_SIG_BYTES = 128
# clear: the target vehicle is known to be down (addressed to every daemon, about the target: docs/design.md §9)
COMMANDS = ("hold", "land", "estop", "clear")


class WireError(ValueError):
    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


@dataclass(frozen=True)
class Beacon:
    vehicle_id: int
    seq: int
    stamp_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    mode: int
    heard: tuple[int, ...] = ()  # the vehicles whose beacons the sender hears now (docs/design.md §9, silence)
    # the sender's height above its own estimated take-off ground (None: not sent): coverage is judged in 3-D on
    # it (docs/design.md §6); p's z carries the estimate's take-off bias, this does not
    alt_m: float | None = None


MAX_HEARD = 256
MAX_ALT_M = 10000.0


@dataclass(frozen=True)
class Embedding:
    vehicle_id: int
    round_id: int
    layer: int
    seq: int
    stamp_s: float
    h: np.ndarray = field(compare=False)


@dataclass(frozen=True)
class Status:
    vehicle_id: int
    seq: int
    stamp_s: float
    state: str
    info: dict


@dataclass(frozen=True)
class Ping:
    vehicle_id: int
    seq: int
    stamp_s: float
    target_id: int


@dataclass(frozen=True)
class Pong:
    vehicle_id: int
    seq: int
    stamp_s: float
    target_id: int
    ping_stamp_s: float
    received_s: float


@dataclass(frozen=True)
class Mission:
    mission_id: str
    seq: int
    stamp_s: float
    task: str
    goals_ne_m: np.ndarray = field(compare=False)
    altitude_m: float = 2.0
    time_limit_s: float = 120.0
    params: dict = field(default_factory=dict)
    sender: str = ""  # the operator who signed it (transport/signing.py); "" unsigned
    sig: bytes = b""


@dataclass(frozen=True)
class Command:
    target_id: int  # -1: every vehicle
    seq: int
    stamp_s: float
    command: str
    sender: str
    sig: bytes = b""  # the sender's Ed25519 signature (transport/signing.py); b"" unsigned


@dataclass(frozen=True)
class Debug:
    """What a daemon shows a viewer (docs/viewing.md), a few times a second after its control tick: the subgoal it
    flies, the NMPC's predicted positions over its horizon, and the neighbours its last planner round used."""

    vehicle_id: int
    seq: int
    stamp_s: float
    subgoal_ne_m: tuple[float, float] | None
    path_ned_m: np.ndarray = field(compare=False)  # (k, 3), k <= MAX_PATH; empty when no plan
    neighbours: tuple[int, ...] = ()
    nmpc_ms: float = -1.0  # the last NMPC solve's time; -1: none


MAX_PATH = 64  # predicted positions in a Debug record (the NMPC's horizon is 10-40 nodes)


TYPES = {Beacon: "beacon", Embedding: "emb", Status: "status", Ping: "ping", Pong: "pong", Mission: "mission",
         Command: "cmd", Debug: "debug"}


def _pack(type_name: str, body: dict) -> bytes:
    return msgpack.packb([WIRE_VERSION, type_name, body], use_bin_type=True)


def encode(rec) -> bytes:
    if isinstance(rec, Beacon):
        body = {"id": rec.vehicle_id, "seq": rec.seq, "t": rec.stamp_s, "p": list(map(float, rec.pos_ned_m)),
                "v": list(map(float, rec.vel_ned_mps)), "mode": rec.mode}
        if rec.heard:
            body["hd"] = list(map(int, rec.heard))
        if rec.alt_m is not None:
            body["al"] = float(rec.alt_m)
    elif isinstance(rec, Embedding):
        body = {"id": rec.vehicle_id, "round": rec.round_id, "layer": rec.layer, "seq": rec.seq, "t": rec.stamp_s,
                "h": np.ascontiguousarray(rec.h, dtype="<f4").tobytes()}
    elif isinstance(rec, Status):
        body = {"id": rec.vehicle_id, "seq": rec.seq, "t": rec.stamp_s, "state": rec.state, "info": rec.info}
    elif isinstance(rec, Ping):
        body = {"id": rec.vehicle_id, "seq": rec.seq, "t": rec.stamp_s, "to": rec.target_id}
    elif isinstance(rec, Pong):
        body = {"id": rec.vehicle_id, "seq": rec.seq, "t": rec.stamp_s, "to": rec.target_id,
                "ts": rec.ping_stamp_s, "tr": rec.received_s}
    elif isinstance(rec, Mission):
        body = {"mid": rec.mission_id, "seq": rec.seq, "t": rec.stamp_s, "task": rec.task,
                "goals": np.asarray(rec.goals_ne_m, dtype=float).tolist(), "alt": rec.altitude_m,
                "limit": rec.time_limit_s, "params": rec.params}
        if rec.sender or rec.sig:
            body |= {"from": rec.sender, "sig": bytes(rec.sig)}
    elif isinstance(rec, Command):
        body = {"id": rec.target_id, "seq": rec.seq, "t": rec.stamp_s, "cmd": rec.command, "from": rec.sender}
        if rec.sig:
            body["sig"] = bytes(rec.sig)
    elif isinstance(rec, Debug):
        body = {"id": rec.vehicle_id, "seq": rec.seq, "t": rec.stamp_s,
                "path": np.ascontiguousarray(rec.path_ned_m, dtype="<f4").reshape(-1).tobytes(),
                "nb": list(map(int, rec.neighbours)), "ms": float(rec.nmpc_ms)}
        if rec.subgoal_ne_m is not None:
            body["sg"] = [float(rec.subgoal_ne_m[0]), float(rec.subgoal_ne_m[1])]
    else:
        raise TypeError(f"not a wire record: {type(rec).__name__}")
    data = _pack(TYPES[type(rec)], body)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError("size", f"{len(data)} bytes > {MAX_PAYLOAD_BYTES}")
    return data


# --- decoding -------------------------------------------------------------------------
def _get(body: dict, key: str, kind):
    if key not in body:
        raise WireError("malformed", f"missing field {key!r}")
    v = body[key]
    if kind is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise WireError("malformed", f"{key!r} must be a number")
        v = float(v)
        if not math.isfinite(v):
            raise WireError("non_finite", f"{key!r} is not finite")
        return v
    if kind is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise WireError("malformed", f"{key!r} must be an integer")
        if not -(2 ** 62) < v < 2 ** 62:
            raise WireError("range", f"{key!r} out of range")
        return v
    if kind is str:
        if not isinstance(v, str) or len(v) > MAX_STR:
            raise WireError("malformed", f"{key!r} must be a string of at most {MAX_STR} characters")
        return v
    raise AssertionError(kind)


def _vec3(body: dict, key: str) -> tuple[float, float, float]:
    v = body.get(key)
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise WireError("shape", f"{key!r} must be 3 numbers")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise WireError("malformed", f"{key!r} must hold numbers")
        if not math.isfinite(x):
            raise WireError("non_finite", f"{key!r} is not finite")
        out.append(float(x))
    return out[0], out[1], out[2]


def _vid(body: dict, key: str = "id", allow_all: bool = False) -> int:
    v = _get(body, key, int)
    if not (0 <= v <= MAX_ID or (allow_all and v == -1)):
        raise WireError("range", f"{key!r} {v} is not a vehicle id")
    return v


def _small_map(body: dict, key: str) -> dict:
    v = body.get(key, {})
    if not isinstance(v, dict) or len(v) > MAX_INFO_ITEMS:
        raise WireError("malformed", f"{key!r} must be a map of at most {MAX_INFO_ITEMS} items")
    for k, x in v.items():
        if not isinstance(k, str) or len(k) > MAX_STR:
            raise WireError("malformed", f"{key!r} keys must be short strings")
        if isinstance(x, float) and not math.isfinite(x):
            raise WireError("non_finite", f"{key!r}[{k!r}] is not finite")
        if not isinstance(x, (bool, int, float, str)) or (isinstance(x, str) and len(x) > MAX_STR):
            raise WireError("malformed", f"{key!r}[{k!r}] must be a scalar")
    return v


def decode(data: bytes, *, expected: type | None = None, key_id: int | str | None = None):
    """Decode one payload; ``key_id`` is the id taken from the key expression, checked against the body."""
    if not isinstance(data, (bytes, bytearray, memoryview)) or len(data) > MAX_PAYLOAD_BYTES:
        raise WireError("size", "payload too large or not bytes")
    try:
        msg = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD_BYTES,
                              max_str_len=MAX_PAYLOAD_BYTES, max_array_len=4 * MAX_GOALS, max_map_len=256)
    except Exception as e:  # msgpack raises many types on garbage
        raise WireError("malformed", f"not msgpack ({e.__class__.__name__})") from None
    if not isinstance(msg, list) or len(msg) != 3 or not isinstance(msg[2], dict):
        raise WireError("malformed", "expected [version, type, body]")
    version, type_name, body = msg
    if version != WIRE_VERSION:
        raise WireError("version", f"wire version {version!r}, this swarmd speaks {WIRE_VERSION}")
    decoders = {"beacon": _beacon, "emb": _embedding, "status": _status, "ping": _ping, "pong": _pong,
                "mission": _mission, "cmd": _command, "debug": _debug}
    if type_name not in decoders:
        raise WireError("type", f"unknown message type {type_name!r}")
    if expected is not None and TYPES[expected] != type_name:
        raise WireError("type", f"expected {TYPES[expected]!r}, got {type_name!r}")
    rec = decoders[type_name](body)
    if key_id is not None:
        rid = rec.mission_id if isinstance(rec, Mission) else (
            rec.target_id if isinstance(rec, Command) else rec.vehicle_id)
        if str(rid) != str(key_id):
            raise WireError("id_mismatch", f"payload id {rid} but key id {key_id}")
    return rec


def _beacon(b: dict) -> Beacon:
    mode = _get(b, "mode", int)
    if not 0 <= mode <= 255:
        raise WireError("range", "mode out of range")
    heard = b.get("hd", [])
    if not isinstance(heard, list) or len(heard) > MAX_HEARD:
        raise WireError("shape", f"'hd' must be a list of at most {MAX_HEARD} vehicle ids")
    if any(isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_ID for v in heard):
        raise WireError("range", "'hd' must hold vehicle ids")
    alt_m = _get(b, "al", float) if "al" in b else None
    if alt_m is not None and not -MAX_ALT_M <= alt_m <= MAX_ALT_M:
        raise WireError("range", f"'al' {alt_m} m out of range")
    return Beacon(_vid(b), _get(b, "seq", int), _get(b, "t", float), _vec3(b, "p"), _vec3(b, "v"), mode,
                  tuple(heard), alt_m)


def _embedding(b: dict) -> Embedding:
    raw = b.get("h")
    if not isinstance(raw, bytes) or len(raw) % 4 or not 0 < len(raw) // 4 <= MAX_FEATURES:
        raise WireError("shape", f"'h' must be 1..{MAX_FEATURES} float32 values")
    h = np.frombuffer(raw, dtype="<f4").astype(np.float32)
    if not np.all(np.isfinite(h)):
        raise WireError("non_finite", "'h' holds non-finite values")
    layer = _get(b, "layer", int)
    if not 0 <= layer < 16:
        raise WireError("range", "layer out of range")
    return Embedding(_vid(b), _get(b, "round", int), layer, _get(b, "seq", int), _get(b, "t", float), h)


def _debug(b: dict) -> Debug:
    raw = b.get("path")
    if not isinstance(raw, bytes) or len(raw) % 12 or len(raw) // 12 > MAX_PATH:
        raise WireError("shape", f"'path' must be 0..{MAX_PATH} float32 (north, east, down) triples")
    path = np.frombuffer(raw, dtype="<f4").astype(float).reshape(-1, 3)
    if not np.all(np.isfinite(path)):
        raise WireError("non_finite", "'path' holds non-finite values")
    nb = b.get("nb")
    if not isinstance(nb, list) or len(nb) > MAX_PATH or \
            not all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= MAX_ID for x in nb):
        raise WireError("malformed", f"'nb' must be at most {MAX_PATH} vehicle ids")
    sg = None
    if "sg" in b:
        v = b["sg"]
        if not isinstance(v, list) or len(v) != 2:
            raise WireError("shape", "'sg' must be 2 numbers")
        sg = _vec3({"sg": [*v, 0.0]}, "sg")[:2]
    ms = _get(b, "ms", float)
    if not -1.0 <= ms <= 1e5:
        raise WireError("range", "'ms' out of range")
    return Debug(_vid(b), _get(b, "seq", int), _get(b, "t", float), sg, path, tuple(nb), ms)


def _status(b: dict) -> Status:
    return Status(_vid(b), _get(b, "seq", int), _get(b, "t", float), _get(b, "state", str), _small_map(b, "info"))


def _ping(b: dict) -> Ping:
    return Ping(_vid(b), _get(b, "seq", int), _get(b, "t", float), _vid(b, "to"))


def _pong(b: dict) -> Pong:
    return Pong(_vid(b), _get(b, "seq", int), _get(b, "t", float), _vid(b, "to"), _get(b, "ts", float),
                _get(b, "tr", float))


def _mission(b: dict) -> Mission:
    goals = b.get("goals")
    if not isinstance(goals, list) or not 0 < len(goals) <= MAX_GOALS:
        raise WireError("shape", f"'goals' must be 1..{MAX_GOALS} points")
    try:
        g = np.array(goals, dtype=float)
    except (TypeError, ValueError):
        raise WireError("malformed", "'goals' must be (north, east) pairs") from None
    if g.shape != (len(goals), 2):
        raise WireError("shape", "'goals' must be (north, east) pairs")
    if not np.all(np.isfinite(g)):
        raise WireError("non_finite", "'goals' holds non-finite values")
    return Mission(_get(b, "mid", str), _get(b, "seq", int), _get(b, "t", float), _get(b, "task", str), g,
                   _get(b, "alt", float), _get(b, "limit", float), _small_map(b, "params"),
                   _get(b, "from", str) if "from" in b else "", _sig(b))


def _command(b: dict) -> Command:
    cmd = _get(b, "cmd", str)
    if cmd not in COMMANDS:
        raise WireError("range", f"unknown command {cmd!r} (known: {', '.join(COMMANDS)})")
    return Command(_vid(b, allow_all=True), _get(b, "seq", int), _get(b, "t", float), cmd, _get(b, "from", str),
                   _sig(b))


def _sig(b: dict) -> bytes:
    v = b.get("sig", b"")
    if not isinstance(v, bytes) or len(v) > MAX_SIG_BYTES:
        raise WireError("malformed", f"'sig' must be at most {MAX_SIG_BYTES} bytes")
    return v
