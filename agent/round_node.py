"""The asyncio adapter that drives RoundEngine over a transport backend.

Beacons at ``beacon_hz`` tell every node where the others are; each planning period the
node starts round floor(t_swarm / T_plan), picks its M nearest neighbours from the
beacons it has, and exchanges embeddings on ``swarmd/<swarm>/emb/<id>``. The loop polls
the subscriptions every ``poll_s`` (no callbacks into the loop). Used by the daemon and,
as ``python -m agent.round_node``, by the multi-process transport tests.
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
from agent.planner import feed_embeddings, round_inputs
from agent.rounds import RoundConfig, RoundEngine, RoundResult, round_id
from flight.neighbours import NeighbourMode
from transport import keys
from transport.counters import RejectCounter
from transport.wire import Embedding, encode


class RoundNode:
    def __init__(self, backend, swarm: str, vehicle_id: int, runtime, cfg: RoundConfig, *,
                 swarm_clock=time.time, poll_s: float = 0.002, beacon_hz: float = 20.0) -> None:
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
        self._emb_sub = backend.subscribe(keys.all_of(swarm, "emb"), capacity=4096)
        self._emb_key = keys.key(swarm, "emb", vehicle_id)
        self.rejected = RejectCounter(f"vehicle {vehicle_id} embeddings")
        self.results: list[RoundResult] = []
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
                    self.neighbours.forget(vid)

    def _receive(self) -> None:
        feed_embeddings(self._emb_sub, self.engine, self.id, self.runtime.info.features, self.rejected,
                        time.monotonic())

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
                started.add(rid)
                obs, nb = round_inputs(self.spec, self.runtime.info.neighbours, own,
                                       {j: np.asarray(p.pos_ned_m[:2]) for j, p in peers.items()}, goals)
                self._publish(self.engine.start_round(rid, obs, nb, now, t_sw))
            self._receive()
            out, done = self.engine.poll(time.monotonic(), self.clock())
            self._publish(out)
            self.results += done
            finished = (first_round is not None and rid >= first_round + rounds - 1
                        and (first_round + rounds - 1) in started and not self.engine.active_rounds)
            if finished and not self._linger_until:
                self._linger_until = time.monotonic() + self.linger_s
            if finished and now >= self._linger_until:
                break
            if self.die_at_s is not None and t_sw >= self.die_at_s:
                os._exit(3)  # a crash: no goodbye, no undeclared token (tests of peer loss)
            await asyncio.sleep(self.poll_s)
        return self.results


def main(argv: list[str] | None = None) -> int:
    from agent.gatp import GatpRuntime
    from transport.backend import SessionConfig, open_backend

    p = argparse.ArgumentParser(prog="python -m agent.round_node")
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
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    scen = json.loads(open(args.scenario).read())
    robots, goals = np.array(scen["robots"]), np.array(scen["goals"])
    backend = open_backend(SessionConfig(listen=tuple(args.listen), connect=tuple(args.connect), lease_ms=1000))
    if args.delay or args.jitter or args.loss:
        from transport.impair import Impaired, LinkImpairment

        backend = Impaired(backend, args.id, {"emb": LinkImpairment(args.delay, args.jitter, args.loss)},
                           time.monotonic, seed=args.seed)
    rt = GatpRuntime.load(args.bundle)
    node = RoundNode(backend, args.swarm, args.id, rt, RoundConfig(period_s=args.period,
                                                                   layer_deadline_s=args.deadline),
                     swarm_clock=lambda: time.time() + args.clock_offset)
    node.die_at_s = args.die_at
    node.linger_s = args.linger
    res = asyncio.run(node.run(robots[args.id], goals, rounds=args.rounds, expect_peers=len(robots) - 1,
                               wait_peers_s=10.0, start_at_s=args.start_at))
    out = [{"round": r.round_id, "s_tilde": r.s_tilde.tolist(),
            "layers": [{"received": s.received, "expected": s.expected, "comm_delay_s": s.comm_delay_s,
                        "timed_out": s.timed_out} for s in r.layers]} for r in res]
    with open(args.out, "w") as f:
        json.dump({"id": args.id, "results": out, "rejected": node.rejected.counts,
                   "liveliness": node.liveliness_events}, f)
    backend.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
