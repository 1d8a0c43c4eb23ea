"""An insider on a live swarm (docs/faults.md scenario 7): a process that holds one vehicle's swarm certificate
(a compromised drone) and puts malformed and oversized wire messages on every key at a set rate.

``swarmd stress --live`` starts it for an ``insider`` event (stress/live.py). What it sends, seeded and
reproducible from (seed, index): ``stress.fuzz.wire_input`` (fuzzed records, truncated msgpack, raw bytes),
20 kB blobs, msgpack nested 200 deep, and valid-looking records of a wrong schema version, on every stream
of every vehicle id (its own, the others', 0 and ids no vehicle has). With the swarm's TLS, the ACL on every
daemon drops what this certificate may not put (another vehicle's streams, missions, commands, truth); what
it may put (its own vehicle's streams) reaches the daemons, whose decoders must refuse and count it.

    python -m stress.insider --swarm S --connect tls/127.0.0.1:7597 [--connect ...] --tls CA CERT KEY \
        --vehicle 3 --rate 1000 --duration 30 --out insider.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter

import msgpack
import numpy as np

from transport.keys import STREAMS

OVERSIZE_BYTES = 20_000
NEST_DEPTH = 200


def payload(seed: int, index: int) -> bytes:
    from stress.fuzz import wire_input
    from transport.wire import WIRE_VERSION

    kind = index % 5
    if kind == 1:
        return np.random.default_rng([seed, index]).integers(0, 256, OVERSIZE_BYTES, dtype=np.uint8).tobytes()
    if kind == 2:
        deep: list = [1]
        for _ in range(NEST_DEPTH):
            deep = [deep]
        return msgpack.packb([WIRE_VERSION, "beacon", {"id": deep}], use_bin_type=True)
    if kind == 3:
        return msgpack.packb([WIRE_VERSION + 7, "beacon", {"id": 1, "seq": index, "t": time.time()}],
                             use_bin_type=True)
    return wire_input(seed, index)


def key_for(swarm: str, index: int, vehicle: int, agents: int) -> str:
    stream = STREAMS[index % len(STREAMS)]
    ids = (vehicle, 1 + (index // len(STREAMS)) % max(agents, 1), 0, 250)
    return f"swarmd/{swarm}/{stream}/{ids[(index // 7) % len(ids)]}"


def run(backend, swarm: str, vehicle: int, agents: int, rate_hz: float, duration_s: float, seed: int) -> dict:
    """Put messages at ``rate_hz`` for ``duration_s`` (in batches every 10 ms, so the rate holds on a busy host)."""
    sent: Counter = Counter()
    errors = 0
    t0 = time.monotonic()
    k = 0
    while (now := time.monotonic()) - t0 < duration_s:
        due = int((now - t0) * rate_hz)
        while k < due:
            key = key_for(swarm, k, vehicle, agents)
            try:
                backend.publish(key, payload(seed, k))
                sent[key.split("/")[2]] += 1
            except Exception:  # noqa: BLE001 (a put Zenoh refuses is the insider's loss, not a finding)
                errors += 1
            k += 1
        time.sleep(0.01)
    return {"sent": sum(sent.values()), "by_stream": dict(sent), "put_errors": errors,
            "rate_hz": round(sum(sent.values()) / max(time.monotonic() - t0, 1e-9), 1)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m stress.insider", description=__doc__.split("\n\n")[0])
    p.add_argument("--swarm", required=True)
    p.add_argument("--connect", action="append", required=True, help="a Zenoh endpoint of the swarm (repeatable)")
    p.add_argument("--tls", nargs=3, metavar=("CA", "CERT", "KEY"), help="the credential it holds")
    p.add_argument("--vehicle", type=int, required=True, help="the vehicle whose credential it holds")
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="its report (JSON)")
    a = p.parse_args(argv)
    from transport.backend import SessionConfig, open_backend
    from transport.pki import TlsFiles

    tls = TlsFiles(*a.tls) if a.tls else None
    backend = open_backend(SessionConfig(connect=tuple(a.connect), tls=tls, lease_ms=1000))
    try:
        time.sleep(1.0)  # the TLS handshake and the routes, before the clock starts
        report = run(backend, a.swarm, a.vehicle, a.agents, a.rate, a.duration, a.seed)
    finally:
        backend.close()
    report["credential"] = f"vehicle {a.vehicle}" if tls else "none (plain TCP)"
    with open(a.out, "w") as f:
        json.dump(report, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
