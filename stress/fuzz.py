"""Fuzzing the three decoders an outsider can reach: the wire decoder, the flight link's MAVLink parser and
the simulator's MAVLink endpoint (docs/faults.md#fuzzing).

    python -m stress.fuzz --inputs 100000 --seed 1 [--targets wire,link,sim] [--out fuzz.json]

Every input is drawn from (seed, index) alone, so ``--only INDEX`` replays one. The inputs are
mostly well-formed frames with hostile contents (NaN, infinities, extremes, wrong ids, every message
type the receiver handles), then mutations of them (bit flips, a forged length with a recomputed
checksum, truncations, several frames in one datagram), then plain random bytes. For the wire decoder,
msgpack structures of the right shape with random values, and random bytes. A crash is any exception out
of the decoder, and for the simulator any handler error it caught. A rejection is counted by kind, as the
receiver counts it. After its inputs, the simulator must still hold a finite state.
Exit code 1 if anything crashed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field

import msgpack
import numpy as np

from flight.mavlink_io import mavlink

TARGETS = ("wire", "link", "sim")
SYSID = 1  # the vehicle every receiver is set up as

_SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 3.4e38, 1e-45, 1.0, -1.0)
# what each receiver handles (and a few it does not), so that most frames reach a handler
_LINK_TYPES = ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HEARTBEAT", "EXTENDED_SYS_STATE",
               "SYS_STATUS", "COMMAND_ACK", "PARAM_VALUE", "MESSAGE_INTERVAL", "STATUSTEXT", "TIMESYNC")
_SIM_TYPES = ("SET_ATTITUDE_TARGET", "COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "PARAM_REQUEST_READ",
              "PARAM_REQUEST_LIST", "PING", "HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "MANUAL_CONTROL")
_COMMANDS = (176, 400, 21, 22, 511, 512, 520, 84, 300, 0, 65535)  # set mode, arm, land, takeoff, intervals...
_WIRE_TYPES = ("beacon", "emb", "status", "ping", "pong", "mission", "cmd", "other")
_WIRE_KEYS = ("id", "seq", "t", "p", "v", "mode", "round", "layer", "h", "state", "info", "to", "ts", "tr", "mid",
              "task", "goals", "alt", "limit", "params", "cmd", "from", "hears", "sig", "key", "n")


def _cls(name: str):
    return getattr(mavlink, f"MAVLink_{name.lower()}_message")


def _value(rng: np.random.Generator, fmt: str, length: int):
    """A hostile value for one MAVLink field (struct format char, array length)."""
    def one():
        if fmt in "fd":
            if rng.random() < 0.4:
                return float(rng.choice(_SPECIAL_FLOATS))
            return float(rng.normal(0, 10 ** rng.integers(0, 7)))
        if fmt == "c" or fmt == "s":
            return bytes(rng.integers(0, 256, int(rng.integers(0, 20)), dtype=np.uint8))
        bits = {"b": 8, "B": 8, "h": 16, "H": 16, "i": 32, "I": 32, "q": 64, "Q": 64}.get(fmt, 8)
        signed = fmt.islower()
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        r = rng.random()
        if r < 0.3:
            picks = [lo, hi, 0, 1, SYSID, 191, 176, 400] if lo <= 400 <= hi else [lo, hi, 0, 1]
            return picks[int(rng.integers(len(picks)))]
        return int(rng.integers(lo, hi, endpoint=True, dtype=np.int64 if bits < 64 else np.uint64)) \
            if bits < 64 else int(rng.integers(0, 1 << 62))
    if length and fmt not in "cs":
        return [one() for _ in range(length)]
    return one()


def _message(rng: np.random.Generator, types: tuple[str, ...]):
    cls = _cls(types[int(rng.integers(len(types)))])
    fmts = cls.unpacker.format.lstrip("<")
    # one struct format char per ordered field (arrays appear as NNx): rebuild it per field
    chars = []
    i = 0
    while i < len(fmts):
        n = ""
        while fmts[i].isdigit():
            n += fmts[i]
            i += 1
        chars.append((fmts[i], int(n) if n else 0))
        i += 1
    per_field = {}
    k = 0
    for name, alen in zip(cls.ordered_fieldnames, cls.array_lengths):
        fmt, count = chars[k]
        if alen and fmt not in "cs":
            per_field[name] = _value(rng, fmt, alen)
            k += 1 if count else alen
        else:
            per_field[name] = _value(rng, fmt, 0)
            k += 1
    args = [per_field[n] for n in cls.fieldnames]
    if "command" in cls.fieldnames and rng.random() < 0.7:
        args[cls.fieldnames.index("command")] = int(rng.choice(_COMMANDS))
    for tgt in ("target_system",):
        if tgt in cls.fieldnames and rng.random() < 0.7:
            args[cls.fieldnames.index(tgt)] = SYSID
    return cls(*args)


def _frame(rng: np.random.Generator, types: tuple[str, ...], src_sys: int) -> bytes:
    m = _message(rng, types)
    mav = mavlink.MAVLink(None, srcSystem=src_sys, srcComponent=int(rng.choice([1, 191, 190, 0, 255])))
    mav.seq = int(rng.integers(256))
    try:
        return bytes(m.pack(mav))
    except Exception:  # noqa: BLE001 - a value pymavlink itself cannot pack: send random bytes instead
        return bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))


def _recrc(frame: bytearray) -> None:
    """Recompute a MAVLink 2 frame's checksum over its (possibly forged) header and payload."""
    if len(frame) < 12 or frame[0] != 0xFD:
        return
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    cls = mavlink.mavlink_map.get(msgid)
    if cls is None:
        return
    end = min(len(frame) - 2, 10 + frame[1])
    crc = mavlink.x25crc(bytes(frame[1:end]))
    crc.accumulate(bytes([cls.crc_extra]))
    frame[end:end + 2] = bytes([crc.crc & 0xFF, crc.crc >> 8])[: max(0, len(frame) - end)]


def mavlink_input(seed: int, index: int, types: tuple[str, ...]) -> bytes:
    """One datagram for a MAVLink receiver set up as SYSID."""
    rng = np.random.default_rng([seed, index])
    src = SYSID if rng.random() < 0.8 else int(rng.integers(256))
    kind = rng.random()
    if kind < 0.45:
        return _frame(rng, types, src)
    if kind < 0.55:  # several frames in one datagram
        return b"".join(_frame(rng, types, src) for _ in range(int(rng.integers(2, 6))))
    if kind < 0.9:  # a mutated frame
        f = bytearray(_frame(rng, types, src))
        op = rng.random()
        if op < 0.3 and len(f):
            for _ in range(int(rng.integers(1, 4))):
                f[int(rng.integers(len(f)))] ^= 1 << int(rng.integers(8))
        elif op < 0.6 and len(f) > 2:
            f[1] = int(rng.integers(256))  # a forged payload length, the checksum made to match
            _recrc(f)
        elif op < 0.8:
            f = f[: int(rng.integers(0, len(f) + 1))]
        else:
            f = f + bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8))
        if rng.random() < 0.5:
            _recrc(f)
        return bytes(f)
    n = int(rng.integers(0, 400))
    raw = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
    if n and rng.random() < 0.5:
        raw[0] = 0xFD  # looks like a MAVLink 2 start
    return bytes(raw)


def _wire_value(rng: np.random.Generator, depth: int = 0):
    r = rng.random()
    if depth < 3 and r < 0.15:
        return [_wire_value(rng, depth + 1) for _ in range(int(rng.integers(0, 6)))]
    if depth < 3 and r < 0.25:
        return {str(rng.choice(_WIRE_KEYS)): _wire_value(rng, depth + 1) for _ in range(int(rng.integers(0, 5)))}
    if r < 0.45:
        return float(rng.choice(_SPECIAL_FLOATS)) if rng.random() < 0.5 else float(rng.normal(0, 1e3))
    if r < 0.7:
        ints = [0, 1, -1, 2 ** 31, 2 ** 63 - 1, -(2 ** 63), 2 ** 64 - 1, int(rng.integers(-100, 100))]
        return ints[int(rng.integers(len(ints)))]  # by index: numpy would turn 2**64 - 1 into a float
    if r < 0.8:
        return bool(rng.random() < 0.5)
    if r < 0.9:
        return "".join(chr(int(c)) for c in rng.integers(32, 0x2FF, int(rng.integers(0, 40))))
    return None


def _wire_templates() -> list[bytes]:
    """Valid records, encoded: the mutations start from these."""
    from transport.wire import Beacon, Command, Embedding, Mission, Ping, Pong, Status, encode

    return [encode(r) for r in (
        Beacon(3, 17, 1700000000.25, (1.0, 2.0, -3.0), (0.1, 0.0, 0.0), 1, (1, 2, 7)),
        Embedding(4, 120, 1, 9, 1700000000.5, np.arange(64, dtype=np.float32)),
        Status(2, 5, 12.0, "mission", {"clock_offset_bound_ms": 3.5, "armed": True}),
        Ping(1, 2, 3.0, 7), Pong(7, 2, 3.1, 1, 3.0, 3.05),
        Mission("m1", 1, 5.0, "circle", np.array([[1.0, 2.0], [3.0, 4.0]]), 2.0, 90.0, {"radius_m": 4.0}),
        Command(-1, 3, 9.0, "land", "operator"))]


_TEMPLATES: list[bytes] = []


def wire_input(seed: int, index: int) -> bytes:
    rng = np.random.default_rng([seed, index])
    if not _TEMPLATES:
        _TEMPLATES.extend(_wire_templates())
    r = rng.random()
    if r < 0.4:  # a valid record with one to three fields replaced, or left as it is
        version, type_name, body = msgpack.unpackb(_TEMPLATES[int(rng.integers(len(_TEMPLATES)))], raw=False)
        for _ in range(int(rng.integers(0, 4))):
            keys = list(body) + [str(rng.choice(_WIRE_KEYS))]
            body[keys[int(rng.integers(len(keys)))]] = _wire_value(rng)
        return msgpack.packb([version, type_name, body], use_bin_type=True)
    if r < 0.8:
        from transport.wire import WIRE_VERSION

        body = {str(k): _wire_value(rng) for k in rng.choice(_WIRE_KEYS, int(rng.integers(0, 12)))}
        version = WIRE_VERSION if rng.random() < 0.9 else _wire_value(rng)
        data = msgpack.packb([version, str(rng.choice(_WIRE_TYPES)), body], use_bin_type=True)
        if rng.random() < 0.2:  # truncated or with a trailing tail
            data = data[: int(rng.integers(0, len(data) + 1))] if rng.random() < 0.5 else data + b"\xc1\x00"
        return data
    return rng.integers(0, 256, int(rng.integers(0, 600)), dtype=np.uint8).tobytes()


@dataclass
class TargetReport:
    target: str
    inputs: int = 0
    accepted: int = 0  # decoded into at least one record / message the receiver acted on
    rejected: Counter = field(default_factory=Counter)
    crashes: list = field(default_factory=list)  # (index, error, input hex), the first few
    crash_count: int = 0
    wall_s: float = 0.0
    notes: list = field(default_factory=list)

    def crash(self, index: int, err: str, data: bytes) -> None:
        self.crash_count += 1
        if len(self.crashes) < 5:
            self.crashes.append({"index": index, "error": err[:300], "input_hex": data[:200].hex()})

    def as_dict(self) -> dict:
        return {"target": self.target, "inputs": self.inputs, "accepted": self.accepted,
                "rejected": dict(sorted(self.rejected.items())), "crashes": self.crash_count,
                "first_crashes": self.crashes, "wall_s": round(self.wall_s, 1), "notes": self.notes}


def fuzz_wire(seed: int, indices) -> TargetReport:
    from transport.wire import WireError, decode

    rep = TargetReport("wire")
    t0 = time.perf_counter()
    for i in indices:
        data = wire_input(seed, i)
        rep.inputs += 1
        try:
            decode(data)
            rep.accepted += 1
        except WireError as e:
            rep.rejected[e.kind] += 1
        except Exception:  # noqa: BLE001 - the finding
            rep.crash(i, traceback.format_exc(limit=3), data)
    rep.wall_s = time.perf_counter() - t0
    return rep


def fuzz_link(seed: int, indices) -> TargetReport:
    from flight.link import LinkConfig, Px4Link

    rep = TargetReport("link")
    link = Px4Link(LinkConfig(sysid=SYSID))
    before = Counter()
    t0 = time.perf_counter()
    now = 0.0
    for i in indices:
        data = mavlink_input(seed, i, _LINK_TYPES)
        rep.inputs += 1
        now += 0.001
        try:
            link.receive(data, now)
            link.poll(now)  # the link's own reactions (retries, requests) run on what it took in
        except Exception:  # noqa: BLE001 - the finding
            rep.crash(i, traceback.format_exc(limit=3), data)
            link = Px4Link(LinkConfig(sysid=SYSID))  # a fresh link, so one finding does not hide the rest
            before = Counter()
            continue
        c = Counter(link.counters)
        if c["messages"] > before["messages"]:
            rep.accepted += 1
        for k, v in c.items():
            if k not in ("messages", "setpoints") and v > before[k]:
                rep.rejected[k] += v - before[k]
        before = c
    st = link.state
    if not (np.all(np.isfinite(st.pos_ned_m)) and np.all(np.isfinite(st.vel_ned_mps)) and np.all(np.isfinite(st.q_nb))):
        rep.crash(-1, "the link's state holds a non-finite value after the inputs", b"")
    rep.wall_s = time.perf_counter() - t0
    return rep


def fuzz_sim(seed: int, indices, *, advance_every: int = 50) -> TargetReport:
    from sim.config import load_sim_config
    from sim.world import SimWorld

    rep = TargetReport("sim")
    cfg = load_sim_config(vehicles=1, **{"realism.enabled": False, "engine": "numpy"})

    caught: dict[str, str] = {}

    def fresh():
        w = SimWorld(cfg)
        bad = w.endpoints[0].bad
        add = bad.add

        def keep(kind: str, now_s: float, detail: str = "") -> None:  # the handler error's text, for the report
            if kind == "handler_error":
                caught["detail"] = detail
            add(kind, now_s, detail)

        bad.add = keep
        return w

    world = fresh()
    t0 = time.perf_counter()
    now = 0.0
    k = 0
    for i in indices:
        data = mavlink_input(seed, i, _SIM_TYPES)
        rep.inputs += 1
        before = dict(world.bad_input_counts())
        rx = world.endpoints[0].stats["rx_messages"]
        try:
            world.receive(0, data, now)
            k += 1
            if k % advance_every == 0:  # the accepted setpoints and commands must fly without breaking physics
                now += 0.02
                world.advance(now)
                world.poll(now)
        except Exception:  # noqa: BLE001 - the finding
            rep.crash(i, traceback.format_exc(limit=3), data)
            world, now = fresh(), 0.0
            continue
        after = world.bad_input_counts()
        if after.get("handler_error", 0) > before.get("handler_error", 0):
            rep.crash(i, "handler error caught by the endpoint: " + caught.get("detail", ""), data)
        for kk, v in after.items():
            if kk != "handler_error" and v > before.get(kk, 0):
                rep.rejected[kk] += v - before.get(kk, 0)
        if world.endpoints[0].stats["rx_messages"] > rx:
            rep.accepted += 1
        s = world.physics.state
        if not (np.all(np.isfinite(s.pos_ned_m)) and np.all(np.isfinite(s.vel_ned_mps))):
            rep.crash(i, "the simulator's state became non-finite", data)
            world, now = fresh(), 0.0
    rep.wall_s = time.perf_counter() - t0
    return rep


RUNNERS = {"wire": fuzz_wire, "link": fuzz_link, "sim": fuzz_sim}


def run(targets, seed: int, indices, progress=None) -> list[TargetReport]:
    out = []
    for t in targets:
        rep = RUNNERS[t](seed, indices)
        out.append(rep)
        if progress is not None:
            print(f"[fuzz] {t}: {rep.inputs} inputs, {rep.accepted} accepted, {sum(rep.rejected.values())} "
                  f"rejections, {rep.crash_count} crashes, {rep.wall_s:.1f} s", file=progress, flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m stress.fuzz", description=__doc__.split("\n\n")[0])
    p.add_argument("--inputs", type=int, default=100_000, help="inputs per target")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--targets", default=",".join(TARGETS), help=f"comma separated, of {', '.join(TARGETS)}")
    p.add_argument("--only", type=int, default=None, help="replay this one input index")
    p.add_argument("--out", default=None, help="write the JSON report here")
    a = p.parse_args(argv)
    import logging

    logging.getLogger().setLevel(logging.ERROR)  # the receivers log their first rejections of each kind
    targets = [t.strip() for t in a.targets.split(",") if t.strip()]
    bad = [t for t in targets if t not in TARGETS]
    if bad or not targets:
        p.error(f"--targets: unknown {', '.join(bad) or '(none given)'}; choose from {', '.join(TARGETS)}")
    if not 1 <= a.inputs <= 10_000_000:
        p.error("--inputs must be in [1, 10000000]")
    if a.seed < 0:
        p.error("--seed must be >= 0")
    indices = [a.only] if a.only is not None else range(a.inputs)
    reports = run(targets, a.seed, indices, progress=sys.stderr)
    doc = {"seed": a.seed, "inputs_per_target": len(indices), "targets": [r.as_dict() for r in reports]}
    text = json.dumps(doc, indent=1)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    print(text)
    return 1 if any(r.crash_count for r in reports) else 0


if __name__ == "__main__":
    sys.exit(main())
