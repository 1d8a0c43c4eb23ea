"""In-process flight harness: the built-in simulator and N flight sessions on one virtual clock.

The same sans-I/O cores as the real daemons (PX4 link, controller, session) exchange
real MAVLink bytes with the simulator's endpoints, but time is a float advanced in
10 ms steps, so scenarios run faster than real time and deterministically (apart from
solve times). Neighbour states come from the simulator's ground truth with a
configurable age. Real-time tests over UDP use ``swarmd fly`` processes instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flight.controller import ControllerConfig, FlightController
from flight.link import SWARM_PX4_PARAMS, LinkConfig, Px4Link
from flight.neighbours import NeighbourMode, NeighbourState
from flight.nmpc import EcbfNmpc
from flight.vehicle import FlightSession, Phase
from sim.config import SimConfig
from sim.world import SimWorld


@dataclass
class Trace:
    t_s: list = field(default_factory=list)
    pos_ned_m: list = field(default_factory=list)  # ground truth, (n, 3) per sample
    min_sep_m: list = field(default_factory=list)


class LoopbackFlight:
    def __init__(self, sim_cfg: SimConfig, ctrl_cfg: ControllerConfig | None = None, *,
                 tick_hz: float = 100.0, neighbour_age_s: float = 0.0, nmpc: EcbfNmpc | None = None,
                 set_params: tuple[tuple[str, float], ...] = SWARM_PX4_PARAMS) -> None:
        ctrl_cfg = ctrl_cfg or ControllerConfig()
        self.world = SimWorld(sim_cfg)
        self.tick_s = 1.0 / tick_hz
        self.neighbour_age_s = neighbour_age_s
        self.now_s = 0.0
        proto = nmpc or EcbfNmpc(self.world.airframe, ctrl_cfg.nmpc)
        self.sessions = []
        for i in range(sim_cfg.vehicles):
            nm = proto if i == 0 else proto.clone()
            # the simulator starts with PX4's defaults; the swarm's parameters are set as a user sets them
            link = Px4Link(LinkConfig(sysid=i + 1, origin_ned_m=tuple(self.world.spawn_ned_m[i]),
                                      set_params=set_params))
            self.sessions.append(FlightSession(link, FlightController(ctrl_cfg, self.world.airframe, nmpc=nm)))
        self.trace = Trace()
        self._history: list[tuple[float, np.ndarray, np.ndarray]] = []
        # a frozen vehicle's daemon neither receives nor ticks, and its neighbours keep only the state it last
        # published (what a SIGSTOPped daemon leaves behind): vehicle index -> that state
        self.frozen: dict[int, NeighbourState] = {}

    def freeze(self, i: int) -> None:
        """Stop vehicle i's daemon (faults: a hung or SIGSTOPped companion); PX4 is left to its failsafe."""
        self.frozen[i] = self._neighbours((i + 1) % len(self.sessions))[i]

    def resume(self, i: int) -> None:
        self.frozen.pop(i, None)

    def _neighbours(self, i: int) -> dict[int, NeighbourState]:
        t_obs = self.now_s - self.neighbour_age_s
        hist = [h for h in self._history if h[0] <= t_obs + 1e-9]
        if not hist:
            return {}
        t, pos, vel = hist[-1]
        return {j: self.frozen.get(j) or NeighbourState(j, tuple(pos[j]), tuple(vel[j]), t, NeighbourMode.GROUND_TRUTH)
                for j in range(len(pos)) if j != i}

    def step(self) -> None:
        self.now_s += self.tick_s
        w = self.world
        w.advance(self.now_s)
        s = w.truth
        self._history.append((self.now_s, s.pos_ned_m.copy(), s.vel_ned_mps.copy()))
        if len(self._history) > 200:
            del self._history[:100]
        for i, data in w.poll(self.now_s):
            if i not in self.frozen:
                self.sessions[i].receive(data, self.now_s)
        for i, ses in enumerate(self.sessions):
            if i in self.frozen:
                continue
            for data in ses.tick(self.now_s, self.now_s, self._neighbours(i)):
                w.receive(i, data, self.now_s)
        self.trace.t_s.append(self.now_s)
        self.trace.pos_ned_m.append(s.pos_ned_m.copy())

    def run_for(self, duration_s: float, until=None) -> bool:
        end = self.now_s + duration_s
        while self.now_s < end:
            self.step()
            if until is not None and until():
                return True
        return until is None

    def wait_phase(self, phase: Phase, timeout_s: float = 10.0) -> bool:
        return self.run_for(timeout_s, lambda: all(s.phase is phase for s in self.sessions))

    def takeoff(self, alt_m: float, timeout_s: float = 15.0) -> bool:
        if not self.wait_phase(Phase.READY, 5.0):
            return False
        for s in self.sessions:
            s.takeoff(self.now_s, alt_m)
        return self.wait_phase(Phase.FLYING, timeout_s)

    def goto(self, targets_ned_m) -> None:
        for s, t in zip(self.sessions, targets_ned_m):
            s.goto(self.now_s, t)
