"""``swarmd bench transport``: decentralized GATP rounds and pose beacons between daemons on one machine.

Part 1, the paper's Table I for the communication side: ``--agents`` processes
(``python -m bench.round_node``, one Zenoh session each, 127.0.0.1) run ``--rounds`` GATP
rounds at 2 Hz with the shipped GATP-f1, once per bridge from Zenoh's threads to the
asyncio loop (``poll`` and ``callback``, bench/round_node.py). Reported, pooled over every
robot: comm delay per layer (publishing our h^l to aggregating the neighbours' — what the
paper's 26.04 ms is), one-way message latency (receiver's arrival minus sender's stamp,
same clock), GATP inference per round, total round time, layer deadline misses, CPU per
daemon and loop wake-ups per second.

A last row runs the first bridge again over mutual TLS with the swarm's CA and the ACL every daemon
enforces (docs/security.md#transport): what securing the transport costs, in the same run.

Part 2: pose beacons alone at 10, 20 and 50 Hz, every daemon publishing its own and
draining everyone's at that rate: CPU per daemon and the share of beacons delivered.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

PAPER = {"comm_delay_ms": 26.04, "inference_ms": 1.03, "round_ms": "51-134"}


def _q(values, p):
    return round(float(np.percentile(values, p)), 3) if len(values) else None


def _rounds(bridge: str, args, bundle: str, port: int, secured: bool = False) -> dict:
    from bench.round_node import run_nodes

    rng = np.random.default_rng(args.seed)
    robots, goals = rng.uniform(0, 20, (args.agents, 2)), rng.uniform(0, 20, (args.agents, 2))
    with tempfile.TemporaryDirectory() as tmp:
        out, _ = run_nodes(tmp, bundle, robots, goals, port, rounds=args.rounds,
                           timeout_s=60 + args.rounds * args.period * 2 + 2 * args.agents,
                           extra=lambda i, _: ["--bridge", bridge, "--period", str(args.period),
                                               "--deadline", str(args.deadline)], secured=secured)
    layers = [s for node in out for r in node["results"] for s in r["layers"]]
    comm = [1e3 * s["comm_delay_s"] for s in layers]
    lat = [v for node in out for v in node["msg_latency_ms"]]
    inf = [1e3 * r["inference_s"] for node in out for r in node["results"]]
    rnd = [1e3 * r["round_s"] for node in out for r in node["results"]]
    cpu = [node["window"]["cpu_pct_of_core"] for node in out if node["window"]]
    wake = [node["window"]["wakeups_per_s"] for node in out if node["window"]]
    rejected = sum(sum(node["rejected"].values()) for node in out)
    return {"bridge": bridge, "transport": "TLS + ACL" if secured else "plain TCP", "agents": args.agents,
            "rounds_per_agent": args.rounds,
            "rounds_completed": sum(len(node["results"]) for node in out), "layers": len(layers),
            "layers_full_fraction": round(float(np.mean([s["received"] == s["expected"] for s in layers])), 4),
            "layer_deadline_misses": int(sum(s["timed_out"] for s in layers)),
            "comm_delay_ms_median": _q(comm, 50), "comm_delay_ms_p99": _q(comm, 99),
            "msg_latency_ms_median": _q(lat, 50), "msg_latency_ms_p99": _q(lat, 99), "messages": len(lat),
            "inference_ms_median": _q(inf, 50), "inference_ms_p99": _q(inf, 99),
            "round_ms_median": _q(rnd, 50), "round_ms_p99": _q(rnd, 99),
            "cpu_pct_of_core_per_daemon_median": _q(cpu, 50), "cpu_pct_of_core_per_daemon_max": _q(cpu, 100),
            "wakeups_per_s_median": _q(wake, 50), "rejected": rejected}


def _beacons(hz: float, args, bundle: str, port: int) -> dict:
    from bench.round_node import run_nodes

    robots = np.zeros((args.agents, 2))
    with tempfile.TemporaryDirectory() as tmp:
        out, _ = run_nodes(tmp, bundle, robots, robots, port, timeout_s=60 + args.beacon_duration + 2 * args.agents,
                           extra=lambda i, _: ["--beacons-only", str(hz), "--duration", str(args.beacon_duration)])
    cpu = [node["cpu_pct_of_core"] for node in out]
    expected = (args.agents - 1) * hz * np.array([node["wall_s"] for node in out])
    delivered = np.array([node["received"] for node in out]) / expected
    return {"hz": hz, "agents": args.agents, "duration_s": args.beacon_duration,
            "cpu_pct_of_core_per_daemon_median": _q(cpu, 50), "cpu_pct_of_core_per_daemon_max": _q(cpu, 100),
            "delivered_fraction_min": round(float(delivered.min()), 4),
            "rejected": sum(sum(node["rejected"].values()) for node in out)}


def _table(rounds: list[dict], beacons: list[dict]) -> str:
    f = lambda r, k: f"{r[k + '_median']} / {r[k + '_p99']}"
    lines = [f"GATP rounds, {rounds[0]['agents'] if rounds else '?'} daemons on this machine (median / p99; "
             "paper Table I on board beside)", "",
             "| bridge | transport | layers | full neighbour set | deadline misses | comm delay per layer (ms) "
             "| one-way message (ms) | inference per round (ms) | round time (ms) | CPU per daemon (% core) "
             "| wake-ups/s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rounds:
        lines.append(f"| {r['bridge']} | {r['transport']} | {r['layers']} | {100 * r['layers_full_fraction']:.1f} % "
                     f"| {r['layer_deadline_misses']} | {f(r, 'comm_delay_ms')} | {f(r, 'msg_latency_ms')} "
                     f"| {f(r, 'inference_ms')} | {f(r, 'round_ms')} | {r['cpu_pct_of_core_per_daemon_median']} "
                     f"(max {r['cpu_pct_of_core_per_daemon_max']}) | {r['wakeups_per_s_median']} |")
    lines.append(f"| paper (ROS 2, WiFi, on board) | | | | | {PAPER['comm_delay_ms']} | | {PAPER['inference_ms']} "
                 f"| {PAPER['round_ms']} | | |")
    lines += ["", "Pose beacons alone (each daemon publishes its own, drains everyone's at the same rate)", "",
              "| rate (Hz) | CPU per daemon, median (% core) | max | beacons delivered (worst daemon) |",
              "|---|---|---|---|"]
    for b in beacons:
        lines.append(f"| {b['hz']:g} | {b['cpu_pct_of_core_per_daemon_median']} | "
                     f"{b['cpu_pct_of_core_per_daemon_max']} | {100 * b['delivered_fraction_min']:.1f} % |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    from agent.gatp import shipped_bundle
    from bench.cli import machine, write_results

    p = argparse.ArgumentParser(prog="swarmd bench transport", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--rounds", type=int, default=60, help="rounds per bridge (2 per second)")
    p.add_argument("--period", type=float, default=0.5, help="planning period T_plan, s")
    p.add_argument("--deadline", type=float, default=0.1, help="layer deadline, s (docs/design.md §5 default)")
    p.add_argument("--bridges", default="poll,callback")
    p.add_argument("--no-secured", action="store_true",
                   help="skip the secured row (the first bridge again over mutual TLS with the daemons' ACL)")
    p.add_argument("--beacon-rates", default="10,20,50", help="Hz, comma separated")
    p.add_argument("--beacon-duration", type=float, default=15.0, help="measurement window per rate, s")
    p.add_argument("--bundle", help="model bundle (default: the shipped GATP-f1)")
    p.add_argument("--base-port", type=int, default=7700)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="4 daemons, 4 rounds, one beacon rate for 2 s (CI)")
    p.add_argument("--out", default="bench_results")
    args = p.parse_args(argv)
    if args.quick:
        args.agents, args.rounds, args.beacon_duration = 4, 4, 2.0
        args.beacon_rates = args.beacon_rates.split(",")[0]
    try:
        bridges = [b.strip() for b in args.bridges.split(",") if b.strip()]
        rates = [float(r) for r in args.beacon_rates.split(",") if r.strip()]
    except ValueError:
        print(f"swarmd bench transport: --beacon-rates must be numbers, got {args.beacon_rates!r}", file=sys.stderr)
        return 2
    bad = [b for b in bridges if b not in ("poll", "callback")]
    if bad or not 2 <= args.agents <= 50 or args.rounds < 1 or any(not 0 < r <= 200 for r in rates):
        print("swarmd bench transport: bridges are poll/callback, 2 <= --agents <= 50, --rounds >= 1, "
              "beacon rates in (0, 200] Hz", file=sys.stderr)
        return 2
    bundle = args.bundle or shipped_bundle("gatp-f1")
    if bundle is None:
        print("swarmd bench transport: no GATP bundle shipped; pass --bundle DIR", file=sys.stderr)
        return 2
    port = args.base_port
    rounds, beacons = [], []
    t0 = time.monotonic()
    variants = [(b, False) for b in bridges] + ([] if args.no_secured else [(bridges[0], True)])
    for b, secured in variants:
        eta = 6 + 0.8 * args.agents + args.rounds * args.period
        print(f"[bench transport] rounds, bridge {b}{', TLS + ACL' if secured else ''}: {args.agents} daemons x "
              f"{args.rounds} rounds (~{eta:.0f} s)", flush=True)
        rounds.append(_rounds(b, args, str(bundle), port, secured))
        port += 1
        r = rounds[-1]
        print(f"[bench transport]   comm delay per layer median {r['comm_delay_ms_median']} ms, p99 "
              f"{r['comm_delay_ms_p99']} ms; {r['layer_deadline_misses']} deadline misses; CPU per daemon "
              f"{r['cpu_pct_of_core_per_daemon_median']} % of a core", flush=True)
    for hz in rates:
        print(f"[bench transport] beacons at {hz:g} Hz: {args.agents} daemons for {args.beacon_duration:g} s",
              flush=True)
        beacons.append(_beacons(hz, args, str(bundle), port))
        port += 1
        print(f"[bench transport]   CPU per daemon {beacons[-1]['cpu_pct_of_core_per_daemon_median']} % of a core, "
              f"{100 * beacons[-1]['delivered_fraction_min']:.1f} % delivered", flush=True)
    table = _table(rounds, beacons)
    res = {"quick": args.quick, "bundle": str(bundle), "period_s": args.period, "layer_deadline_s": args.deadline,
           "paper": PAPER, "rounds": rounds, "beacons": beacons, "wall_s": round(time.monotonic() - t0, 1),
           "load_note": f"{args.agents} daemons share {machine()['cores']} cores"}
    out = write_results(args.out, "transport", res, table)
    print(table)
    print(f"[bench transport] results in {out}/transport.json ({os.path.basename(str(out))}/transport.md)")
    return 0
