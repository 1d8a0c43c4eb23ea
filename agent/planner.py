"""Subgoal planners the daemon runs every planning period, behind one small interface.

``gatp``: the paper's decentralized GATP (Algorithm 1) — the round engine over the
transport, one round per period of the swarm clock, embeddings exchanged with the M
nearest neighbours seen in the beacons. ``hungarian``: a baseline that needs no trained
model — each daemon solves the minimum-distance assignment on the positions in its own
beacons and flies toward its share; daemons that see the same beacons agree. Both return
the subgoal (north, east) in the swarm frame, within S_p of the robot.

The live daemon runs either behind :class:`OffLoopPlanner`: the planner's ticks on one worker
thread, so an inference that takes long (a slow flight computer, a loaded core) never holds the
control loop that shares its asyncio loop (docs/faults.md, scenario 15).
"""

from __future__ import annotations

import logging
import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from agent.observation import ObservationSpec, build_observation, neighbour_graph, subgoal_from_output
from agent.rounds import RoundConfig, RoundEngine, RoundResult, round_id
from agent.telemetry import Histogram
from transport import keys
from transport.backend import InboxSubscription
from transport.counters import RejectCounter
from transport.wire import Embedding, WireError, decode, encode

log = logging.getLogger("swarmd.agent")
# while a planner tick runs on the worker, the loop looks for its result this often (between control ticks)
OFF_LOOP_POLL_S = 0.005


def clamp_norm(v: np.ndarray, max_norm: float) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, max_norm / np.maximum(n, 1e-12))


def hungarian_targets(pos: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Goal assigned to each robot by minimum total Euclidean distance (unassigned: own position)."""
    cost = np.linalg.norm(pos[:, None, :] - goals[None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    target = pos.copy()
    target[rows] = goals[cols]
    return target


@dataclass
class PlanStats:
    """The paper's Table I per daemon: counters, and histograms of round time, inference and per-layer
    comm delay (ms; constant memory, agent/telemetry.py)."""
    rounds: int = 0
    layers_full: int = 0
    layers_total: int = 0
    round_ms: Histogram = field(default_factory=Histogram)
    inference_ms: Histogram = field(default_factory=Histogram)
    comm_delay_ms: Histogram = field(default_factory=Histogram)
    # why layers went without a neighbour, by cause (agent.rounds.MISS_CAUSES): the round engine's live counts
    misses: dict = field(default_factory=dict)

    def add(self, r: RoundResult) -> None:
        self.rounds += 1
        self.round_ms.add(1e3 * (r.finished_s - r.started_s))
        self.inference_ms.add(1e3 * (r.encode_s + r.decode_s + sum(s.inference_s for s in r.layers)))
        for s in r.layers:
            self.layers_total += 1
            self.layers_full += s.received == s.expected
            self.comm_delay_ms.add(1e3 * s.comm_delay_s)

    def as_dict(self) -> dict:
        q = lambda h, p: None if (v := h.quantile(p)) is None else round(v, 3)  # noqa: E731
        return {"rounds": self.rounds, "layers_full_fraction": round(self.layers_full / self.layers_total, 4)
                if self.layers_total else None,
                "round_ms_median": q(self.round_ms, 0.5), "round_ms_p99": q(self.round_ms, 0.99),
                "inference_ms_median": q(self.inference_ms, 0.5),
                "comm_delay_ms_median": q(self.comm_delay_ms, 0.5), "comm_delay_ms_p99": q(self.comm_delay_ms, 0.99),
                "layer_misses": dict(self.misses)}

    def status_info(self) -> dict:
        """The same, flattened for the status key (scalars only; -1 where nothing was measured yet)."""
        d = self.as_dict()
        pick = {"layers_full": "layers_full_fraction", "round_ms_p50": "round_ms_median",
                "round_ms_p99": "round_ms_p99", "comm_ms_p50": "comm_delay_ms_median",
                "comm_ms_p99": "comm_delay_ms_p99", "infer_ms_p50": "inference_ms_median"}
        return {k: -1.0 if d[v] is None else float(d[v]) for k, v in pick.items()}

    def log_line(self) -> str:
        d = self.as_dict()
        f = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
        full = "-" if d["layers_full_fraction"] is None else f"{100 * d['layers_full_fraction']:.1f} %"
        return (f"{self.rounds} rounds, layers with every neighbour {full}, comm delay per layer p50/p99 "
                f"{f(d['comm_delay_ms_median'])}/{f(d['comm_delay_ms_p99'])} ms, round p50/p99 "
                f"{f(d['round_ms_median'])}/{f(d['round_ms_p99'])} ms, inference p50 {f(d['inference_ms_median'])} ms")


def round_inputs(spec: ObservationSpec, m: int, own_ne_m, peers_ne_m: dict[int, np.ndarray], goals_ne_m):
    """(observation, neighbour ids with -1 for empty slots) for a round started now."""
    ids = sorted(peers_ne_m)
    pos = np.array([own_ne_m] + [peers_ne_m[j] for j in ids], dtype=float).reshape(-1, 2)
    idx, mask = neighbour_graph(pos, m)
    nb = [ids[int(k) - 1] if ok else -1 for k, ok in zip(idx[0], mask[0])]
    return build_observation(spec, own_ne_m, goals_ne_m, pos[1:]), nb


def feed_embeddings(sub, engine: RoundEngine, own_id: int, features: int, rejected: RejectCounter,
                    now_s: float) -> list[Embedding]:
    """Drain the embedding subscription into the round engine: validated, own echoes and wrong shapes dropped.
    Returns the messages handed to the engine (the transport benchmark reads their stamps)."""
    accepted = []
    for key, payload in sub.drain():
        try:
            _, _, ident = keys.parse(key)
            msg = decode(payload, expected=Embedding, key_id=ident)
        except (WireError, ValueError) as e:
            rejected.add(getattr(e, "kind", "bad_key"), now_s, key)
            continue
        if msg.vehicle_id == own_id:
            continue
        if msg.h.shape != (features,):
            rejected.add("shape", now_s, key)
            continue
        engine.on_embedding(msg)
        accepted.append(msg)
    return accepted


def next_round_s(now_s: float, t_swarm_s: float, period_s: float) -> float:
    """The next round boundary of the swarm clock, on the local monotonic clock."""
    return now_s + (round_id(t_swarm_s, period_s) + 1) * period_s - t_swarm_s


class HungarianPlanner:
    kind = "hungarian"

    def __init__(self, vehicle_id: int, period_s: float, spatial_horizon_m: float) -> None:
        self.id = vehicle_id
        self.period_s = period_s
        self.s_p = spatial_horizon_m
        self.stats = PlanStats()
        self._last_round: int | None = None
        self.inbox = None  # nothing arrives: only the round boundary wakes this planner
        self.last_neighbours: tuple[int, ...] = ()  # no communication graph: every peer's position, no messages

    def next_event_s(self, now_s: float, t_swarm_s: float) -> float:
        """When (local monotonic) this planner next has work: the next round boundary."""
        return next_round_s(now_s, t_swarm_s, self.period_s)

    def tick(self, now_s: float, t_swarm_s: float, own_ne_m: np.ndarray, peers_ne_m: dict[int, np.ndarray],
             goals_ne_m: np.ndarray) -> np.ndarray | None:
        rid = round_id(t_swarm_s, self.period_s)
        if rid == self._last_round:
            return None
        self._last_round = rid
        ids = [self.id] + sorted(peers_ne_m)
        pos = np.array([own_ne_m] + [peers_ne_m[j] for j in ids[1:]], dtype=float)
        t0 = time.perf_counter()
        target = hungarian_targets(pos, np.asarray(goals_ne_m, dtype=float))[0]
        self.stats.rounds += 1
        self.stats.inference_ms.add(1e3 * (time.perf_counter() - t0))
        return own_ne_m + clamp_norm(target - own_ne_m, self.s_p)

    def close(self) -> None:
        pass


class GatpPlanner:
    """The round engine over a transport backend (embeddings on ``swarmd/<swarm>/emb/<id>``)."""

    kind = "gatp"

    def __init__(self, backend, swarm: str, vehicle_id: int, runtime, cfg: RoundConfig,
                 spatial_horizon_m: float, *, wake: str = "arrival") -> None:
        if wake not in ("arrival", "tick"):
            raise ValueError(f"wake must be 'arrival' or 'tick', got {wake!r}")
        self.backend = backend
        self.id = vehicle_id
        self.runtime = runtime
        self.cfg = cfg
        self.s_p = spatial_horizon_m
        self.engine = RoundEngine(vehicle_id, runtime, cfg)
        # "arrival": Zenoh's thread queues embeddings and wakes the daemon's loop between control
        # ticks, so a layer is computed when its last neighbour arrives (docs/transport.md);
        # "tick": they wait in a ring until the next control tick drains it
        if wake == "arrival":
            self.inbox = self._sub = InboxSubscription(backend, keys.all_of(swarm, "emb"))
        else:
            self.inbox = None
            self._sub = backend.subscribe(keys.all_of(swarm, "emb"), capacity=4096)
        self._key = keys.key(swarm, "emb", vehicle_id)
        self.rejected = RejectCounter(f"vehicle {vehicle_id} embeddings")
        self.spec = ObservationSpec(world_m=runtime.info.world_m, n_goals=runtime.info.n_goals,
                                    n_robots=runtime.info.n_robots, n_neighbours=runtime.info.neighbours)
        self.stats = PlanStats(misses=self.engine.miss_causes)
        self._started: set[int] = set()
        self._own_at_start: dict[int, np.ndarray] = {}
        self.last_neighbours: tuple[int, ...] = ()  # the M neighbours of the last round started (the viewer's graph)

    def _publish(self, msgs: list[Embedding]) -> None:
        for m in msgs:
            self.backend.publish(self._key, encode(m))

    def next_event_s(self, now_s: float, t_swarm_s: float) -> float:
        """When (local monotonic) this planner next has work: a round boundary or a layer deadline."""
        due = [next_round_s(now_s, t_swarm_s, self.cfg.period_s), self.engine.next_deadline_s()]
        if self.inbox is not None:
            due.append(self.inbox.next_release_s())  # an impaired link holds what has arrived
        return min(t for t in due if t is not None)

    def tick(self, now_s: float, t_swarm_s: float, own_ne_m: np.ndarray, peers_ne_m: dict[int, np.ndarray],
             goals_ne_m: np.ndarray) -> np.ndarray | None:
        rid = round_id(t_swarm_s, self.cfg.period_s)
        if rid not in self._started:
            self._started.add(rid)
            self._started = {r for r in self._started if r > rid - 8}
            obs, nb = round_inputs(self.spec, self.runtime.info.neighbours, own_ne_m, peers_ne_m, goals_ne_m)
            self.last_neighbours = tuple(int(j) for j in nb if j >= 0)
            self._own_at_start[rid] = np.asarray(own_ne_m, dtype=float).copy()
            self._publish(self.engine.start_round(rid, obs, nb, now_s, t_swarm_s))
        feed_embeddings(self._sub, self.engine, self.id, self.runtime.info.features, self.rejected, now_s)
        out, done = self.engine.poll(now_s, t_swarm_s)
        self._publish(out)
        sub = None
        for r in done:
            self.stats.add(r)
            start = self._own_at_start.pop(r.round_id, own_ne_m)
            # the subgoal is relative to where the robot was when the round observed it
            sub = subgoal_from_output(start, r.s_tilde.reshape(-1)[:2], self.s_p)
        for old in [k for k in self._own_at_start if k < rid - 8]:
            del self._own_at_start[old]
        return sub

    def close(self) -> None:
        self._sub.close()


class SlowedInference:
    """Fault injection (docs/faults.md, scenario 15): every inference call of ``runtime`` (GATP encode, layer,
    decode) takes ``delay_s`` longer, as on a slow or loaded flight computer."""

    def __init__(self, runtime, delay_s: float) -> None:
        self._rt, self.delay_s, self.info = runtime, delay_s, runtime.info

    def _slow(self, fn, *args):
        time.sleep(self.delay_s)
        return fn(*args)

    def encode(self, obs):
        return self._slow(self._rt.encode, obs)

    def layer(self, l, h0, h, h_nbrs, mask):
        return self._slow(self._rt.layer, l, h0, h, h_nbrs, mask)

    def decode(self, h):
        return self._slow(self._rt.decode, h)


class OffLoopPlanner:
    """A planner's ticks on one worker thread. ``tick`` never blocks: it hands the inputs to the worker when
    the worker is free and returns the subgoal of the tick that finished last (None while none has). While a
    tick runs, the loop goes on flying (the last subgoal is kept) and later ticks are skipped, counted in
    ``busy_ticks``; an exception in the worker is counted in ``errors`` and logged, never raised into the loop.
    Only the worker touches the wrapped planner while a tick runs (``busy``)."""

    def __init__(self, planner) -> None:
        self._inner = planner
        self.kind = planner.kind
        self.stats = planner.stats
        self.inbox = planner.inbox
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="swarmd-planner")
        self._job: Future | None = None
        self._ready: np.ndarray | None = None  # a finished tick's subgoal, not yet handed over
        self.busy_ticks = 0
        self.errors = 0
        self.tick_s_max = 0.0

    @property
    def busy(self) -> bool:
        return self._job is not None and not self._job.done()

    def _run(self, *args):
        t0 = time.perf_counter()
        try:
            return self._inner.tick(*args)
        finally:
            self.tick_s_max = max(self.tick_s_max, time.perf_counter() - t0)

    def _settle(self) -> None:
        """Take a finished tick's subgoal (kept until handed over) or count its exception."""
        if self._job is None or not self._job.done():
            return
        job, self._job = self._job, None
        try:
            sub = job.result()
        except Exception as e:  # noqa: BLE001 - a planner fault must not stop the control loop
            self.errors += 1
            log.error("planner tick failed (%s: %s); the last subgoal is kept", type(e).__name__, e)
            return
        if sub is not None:
            self._ready = sub

    def tick(self, now_s: float, t_swarm_s: float, own_ne_m: np.ndarray, peers_ne_m: dict[int, np.ndarray],
             goals_ne_m: np.ndarray) -> np.ndarray | None:
        self._settle()
        if self.busy:
            self.busy_ticks += 1
            return None
        sub, self._ready = self._ready, None
        self._job = self._pool.submit(self._run, now_s, t_swarm_s, np.array(own_ne_m, dtype=float),
                                      {j: np.array(p, dtype=float) for j, p in peers_ne_m.items()},
                                      np.array(goals_ne_m, dtype=float))
        return sub

    def next_event_s(self, now_s: float, t_swarm_s: float) -> float:
        """Never while the worker runs (the daemon looks again every OFF_LOOP_POLL_S); now, when a subgoal waits to
        be handed over; else the wrapped planner's (read on the loop: the worker is idle)."""
        self._settle()
        if self.busy:
            return math.inf
        if self._ready is not None:
            return now_s
        return self._inner.next_event_s(now_s, t_swarm_s)

    @property
    def last_neighbours(self) -> tuple[int, ...]:
        return self._inner.last_neighbours  # a tuple the worker replaces whole: safe to read from the loop

    def as_dict(self) -> dict:
        return {"off_loop": True, "busy_ticks": self.busy_ticks, "errors": self.errors,
                "tick_ms_max": round(1e3 * self.tick_s_max, 3)}

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._inner.close()
