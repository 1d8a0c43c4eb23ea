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


LADDER_PORTS = {"bind_base_port": 33200, "send_base_port": 33250, "feed.base_port": 33300}


@dataclass(frozen=True)
class LadderLanding:
    """One landing flown by the failure ladder alone (``ladder_landing``)."""

    seed: int
    end: str  # the session's phase at the end: landed, external (PX4 took it), or where it stood at the timeout
    to_disarm_s: float  # from the first failed solve
    armed: bool
    touchdown_max_mps: float  # the largest true speed, every axis, over every ground contact
    v_down_mps: float | None  # at the first contact, truth
    v_horizontal_mps: float | None
    texts: tuple[str, ...]  # the session's events from the first failure on

    @property
    def contact_found(self) -> bool:
        return any(t.startswith("ground contact") for t in self.texts)

    @property
    def px4_land(self) -> bool:
        return any("PX4's Land" in t for t in self.texts)

    def record(self) -> dict:
        return {"seed": self.seed, "end": self.end, "to_disarm_s": round(self.to_disarm_s, 2), "armed": self.armed,
                "contact_found": self.contact_found, "px4_land": self.px4_land,
                "touchdown_max_mps": round(self.touchdown_max_mps, 3),
                "v_down_mps": None if self.v_down_mps is None else round(self.v_down_mps, 3),
                "v_horizontal_mps": None if self.v_horizontal_mps is None else round(self.v_horizontal_mps, 3)}


def ladder_landing(seed: int, rate_hz: float, estimator: str = "mocap", skip_slots: int = 0,
                   timeout_s: float = 60.0) -> LadderLanding:
    """One vehicle, realism on (gusts), hovering at 2 m; then every solve fails: shifted, braking for
    ``ladder.brake_s``, and the LANDING rung's braking descent down to the landing's contact test and disarm.
    ``skip_slots``: the session ticks once every ``skip_slots + 1`` slots of ``rate_hz`` (a loaded host that skips
    slots), its controller still configured for ``rate_hz``."""
    from sim.config import load_sim_config
    cfg = load_sim_config(vehicles=1, **LADDER_PORTS, **{"realism.enabled": True, "realism.seed": seed,
                                                          "realism.estimator": estimator})
    h = LoopbackFlight(cfg, ControllerConfig(rate_hz=rate_hz), tick_hz=rate_hz / (1 + skip_slots))
    s = h.sessions[0]
    if not h.takeoff(2.0):
        raise RuntimeError(f"ladder_landing: seed {seed} did not take off")
    h.run_for(2.0)
    s.take_events()
    s.ctrl.inject_failures = 10 ** 9
    t0, first = h.now_s, []
    truth = h.world.truth
    while h.now_s - t0 < timeout_s and s.phase not in (Phase.LANDED, Phase.EXTERNAL):
        v0, was_down = truth.vel_ned_mps[0].copy(), bool(truth.on_ground[0])
        h.step()
        if not first and not was_down and truth.on_ground[0]:
            first.append(v0)
    return LadderLanding(seed, s.phase.value, h.now_s - t0, bool(h.world.commanders[0].armed),
                         float(h.world.max_touchdown_speed_mps[0]),
                         float(first[0][2]) if first else None,
                         float(np.linalg.norm(first[0][:2])) if first else None,
                         tuple(e.text for e in s.take_events()))
