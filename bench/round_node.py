"""The asyncio adapter that drives RoundEngine over a transport backend.

Beacons at ``beacon_hz`` tell every node where the others are; each planning period the
node starts round floor(t_swarm / T_plan), picks its M nearest neighbours from the
beacons it has, and exchanges embeddings on ``swarmd/<swarm>/emb/<id>``.

Two bridges from Zenoh's threads to the loop, so ``swarmd bench transport`` can compare
them with ten processes on one machine: ``poll`` (the default, and what the daemon does at
its control tick) drains ring buffers every ``poll_s``; ``callback`` has Zenoh's thread
queue each embedding and wake the loop with ``call_soon_threadsafe``, and the loop
otherwise sleeps until the next beacon, layer deadline or round boundary. The daemon
(agent/daemon.py) drives the same RoundEngine from its control tick; this node, as
``python -m bench.round_node``, serves the multi-process transport tests and the
benchmark (``--beacons-only`` measures the beacon stream alone).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time

import numpy as np

from agent.beacons import BeaconNeighbourSource, BeaconPublisher
from agent.observation import ObservationSpec
from agent.planner import PlanStats, feed_embeddings, round_inputs
from agent.rounds import RoundConfig, RoundEngine, RoundResult, round_id
from flight.neighbours import NeighbourMode
from transport import keys
from transport.backend import InboxSubscription
from transport.counters import RejectCounter
from transport.wire import Embedding, encode


class RoundNode:
    def __init__(self, backend, swarm: str, vehicle_id: int, runtime, cfg: RoundConfig, *,
                 swarm_clock=time.time, poll_s: float = 0.002, beacon_hz: float = 20.0,
                 bridge: str = "poll") -> None:
        if bridge not in ("poll", "callback"):
            raise ValueError(f"bridge must be 'poll' or 'callback', got {bridge!r}")
        self.bridge = bridge
        self.backend = backend
        self.swarm = swarm
        self.id = vehicle_id
        self.runtime = runtime
        self.cfg = cfg
        self.clock = swarm_clock
        self.poll_s = poll_s
        self.beacon_period_s = 1.0 / beacon_hz
        self.engine = RoundEngine(vehicle_id, runtime, cfg)
        self.beacons = BeaconPublisher(backend, swarm, vehicle_id)
        self.neighbours = BeaconNeighbourSource(backend, swarm, vehicle_id)
        if bridge == "poll":
            self._emb_sub = backend.subscribe(keys.all_of(swarm, "emb"), capacity=4096)
        else:
            self._emb_sub = InboxSubscription(backend, keys.all_of(swarm, "emb"))
        self._emb_key = keys.key(swarm, "emb", vehicle_id)
        self.rejected = RejectCounter(f"vehicle {vehicle_id} embeddings")
        self.results: list[RoundResult] = []
        self.stats = PlanStats(misses=self.engine.miss_causes)
        self.msg_latency_ms: list[float] = []  # one-way, arrival on the swarm clock minus the sender's stamp
        self.wakeups = 0
        # liveliness: our token (kept alive by holding it) and everyone else's comings and goings
        self._token = backend.declare_token(keys.key(swarm, "alive", vehicle_id))
        self._live_sub = backend.liveliness(keys.all_of(swarm, "alive"))
        self.liveliness_events: list[tuple[float, int, str]] = []  # (swarm time, vehicle, "put"/"delete")
        self.die_at_s: float | None = None
        self.linger_s = 0.0
        self.spec = ObservationSpec(world_m=runtime.info.world_m, n_goals=runtime.info.n_goals,
                                    n_robots=runtime.info.n_robots, n_neighbours=runtime.info.neighbours)

    def _publish(self, msgs: list[Embedding]) -> None:
        for m in msgs:
            self.backend.publish(self._emb_key, encode(m))

    def _liveliness(self, t_sw: float) -> None:
        for key, kind in self._live_sub.drain():
            try:
                vid = int(keys.parse(key)[2])
            except ValueError:
                continue
            if vid != self.id:
                self.liveliness_events.append((t_sw, vid, kind.decode()))
                if kind == b"delete":
                    self.neighbours.clear(vid, t_sw)

    async def _sleep(self, next_beacon_s: float, next_round_sw_s: float) -> None:
        """Wait for the next thing to do: a fixed poll, or (callback bridge) a message, a beacon,
        a layer deadline or a round boundary, whichever comes first."""
        self.wakeups += 1
        if self.bridge == "poll":
            await asyncio.sleep(self.poll_s)
            return
        now = time.monotonic()
        wake_at = [next_beacon_s, now + max(0.0, next_round_sw_s - self.clock())]
        for t in (self.engine.next_deadline_s(), self._emb_sub.next_release_s()):
            if t is not None:
                wake_at.append(t)
        await self._emb_sub.wait(min(wake_at) - now)

    def _receive(self) -> None:
        t_sw = self.clock()
        for m in feed_embeddings(self._emb_sub, self.engine, self.id, self.runtime.info.features, self.rejected,
                                 time.monotonic()):
            self.msg_latency_ms.append(1e3 * (t_sw - m.stamp_s))

    async def run(self, own_ne_m, goals_ne_m, *, rounds: int, expect_peers: int = 0, wait_peers_s: float = 5.0,
                  start_at_s: float | None = None, stop: asyncio.Event | None = None) -> list[RoundResult]:
        """Run ``rounds`` rounds. ``start_at_s`` (swarm time) fixes the first round for every node alike;
        without it a node starts at the first round boundary after it sees ``expect_peers`` peers."""
        own = np.asarray(own_ne_m, dtype=float)
        goals = np.asarray(goals_ne_m, dtype=float)
        stop = stop or asyncio.Event()
        next_beacon = 0.0
        self._linger_until = 0.0
        t_wait_end = time.monotonic() + wait_peers_s
        started: set[int] = set()
        first_round = None if start_at_s is None else round_id(start_at_s, self.cfg.period_s) + 1
        while not stop.is_set():
            now = time.monotonic()
            t_sw = self.clock()
            if now >= next_beacon:
                next_beacon = now + self.beacon_period_s
                self.beacons.publish(t_sw, (own[0], own[1], -2.0), (0.0, 0.0, 0.0), NeighbourMode.MISSION)
            self.neighbours.poll(t_sw)
            self._liveliness(t_sw)
            peers = self.neighbours.latest()
            rid = round_id(t_sw, self.cfg.period_s)
            if first_round is None and (len(peers) >= expect_peers or now >= t_wait_end):
                first_round = rid + 1  # start on a round boundary everyone shares
            # once started, rounds follow the swarm clock whoever is still around
            if first_round is not None and first_round <= rid < first_round + rounds and rid not in started:
                if not started:
                    self._window0 = (time.monotonic(), time.process_time(), self.wakeups)
                started.add(rid)
                obs, nb = round_inputs(self.spec, self.runtime.info.neighbours, own,
                                       {j: np.asarray(p.pos_ned_m[:2]) for j, p in peers.items()}, goals)
                self._publish(self.engine.start_round(rid, obs, nb, now, t_sw))
            self._receive()
            out, done = self.engine.poll(time.monotonic(), self.clock())
            self._publish(out)
            self.results += done
            for r in done:
                self.stats.add(r)
            finished = (first_round is not None and rid >= first_round + rounds - 1
                        and (first_round + rounds - 1) in started and not self.engine.active_rounds)
            if finished and not self._linger_until:
                self._linger_until = time.monotonic() + self.linger_s
            if finished and now >= self._linger_until:
                break
            if self.die_at_s is not None and t_sw >= self.die_at_s:
                os._exit(3)  # a crash: no goodbye, no undeclared token (tests of peer loss)
            await self._sleep(next_beacon, (rid + 1) * self.cfg.period_s)
        if started:
            w0, c0, k0 = self._window0
            wall = max(time.monotonic() - w0, 1e-9)
            cpu = 100 * (time.process_time() - c0) / wall
            self.window = {"wall_s": round(wall, 3), "cpu_pct_of_core": round(cpu, 2),
                           "wakeups_per_s": round((self.wakeups - k0) / wall, 1)}
        return self.results


async def beacons_only(backend, swarm: str, vehicle_id: int, hz: float, start_at_s: float, duration_s: float,
                       swarm_clock=time.time) -> dict:
    """Publish beacons at ``hz`` and drain everyone else's at the same rate (what a daemon's loop does),
    from ``start_at_s`` (swarm time) for ``duration_s``; CPU and deliveries are counted over that window."""
    pub = BeaconPublisher(backend, swarm, vehicle_id)
    src = BeaconNeighbourSource(backend, swarm, vehicle_id)
    period = 1.0 / hz
    received = 0
    cpu0 = wall0 = None
    next_t = time.monotonic()
    while True:
        t_sw = swarm_clock()
        if cpu0 is None and t_sw >= start_at_s:
            cpu0, wall0, received = time.process_time(), time.monotonic(), 0
        if cpu0 is not None and time.monotonic() - wall0 >= duration_s:
            break
        pub.publish(t_sw, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), NeighbourMode.MISSION)
        received += src.poll(t_sw)
        next_t += period
        await asyncio.sleep(max(0.0, next_t - time.monotonic()))
    wall = time.monotonic() - wall0
    return {"hz": hz, "wall_s": round(wall, 3), "cpu_pct_of_core": round(100 * (time.process_time() - cpu0) / wall, 2),
            "received": received, "rejected": src.rejected.counts}


def run_nodes(workdir, bundle, robots, goals, port: int, *, rounds: int = 2, extra=None, crashed=(),
              timeout_s: float = 120.0, startup_s: float | None = None,
              secured: bool = False) -> tuple[list[dict], list[int]]:
    """Run one ``python -m bench.round_node`` process per robot over Zenoh on 127.0.0.1 (node 0 listens
    on ``port``, the others connect to it), all starting on the same round boundary once every process
    is up. ``extra(i, start_at) -> [args]`` adds per-node arguments. ``secured``: over mutual TLS with a
    throwaway CA and the daemons' ACL (docs/security.md#transport). Returns the outputs of the nodes not in
    ``crashed`` and every return code; a node that fails raises with its stderr."""
    import subprocess
    from pathlib import Path

    work = Path(workdir)
    scen = work / "scenario.json"
    scen.write_text(json.dumps({"robots": np.asarray(robots).tolist(), "goals": np.asarray(goals).tolist()}))
    n = len(robots)
    start_at = time.time() + (4.0 + 0.8 * n if startup_s is None else startup_s)
    procs = []
    tls: dict[int, list[str]] = {}
    if secured:
        from transport.pki import init_ca, issue

        init_ca(work / "pki", "test", days=1, force=True)
        for i in range(n):
            f = issue(work / "pki", "vehicle", str(i + 1), days=1, force=True)
            tls[i] = ["--tls", f.ca_cert, f.cert, f.key]
    scheme = "tls" if secured else "tcp"
    try:
        for i in range(n):
            ep = ["--listen", f"{scheme}/127.0.0.1:{port}"] if i == 0 else ["--connect", f"{scheme}/127.0.0.1:{port}"]
            cmd = [sys.executable, "-m", "bench.round_node", "--id", str(i), "--bundle", str(bundle), "--scenario",
                   str(scen), "--rounds", str(rounds), "--out", str(work / f"node{i}.json"), *ep,
                   "--start-at", str(start_at), *tls.get(i, []), *(extra(i, start_at) if extra else [])]
            procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
        deadline = time.monotonic() + timeout_s
        for p in procs:
            p.wait(max(1.0, deadline - time.monotonic()))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    codes = [p.returncode for p in procs]
    for i, p in enumerate(procs):
        if codes[i] != (3 if i in crashed else 0):
            raise RuntimeError(f"round node {i} exited with {codes[i]}: {p.stderr.read()[-2000:]}")
    return [json.loads((work / f"node{i}.json").read_text()) for i in range(n) if i not in crashed], codes


def main(argv: list[str] | None = None) -> int:
    from agent.gatp import GatpRuntime
    from transport.backend import SessionConfig, open_backend

    p = argparse.ArgumentParser(prog="python -m bench.round_node")
    p.add_argument("--id", type=int, required=True)
    p.add_argument("--bundle", required=True)
    p.add_argument("--scenario", required=True, help="JSON file: robots (N x 2), goals (G x 2)")
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--swarm", default="test")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--deadline", type=float, default=2.0)
    p.add_argument("--period", type=float, default=0.5)
    p.add_argument("--clock-offset", type=float, default=0.0, help="add this to the swarm clock (tests)")
    p.add_argument("--start-at", type=float, help="swarm time of the first round (every node the same)")
    p.add_argument("--delay", type=float, default=0.0, help="one-way delay added to received embeddings, s")
    p.add_argument("--jitter", type=float, default=0.0)
    p.add_argument("--loss", type=float, default=0.0, help="probability a received embedding is dropped")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--die-at", type=float, help="crash (os._exit) at this swarm time (peer-loss tests)")
    p.add_argument("--linger", type=float, default=0.0, help="keep running this long after the last round, s")
    p.add_argument("--bridge", choices=("poll", "callback"), default="poll",
                   help="how Zenoh's thread hands embeddings to the loop (see the module docstring)")
    p.add_argument("--beacons-only", type=float, metavar="HZ",
                   help="no rounds: beacons at HZ from --start-at for --duration s (benchmark)")
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--tls", nargs=3, metavar=("CA", "CERT", "KEY"),
                   help="the swarm's TLS with this node's vehicle certificate (its wire id is --id + 1, as vehicle "
                        "ids start at 1), and the ACL a daemon enforces")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    scen = json.loads(open(args.scenario).read())
    robots, goals = np.array(scen["robots"]), np.array(scen["goals"])
    from transport.pki import TlsFiles, session_security

    wire_id = args.id + 1 if args.tls else args.id
    tls, acl = session_security(TlsFiles(*args.tls) if args.tls else None, args.swarm, "vehicle", str(wire_id))
    backend = open_backend(SessionConfig(listen=tuple(args.listen), connect=tuple(args.connect), lease_ms=1000,
                                         tls=tls, acl_json=acl))
    if args.beacons_only:
        res = asyncio.run(beacons_only(backend, args.swarm, wire_id, args.beacons_only,
                                       args.start_at if args.start_at is not None else time.time(), args.duration))
        with open(args.out, "w") as f:
            json.dump({"id": args.id, **res}, f)
        backend.close()
        return 0
    if args.delay or args.jitter or args.loss:
        from transport.impair import Impaired, LinkImpairment

        backend = Impaired(backend, wire_id, {"emb": LinkImpairment(args.delay, args.jitter, args.loss)},
                           time.monotonic, seed=args.seed)
    rt = GatpRuntime.load(args.bundle)
    node = RoundNode(backend, args.swarm, wire_id, rt, RoundConfig(period_s=args.period,
                                                                   layer_deadline_s=args.deadline),
                     swarm_clock=lambda: time.time() + args.clock_offset, bridge=args.bridge)
    node.die_at_s = args.die_at
    node.linger_s = args.linger
    res = asyncio.run(node.run(robots[args.id], goals, rounds=args.rounds, expect_peers=len(robots) - 1,
                               wait_peers_s=10.0, start_at_s=args.start_at))
    out = [{"round": r.round_id, "s_tilde": r.s_tilde.tolist(), "round_s": r.finished_s - r.started_s,
            "inference_s": r.encode_s + r.decode_s + sum(s.inference_s for s in r.layers),
            "layers": [{"received": s.received, "expected": s.expected, "comm_delay_s": s.comm_delay_s,
                        "inference_s": s.inference_s, "timed_out": s.timed_out} for s in r.layers]} for r in res]
    with open(args.out, "w") as f:
        json.dump({"id": args.id, "bridge": args.bridge, "results": out, "rejected": node.rejected.counts,
                   "liveliness": node.liveliness_events, "msg_latency_ms": node.msg_latency_ms,
                   "window": getattr(node, "window", None), "stats": node.stats.as_dict()}, f)
    backend.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
