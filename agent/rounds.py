"""Decentralized GATP rounds (the paper's Algorithm 1, made robust), sans-I/O.

Each planning period starts round r = floor(t_swarm / T_plan). Per robot:
    layer 0: encode -> publish h^0 (layer=0)
    layer l: collect h^l from the M neighbours chosen at round start until all arrived or
             the layer deadline passed; aggregate what arrived (masked), publish h^{l+1}
    after L layers: decode -> subgoal
Rounds may overlap (delays beyond the period): state is kept per round, messages carry
(sender, round, layer) and are filed by them; messages of rounds older than the oldest
round still computing are discarded. Time is injected (``now_s``, local monotonic).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from transport.wire import Embedding

DEFAULT_DEADLINE_S = 0.1  # how long a layer waits for its neighbours (docs/design.md §5)
GATP_EXCHANGES = 2  # h0 and h1 cross the network each round (L = 2 layers)


def delay_settings(total_delay_s: float, layers: int = GATP_EXCHANGES) -> tuple[float, float]:
    """(one-way delay per message, layer deadline) for a total comm delay D = L d (docs/design.md §6):
    each of the L exchanges of a round is delayed d = D / L, and a layer waits d plus the default
    deadline as margin: the paper's "wait, then use outdated information" (docs/design.md §5)."""
    d = total_delay_s / layers
    return d, d + DEFAULT_DEADLINE_S


# why a neighbour's embedding was missing when a layer was aggregated (RoundEngine.miss_causes):
# - sender_late: it came later, published after our deadline (the sender was behind: its own layer waited, it
#   started the round late, or it woke late);
# - arrived_late: it came later, published before our deadline (in transit, or this node woke late to read it);
# - not_started: nothing of that round ever came from it (start-up skew, its mission ended, or not yet begun);
# - lost: other layers of that round came from it, this one never did.
MISS_CAUSES = ("sender_late", "arrived_late", "not_started", "lost")
MISS_WAIT_PERIODS = 2  # a miss still unexplained this many planning periods on is decided (not_started or lost)


@dataclass(frozen=True)
class RoundConfig:
    period_s: float = 0.5
    layer_deadline_s: float = DEFAULT_DEADLINE_S
    max_future_rounds: int = 4  # messages for rounds we have not started yet are kept this far ahead

    def __post_init__(self) -> None:
        if self.period_s <= 0 or self.layer_deadline_s <= 0:
            raise ValueError("period_s and layer_deadline_s must be > 0")


@dataclass
class LayerStats:
    round_id: int
    layer: int
    received: int
    expected: int
    comm_delay_s: float  # from publishing our h^l to aggregating
    inference_s: float
    timed_out: bool
    missing: tuple[int, ...] = ()  # the expected neighbours aggregated without (RoundEngine.miss_causes says why)


@dataclass
class RoundResult:
    round_id: int
    s_tilde: np.ndarray
    started_s: float
    finished_s: float
    layers: list[LayerStats]
    encode_s: float
    decode_s: float


@dataclass
class _Round:
    round_id: int
    neighbours: list[int]  # M slots, -1 = no neighbour
    h0: np.ndarray
    h: np.ndarray
    layer: int  # the layer whose neighbour embeddings we are collecting
    layer_started_s: float
    started_s: float
    encode_s: float
    stats: list = field(default_factory=list)


class RoundEngine:
    def __init__(self, vehicle_id: int, planner, cfg: RoundConfig = RoundConfig(), clock=None) -> None:
        self.vehicle_id = vehicle_id
        self.planner = planner  # encode / layer / decode (agent.gatp.GatpRuntime)
        self.cfg = cfg
        self.layers = planner.info.layers
        self.m = planner.info.neighbours
        self._rounds: dict[int, _Round] = {}
        self._inbox: dict[tuple[int, int], dict[int, np.ndarray]] = {}  # (round, layer) -> sender -> h
        self._seq = 0
        self._clock = clock  # for inference timing only; defaults to time.perf_counter
        self.discarded_old = 0
        self.discarded_future = 0
        self.unexpected_sender = 0
        # why a layer was aggregated without a neighbour, one count per (round, layer, neighbour) missed
        # (MISS_CAUSES); decided when its message comes late, or when its round can no longer get one
        self.miss_causes = dict.fromkeys(MISS_CAUSES, 0)
        self._missed: dict[tuple[int, int, int], float] = {}  # (round, layer, sender) -> our deadline (swarm s)
        self._heard: dict[int, set[int]] = {}  # round -> senders heard from in it (any layer, late ones too)

    def _now(self) -> float:
        if self._clock is None:
            import time

            return time.perf_counter()
        return self._clock()

    def _message(self, round_id: int, layer: int, h: np.ndarray, stamp_s: float) -> Embedding:
        self._seq += 1
        return Embedding(self.vehicle_id, round_id, layer, self._seq, stamp_s, np.asarray(h, dtype=np.float32))

    @property
    def active_rounds(self) -> list[int]:
        return sorted(self._rounds)

    def next_deadline_s(self) -> float | None:
        """The earliest instant (local monotonic) at which a layer times out; None with no round active.
        An event-driven adapter sleeps until then unless a message arrives first."""
        if not self._rounds:
            return None
        return min(r.layer_started_s for r in self._rounds.values()) + self.cfg.layer_deadline_s

    def start_round(self, round_id: int, obs: np.ndarray, neighbours: list[int], now_s: float,
                    stamp_s: float) -> list[Embedding]:
        if round_id in self._rounds:
            return []
        ids = list(neighbours)[: self.m] + [-1] * max(0, self.m - len(neighbours))
        t0 = self._now()
        h0 = self.planner.encode(obs)
        enc = self._now() - t0
        self._rounds[round_id] = _Round(round_id, ids, h0, h0, 0, now_s, now_s, enc)
        return [self._message(round_id, 0, h0, stamp_s)]

    def on_embedding(self, msg: Embedding) -> None:
        self._heard.setdefault(msg.round_id, set()).add(msg.vehicle_id)
        deadline = self._missed.pop((msg.round_id, msg.layer, msg.vehicle_id), None)
        if deadline is not None:  # a message we aggregated without: it came late (and is dropped below)
            self.miss_causes["sender_late" if msg.stamp_s > deadline else "arrived_late"] += 1
        oldest = min(self._rounds) if self._rounds else None
        if oldest is not None and msg.round_id < oldest:
            self.discarded_old += 1
            return
        newest = max(self._rounds) if self._rounds else msg.round_id
        if msg.round_id > newest + self.cfg.max_future_rounds:
            self.discarded_future += 1
            return
        r = self._rounds.get(msg.round_id)
        if r is not None and (msg.vehicle_id not in r.neighbours or msg.layer < r.layer):
            self.unexpected_sender += 1  # not one of our neighbours, or a layer we already aggregated
            return
        self._inbox.setdefault((msg.round_id, msg.layer), {})[msg.vehicle_id] = msg.h

    def poll(self, now_s: float, stamp_s: float) -> tuple[list[Embedding], list[RoundResult]]:
        out: list[Embedding] = []
        done: list[RoundResult] = []
        for rid in sorted(self._rounds):
            r = self._rounds[rid]
            while r.layer < self.layers:
                inbox = self._inbox.get((rid, r.layer), {})
                expected = [j for j in r.neighbours if j >= 0]
                complete = all(j in inbox for j in expected)
                timed_out = now_s - r.layer_started_s >= self.cfg.layer_deadline_s
                if not (complete or timed_out):
                    break
                nbrs = np.zeros((self.m, r.h0.shape[0]), dtype=np.float32)
                mask = np.zeros(self.m, dtype=np.float32)
                for k, j in enumerate(r.neighbours):
                    if j >= 0 and j in inbox:
                        nbrs[k] = inbox[j]
                        mask[k] = 1.0
                t0 = self._now()
                r.h = self.planner.layer(r.layer, r.h0, r.h, nbrs, mask)
                inf = self._now() - t0
                missing = tuple(j for j in expected if j not in inbox)
                for j in missing:
                    self._missed[(rid, r.layer, j)] = stamp_s
                r.stats.append(LayerStats(rid, r.layer, int(mask.sum()), len(expected), now_s - r.layer_started_s,
                                          inf, timed_out and not complete, missing))
                self._inbox.pop((rid, r.layer), None)
                r.layer += 1
                r.layer_started_s = now_s
                if r.layer < self.layers:
                    out.append(self._message(rid, r.layer, r.h, stamp_s))
            if r.layer >= self.layers:
                t0 = self._now()
                s = self.planner.decode(r.h)
                dec = self._now() - t0
                done.append(RoundResult(rid, s, r.started_s, now_s, r.stats, r.encode_s, dec))
                del self._rounds[rid]
        if self._rounds:  # drop inbox entries of rounds that can no longer be used
            oldest = min(self._rounds)
            for key in [k for k in self._inbox if k[0] < oldest]:
                del self._inbox[key]
        elif done:
            newest = max(d.round_id for d in done)
            for key in [k for k in self._inbox if k[0] <= newest]:
                del self._inbox[key]
        self._close_misses(stamp_s)
        return out, done

    def _close_misses(self, stamp_s: float) -> None:
        """Misses whose message can no longer come (MISS_WAIT_PERIODS rounds on): the sender never started that
        round (start-up skew, its mission ended or not begun), or sent some of its layers and not this one."""
        horizon = round_id(stamp_s, self.cfg.period_s) - MISS_WAIT_PERIODS
        for key in [k for k in self._missed if k[0] < horizon]:
            del self._missed[key]
            self.miss_causes["lost" if key[2] in self._heard.get(key[0], ()) else "not_started"] += 1
        for rid in [k for k in self._heard if k < horizon]:
            del self._heard[rid]

    def open_misses(self) -> int:
        """Misses not yet explained (their message may still come)."""
        return len(self._missed)


def round_id(t_swarm_s: float, period_s: float) -> int:
    return int(np.floor(t_swarm_s / period_s))
