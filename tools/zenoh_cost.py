"""What Zenoh itself costs a swarm on one host: N peer processes on loopback exchanging beacon-sized
messages, each looping at the control rate as a daemon does (draining a ring channel every tick),
with session variants compared in one run. It answers how much of a tick's "other threads" CPU is
the transport, and whether a Zenoh setting lowers it (docs/flight.md#tick).

    python tools/zenoh_cost.py --agents 10 --seconds 15 --out runs/zenoh-cost

Variants: ``idle`` (sessions open, nothing published: the loop and Zenoh's own keep-alives),
``beacons`` (express puts at --beacon-hz, as swarmd's beacons), ``one-worker`` (the same with every
Zenoh runtime at one worker thread, ZENOH_RUNTIME), ``lowlatency`` (Zenoh's low-latency unicast
transport, QoS off) and ``batched`` (non-express puts). CPU is each process's own (user + system,
every thread), from 3 s after the sessions open to the end.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

RUNTIME_ONE = ("(app: (worker_threads: 1), acc: (worker_threads: 1), tx: (worker_threads: 1), "
               "rx: (worker_threads: 1), net: (worker_threads: 1))")
VARIANTS = {
    "idle": {"publish": False},
    "beacons": {},
    "one-worker": {"env": {"ZENOH_RUNTIME": RUNTIME_ONE}},
    "lowlatency": {"lowlatency": True},
    "batched": {"express": False},
}


def peer(i: int, n: int, seconds: float, rate_hz: float, beacon_hz: float, base_port: int, v: dict) -> None:
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{base_port + i}"]))
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{base_port + j}" for j in range(i)]))
    if v.get("lowlatency"):
        c.insert_json5("transport/unicast/lowlatency", "true")
        c.insert_json5("transport/unicast/qos/enabled", "false")
    s = zenoh.open(c)
    pub = s.declare_publisher(f"cost/beacon/{i}", express=v.get("express", True),
                              congestion_control=zenoh.CongestionControl.DROP)
    sub = s.declare_subscriber("cost/beacon/*", zenoh.handlers.RingChannel(256))
    time.sleep(3.0)  # every peer connected
    every = max(1, round(rate_hz / beacon_hz))
    payload = os.urandom(90)  # a msgpack beacon's size
    t0, c0, got, k = time.monotonic(), time.process_time(), 0, 0
    while time.monotonic() - t0 < seconds:
        k += 1
        if v.get("publish", True) and k % every == 0:
            pub.put(payload)
        while sub.try_recv() is not None:
            got += 1
        time.sleep(max(0.0, t0 + k / rate_hz - time.monotonic()))
    print(json.dumps({"cpu_s": time.process_time() - c0, "wall_s": time.monotonic() - t0, "received": got}), flush=True)
    os._exit(0)  # not s.close(): a low-latency session's close hung once, and the measurement is taken


def run_variant(name: str, a) -> dict:
    v = VARIANTS[name]
    env = {**os.environ, **v.get("env", {})}
    procs = []
    for i in range(a.agents):
        procs.append(subprocess.Popen(
            [sys.executable, __file__, "--peer", str(i), "--agents", str(a.agents), "--seconds", str(a.seconds),
             "--rate-hz", str(a.rate_hz), "--beacon-hz", str(a.beacon_hz), "--base-port", str(a.base_port),
             "--variant", name], stdout=subprocess.PIPE, text=True, env=env))
        time.sleep(0.2)
    rows = []
    for p in procs:
        try:
            out, _ = p.communicate(timeout=a.seconds + 60)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
        rows += [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    if len(rows) != a.agents:
        raise SystemExit(f"zenoh_cost: variant {name}: {len(rows)} of {a.agents} peers reported")
    cpu = sum(r["cpu_s"] for r in rows) / max(r["wall_s"] for r in rows)
    return {"variant": name, "cpu_s_per_s": round(cpu, 3), "per_agent_ms_per_s": round(1e3 * cpu / a.agents, 1),
            "received_per_agent_per_s": round(sum(r["received"] for r in rows) / a.agents / a.seconds, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    ap.add_argument("--beacon-hz", type=float, default=20.0)
    ap.add_argument("--base-port", type=int, default=17400)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--rounds", type=int, default=3, help="the variants interleaved this many times (medians)")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--peer", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--variant", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.peer is not None:
        peer(a.peer, a.agents, a.seconds, a.rate_hz, a.beacon_hz, a.base_port, VARIANTS[a.variant])
        return
    names = a.variants.split(",")
    bad = [n for n in names if n not in VARIANTS]
    if bad or not 2 <= a.agents <= 50 or a.seconds <= 0 or a.rounds < 1:
        raise SystemExit(f"zenoh_cost: variants from {list(VARIANTS)}, --agents 2..50, --seconds > 0, --rounds >= 1 "
                         f"(got {bad})")
    runs: dict[str, list[dict]] = {n: [] for n in names}
    for k in range(a.rounds):  # interleaved: a host whose load drifts moves every variant alike
        for n in names:
            r = run_variant(n, a)
            print(json.dumps({"round": k, **r}), flush=True)
            runs[n].append(r)
    results = []
    for n, rs in runs.items():
        cpu = sorted(r["cpu_s_per_s"] for r in rs)
        results.append({"variant": n, "cpu_s_per_s_median": cpu[len(cpu) // 2], "cpu_s_per_s_runs": cpu,
                        "per_agent_ms_per_s_median": round(1e3 * cpu[len(cpu) // 2] / a.agents, 1),
                        "received_per_agent_per_s": rs[0]["received_per_agent_per_s"]})
        print(json.dumps(results[-1]), flush=True)
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "zenoh_cost.json").write_text(json.dumps(
            {"agents": a.agents, "rate_hz": a.rate_hz, "beacon_hz": a.beacon_hz, "seconds": a.seconds,
             "rounds": a.rounds, "date": time.strftime("%Y-%m-%d"), "results": results}, indent=1))


if __name__ == "__main__":
    main()
