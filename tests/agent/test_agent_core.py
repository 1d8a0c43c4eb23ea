"""The daemon's decisions (agent.daemon.Agent) on a virtual clock: the in-process simulator and flight
sessions (stress.flight_lockstep), the in-memory transport backend, the assignment planner."""

import itertools

import numpy as np
import pytest

from agent.config import load_agent_config
from agent.daemon import Agent
from agent.mission import MissionPlan, Stage
from agent.planner import HungarianPlanner
from flight.controller import ControllerConfig
from flight.nmpc import NmpcConfig
from flight.vehicle import Phase
from sim.config import load_sim_config
from stress.flight_lockstep import LoopbackFlight
from transport import keys
from transport.backend import MemoryBackend
from transport.wire import Command, Status, decode, encode

_hubs = itertools.count()


class AgentLoop:
    def __init__(self, spawn_ne, *, battery_land_pct=20.0, drain=1.0, realism=False, bundle=None,
                 config: dict | None = None) -> None:
        self.hub = f"agent-core-{next(_hubs)}"
        n = len(spawn_ne)
        sim = load_sim_config(vehicles=n, spawn_ne_m=tuple(map(tuple, spawn_ne)),
                              **{"realism.enabled": realism, "realism.battery_drain_scale": drain,
                                 "realism.gust_sigma_mps": 0.0, "feed.enabled": False})
        self.fl = LoopbackFlight(sim, ControllerConfig(rate_hz=25.0, nmpc=NmpcConfig(nodes=10)), tick_hz=25.0)
        self.bus = MemoryBackend(self.hub)
        self.agents = []
        for i in range(n):
            cfg = load_agent_config(None, id=i + 1, swarm="t", **{"transport.backend": "memory",
                                                                  "safety.battery_land_pct": battery_land_pct,
                                                                  **(config or {})})
            be = MemoryBackend(self.hub)
            if bundle is None:
                planner = HungarianPlanner(i + 1, cfg.planner.period_s, cfg.planner.spatial_horizon_m)
            else:
                from agent.daemon import make_planner

                planner = make_planner(load_agent_config(None, id=i + 1, swarm="t", **{
                    "transport.backend": "memory", "planner.kind": "gatp", "planner.bundle": str(bundle)}), be)
            self.agents.append(Agent(cfg, be, self.fl.sessions[i], planner, swarm_clock=lambda: self.fl.now_s))
        self.alive = [True] * n
        self._cmd_seq = 0

    def mission(self, goals_ne, time_limit_s=60.0, altitude_m=2.0, signer=None, mission_id="m-test") -> MissionPlan:
        plan = MissionPlan(mission_id, (Stage("file", np.asarray(goals_ne, dtype=float), time_limit_s),), altitude_m)
        rec = plan.to_wire(1, self.fl.now_s)
        self.bus.publish(keys.key("t", "mission", 0), encode(signer.sign(rec) if signer is not None else rec))
        return plan

    def command(self, target: int, cmd: str, signer=None) -> Command:
        self._cmd_seq += 1
        rec = Command(target, self._cmd_seq, self.fl.now_s, cmd, "test")
        rec = signer.sign(rec) if signer is not None else rec
        self.bus.publish(keys.key("t", "cmd", 0), encode(rec))
        return rec

    def step(self) -> None:
        self.fl.step()
        for i, a in enumerate(self.agents):
            if self.alive[i]:
                for data in a.tick(self.fl.now_s):
                    self.fl.world.receive(i, data, self.fl.now_s)

    def run(self, seconds: float, until=None) -> bool:
        end = self.fl.now_s + seconds
        while self.fl.now_s < end:
            self.step()
            if until is not None and until():
                return True
        return until is None

    def phase(self, i: int) -> Phase:
        return self.fl.sessions[i].phase

    def events(self, i: int, kind: str) -> list[str]:
        return [e["text"] for e in self.agents[i].report.events if e["kind"] == kind]


def test_takes_off_on_a_mission_flies_it_and_holds_when_complete():
    lp = AgentLoop([(5.0, 5.0), (5.0, 9.0)])
    lp.run(3.0)
    assert lp.phase(0) is Phase.READY  # no mission, no take-off
    lp.mission([(8.0, 5.0), (8.0, 9.0)])
    assert lp.run(40.0, until=lambda: all(a.mission_done for a in lp.agents))
    assert [a.report.outcome for a in lp.agents] == ["complete", "complete"]
    assert all(lp.phase(i) is Phase.FLYING for i in range(2))  # mission_end = hold
    assert lp.agents[0].planner.stats.rounds > 5
    # it holds on the goal it covers, not where it happened to brake: in 3-D, on the truth, well inside c
    lp.run(5.0)
    err = np.linalg.norm(lp.fl.world.truth.pos_ned_m - [[8, 5, -2], [8, 9, -2]], axis=1)  # ground at z = 0
    assert err.max() < 0.1, err
    # coverage was judged in 3-D: each daemon sees itself and its neighbour with the height its beacon carries
    for i, a in enumerate(lp.agents):
        robots = a.robots_nea(lp.fl.now_s)
        assert robots.shape == (2, 3) and np.abs(robots[:, 2] - 2.0).max() < 0.1, robots
        assert np.abs(robots[0, :2] - [[8, 5], [8, 9]][i]).max() < 0.1


def test_a_stage_is_not_covered_by_a_vehicle_flying_over_its_goal():
    """docs/design.md §6: within c in 3-D. Both vehicles on their goals horizontally, one 0.5 m above its
    altitude (as the barrier leaves a vehicle that climbed over a neighbour): the daemons judged in 2-D before
    and called the mission complete."""
    lp = AgentLoop([(5.0, 5.0), (5.0, 9.0)])
    lp.mission([(8.0, 5.0), (8.0, 9.0)], time_limit_s=25.0)
    assert lp.run(20.0, until=lambda: all(lp.phase(i) is Phase.FLYING for i in range(2)))
    high = lp.agents[1]
    real_altitude = high.altitude_m
    high.altitude_m = lambda pos_ned_m: real_altitude(pos_ned_m) + 0.5  # what it beacons: 0.5 m over its goal
    lp.run(20.0, until=lambda: any(a.mission_done for a in lp.agents))
    assert not any(a.mission_done for a in lp.agents)  # both daemons: vehicle 2 does not cover its goal
    assert abs(lp.agents[0].robots_nea(lp.fl.now_s)[1, 2] - 2.5) < 0.1


class ShortPlanner(HungarianPlanner):
    """Subgoals that stop ``short_m`` short of the assigned goal once it is within reach, as a learned planner's
    may: 0.15 m (inside c) or, outside c, the end-game stall."""

    def __init__(self, *args, short_m: float = 0.15, within_m: float = 0.2) -> None:
        super().__init__(*args)
        self.short_m, self.within_m = short_m, within_m

    def tick(self, now_s, t_swarm_s, own_ne_m, peers_ne_m, goals_ne_m):
        sub = super().tick(now_s, t_swarm_s, own_ne_m, peers_ne_m, goals_ne_m)
        if sub is None:
            return None
        goal = goals_ne_m[np.argmin(np.linalg.norm(goals_ne_m - sub, axis=1))]
        short = goal - self.short_m * (goal - own_ne_m) / max(np.linalg.norm(goal - own_ne_m), 1e-9)
        return short if np.linalg.norm(sub - goal) < self.within_m else sub


def test_a_complete_mission_holds_on_the_goals_not_short_of_them():
    lp = AgentLoop([(5.0, 5.0), (5.0, 9.0)])
    for i, a in enumerate(lp.agents):
        a.planner = ShortPlanner(i + 1, a.planner.period_s, a.planner.s_p)
    lp.mission([(8.0, 5.0), (8.0, 9.0)])
    assert lp.run(40.0, until=lambda: all(a.mission_done for a in lp.agents))
    lp.run(5.0)
    err = np.linalg.norm(lp.fl.world.truth.pos_ned_m - [[8, 5, -2], [8, 9, -2]], axis=1)
    assert err.max() < 0.1, err  # on the goals, in 3-D, on the truth
    # a second mission starts with no outcome: the first one's "complete" is not the second's
    lp.mission([(11.0, 5.0), (11.0, 9.0)], mission_id="m-second")
    lp.run(1.0)
    assert [(a.report.mission_id, a.report.outcome) for a in lp.agents] == [("m-second", None)] * 2
    assert lp.run(40.0, until=lambda: all(a.mission_done for a in lp.agents))
    assert [a.report.outcome for a in lp.agents] == ["complete", "complete"]
    lp.run(5.0)
    assert np.linalg.norm(lp.fl.world.truth.pos_ned_m[:, :2] - [[11, 5], [11, 9]], axis=1).max() < 0.1


def test_the_terminal_rule_takes_the_goal_a_stalled_planner_stops_short_of():
    """planner.terminal_radius_m (agent/terminal.py): each daemon, 0.6 m short of the goal no neighbour is nearer to,
    flies onto it and the mission completes; without the rule the stalled subgoals could never cover."""
    lp = AgentLoop([(5.0, 5.0), (5.0, 9.0)], config={"planner.kind": "gatp", "planner.terminal_radius_m": 1.0})
    for i, a in enumerate(lp.agents):
        a.planner = ShortPlanner(i + 1, a.cfg.planner.period_s, a.cfg.planner.spatial_horizon_m, short_m=0.6,
                                 within_m=0.7)  # outside c: the learned planner's end-game stall
    lp.mission([(8.0, 5.0), (8.0, 9.0)], time_limit_s=30.0)
    assert lp.run(40.0, until=lambda: all(a.mission_done for a in lp.agents))
    assert [a.report.outcome for a in lp.agents] == ["complete", "complete"]
    assert all(np.linalg.norm(a.subgoal_ne_m - g) < 1e-9 for a, g in zip(lp.agents, ([8.0, 5.0], [8.0, 9.0])))


def test_hold_land_and_estop_commands():
    lp = AgentLoop([(5.0, 5.0), (5.0, 10.0)])
    lp.mission([(15.0, 5.0), (15.0, 10.0)])
    assert lp.run(30.0, until=lambda: lp.phase(0) is Phase.FLYING and lp.phase(1) is Phase.FLYING)
    lp.run(1.5)
    lp.command(1, "hold")
    lp.run(3.0)
    v = lp.fl.world.truth.vel_ned_mps[0]
    assert np.linalg.norm(v) < 0.3 and lp.agents[0].held_by_command and lp.phase(0) is Phase.FLYING
    assert lp.agents[0].last_command == "hold from test"
    lp.command(1, "land")
    lp.command(2, "estop")
    assert lp.run(30.0, until=lambda: lp.phase(0) is Phase.LANDED)
    assert lp.phase(1) is Phase.ESTOP and not lp.fl.world.commanders[1].armed
    lp.command(1, "land")  # idempotent: a repeat on the ground changes nothing
    lp.run(0.5)
    assert lp.phase(0) is Phase.LANDED


def test_mission_timeout_holds_and_names_the_goal_left_uncovered():
    lp = AgentLoop([(5.0, 5.0)])
    lp.mission([(5.0, 8.0), (15.0, 15.0)], time_limit_s=12.0)  # two goals, one robot
    assert lp.run(40.0, until=lambda: lp.agents[0].mission_done)
    a = lp.agents[0]
    assert a.report.outcome == "timeout"
    assert len(a.report.stages[0]["uncovered_goals"]) == 1
    assert lp.phase(0) is Phase.FLYING  # holding, not flying on


def test_low_battery_leaves_the_mission_and_lands():
    lp = AgentLoop([(5.0, 5.0)], battery_land_pct=97.0, drain=200.0, realism=True)
    lp.mission([(15.0, 15.0)])
    assert lp.run(60.0, until=lambda: lp.phase(0) is Phase.LANDED)
    assert any("battery" in t for t in lp.events(0, "battery"))
    assert lp.agents[0].report.outcome is None  # it left the mission


def test_a_robot_lost_mid_mission_leaves_its_goal_uncovered_and_the_rest_fly_on():
    # three vehicles: with two, the survivor could not tell a dead daemon from a cut link and would hold
    # (agent.silence, tests/agent/test_silence.py)
    lp = AgentLoop([(5.0, 5.0), (5.0, 12.0), (5.0, 19.0)])
    lp.mission([(9.0, 5.0), (9.0, 12.0), (9.0, 19.0)], time_limit_s=20.0)
    assert lp.run(30.0, until=lambda: all(lp.phase(i) is Phase.FLYING for i in range(3)))
    lp.alive[1] = False  # the daemon dies: no more ticks, beacons or token
    lp.agents[1].close()
    assert lp.run(5.0, until=lambda: any("vehicle 2 left" in t for t in lp.events(0, "neighbour")))
    # docs/design.md §9: its vehicle may still be in the air (PX4 holds it): it stays an obstacle
    assert 2 in lp.agents[0].neighbours.latest()
    assert any("kept as an obstacle" in t for t in lp.events(0, "neighbour"))
    assert lp.run(40.0, until=lambda: lp.agents[0].mission_done)
    assert not lp.events(0, "silence")  # one of two neighbours silent, heard by nobody: fly on
    a = lp.agents[0]
    assert a.report.outcome == "timeout" and a.report.stages[0]["uncovered_goals"] == [1]
    assert lp.phase(0) is Phase.FLYING


def test_the_survivor_of_two_holds_and_its_mission_still_ends_at_the_time_limit():
    """One of one neighbours silent: a dead daemon and a cut link look the same, so it holds (agent.silence),
    beaconing fallback; the mission's clock runs on and ends it."""
    lp = AgentLoop([(5.0, 5.0), (5.0, 12.0)])
    lp.mission([(9.0, 5.0), (9.0, 12.0)], time_limit_s=20.0)
    assert lp.run(30.0, until=lambda: lp.phase(0) is Phase.FLYING and lp.phase(1) is Phase.FLYING)
    lp.alive[1] = False
    lp.agents[1].close()
    assert lp.run(40.0, until=lambda: lp.agents[0].mission_done)
    a = lp.agents[0]
    assert any("holding" in t for t in lp.events(0, "silence")) and a.silence_hold
    assert a.report.outcome == "timeout" and 1 in a.report.stages[0]["uncovered_goals"]
    assert lp.phase(0) is Phase.FLYING


def test_an_operators_clear_releases_the_survivor_and_the_goal_the_dead_vehicle_held():
    """docs/design.md §9: a silent vehicle stays an obstacle until it is known to be down. The operator's
    ``clear`` says so: the survivor stops holding for it, no longer avoids it, and covers what it can; a clear
    that names no vehicle, or the receiver itself, changes nothing."""
    lp = AgentLoop([(5.0, 5.0), (5.0, 12.0)])
    lp.mission([(9.0, 5.0)], time_limit_s=60.0)  # one goal: whoever is free covers it
    assert lp.run(30.0, until=lambda: lp.phase(0) is Phase.FLYING and lp.phase(1) is Phase.FLYING)
    lp.alive[1] = False  # vehicle 2's daemon dies; its vehicle is on the simulator's failsafe
    lp.agents[1].close()
    assert lp.run(10.0, until=lambda: lp.agents[0].silence_hold is not None)
    assert 2 in lp.agents[0].neighbours.latest()
    lp.command(-1, "clear")
    lp.command(1, "clear")
    lp.run(1.0)
    assert 2 in lp.agents[0].neighbours.latest() and lp.agents[0].silence_hold is not None
    refused = lp.events(0, "refused")
    assert any("names no vehicle" in t for t in refused) and any("names this vehicle" in t for t in refused)
    lp.command(2, "clear")
    assert lp.run(2.0, until=lambda: lp.agents[0].silence_hold is None)
    assert 2 not in lp.agents[0].neighbours.latest()
    assert any("vehicle 2 cleared as down by test" in t for t in lp.events(0, "neighbour"))
    assert any("mission resumed" in t for t in lp.events(0, "silence"))
    assert lp.run(40.0, until=lambda: lp.agents[0].mission_done)
    assert lp.agents[0].report.outcome == "complete"


@pytest.mark.parametrize("offset_s, takes_off", [(0.0, True), (0.05, False)])
def test_takeoff_waits_for_a_clock_sample_and_refuses_a_large_offset(offset_s, takes_off):
    lp = AgentLoop([(5.0, 5.0), (5.0, 9.0)])
    lp.agents[1].clock = lambda: lp.fl.now_s + offset_s
    lp.mission([(8.0, 5.0), (8.0, 9.0)])
    lp.run(8.0)
    flying = lp.phase(0) in (Phase.TAKEOFF, Phase.FLYING)
    assert flying is takes_off
    if not takes_off:
        assert lp.phase(0) is Phase.READY and "exceeds 20 ms" in (lp.agents[0].report.refusal or "")


def test_gatp_rounds_run_between_daemons_and_steer_them(tmp_path):
    """Plumbing with an untrained bundle (no trained one is shipped): every round completes with all M
    neighbours' embeddings, and each subgoal is the decoded output, within S_p, flown by the session."""
    from tests.bundles import random_bundle

    _, bundle = random_bundle(tmp_path / "b", seed=3)
    lp = AgentLoop([(5.0, 5.0), (5.0, 9.0), (9.0, 7.0)], bundle=bundle)
    lp.mission([(14.0, 5.0), (14.0, 9.0), (16.0, 7.0)])
    assert lp.run(30.0, until=lambda: all(lp.phase(i) is Phase.FLYING for i in range(3)))
    lp.run(4.0)
    for i, a in enumerate(lp.agents):
        st = a.planner.stats.as_dict()
        assert st["rounds"] >= 6 and st["layers_full_fraction"] == 1.0, st
        target = lp.fl.sessions[i].target_ned_m
        own = lp.fl.world.truth.pos_ned_m[i]
        assert np.linalg.norm(target[:2] - own[:2]) <= 4.0 + 1.0  # S_p from where the round observed it
    # the Table I telemetry travels on the status key (virtual time here: delays are ticks, not ms)
    sub = MemoryBackend(lp.hub).subscribe(keys.all_of("t", "status"))
    lp.run(1.5)
    statuses = [decode(pl, expected=Status) for _, pl in sub.drain()]
    assert {st.vehicle_id for st in statuses} == {1, 2, 3}
    for st in statuses:
        assert st.info["rounds"] >= 6 and st.info["layers_full"] == 1.0
        assert st.info["round_ms_p50"] > 0 and st.info["comm_ms_p99"] >= st.info["comm_ms_p50"] >= 0
        assert st.info["infer_ms_p50"] > 0


def test_idle_serves_the_planner_when_an_embedding_arrives_or_a_round_is_due(tmp_path, monkeypatch):
    """Between control ticks (agent.idle, what the runner awaits): an embedding queued by the
    transport's thread, or the next round boundary, has the planner served before the slot ends;
    with neither, idle just sleeps to the slot and plans nothing."""
    import asyncio
    import threading
    import time

    from tests.bundles import random_bundle

    _, bundle = random_bundle(tmp_path / "b", seed=3)
    lp = AgentLoop([(5.0, 5.0), (5.0, 9.0)], bundle=bundle)
    lp.mission([(14.0, 5.0), (14.0, 9.0)])
    lp.run(1.0)
    agent = lp.agents[0]
    assert agent.plan is not None and agent.planner.inbox is not None
    served = []
    monkeypatch.setattr(agent, "_maybe_plan", lambda now_s, t_sw: served.append(now_s))
    planning = {"on": True}  # the session runs on virtual time here: say whether the daemon plans
    monkeypatch.setattr(agent, "_can_plan", lambda now_s: planning["on"])
    far = 1e9  # no round boundary inside the test's windows
    monkeypatch.setattr(agent.planner, "next_event_s", lambda now_s, t_sw: now_s + far)

    async def idle_for(s):
        t0 = time.monotonic()
        await agent.idle(t0 + s)
        return time.monotonic() - t0

    agent.planner.inbox.drain()  # what the virtual-time run left queued
    took = asyncio.run(idle_for(0.05))
    assert served == [] and took >= 0.045  # nothing to do: slept to the slot
    peer = MemoryBackend(lp.hub)  # published from another thread, as Zenoh's would deliver it
    threading.Timer(0.05, peer.publish, (keys.key("t", "emb", 2), b"x")).start()
    took = asyncio.run(idle_for(5.0))
    assert len(served) == 1 and took < 4.0  # woken by the arrival, well before the slot
    agent.planner.inbox.drain()
    monkeypatch.setattr(agent.planner, "next_event_s", lambda now_s, t_sw: now_s + 0.05)
    took = asyncio.run(idle_for(5.0))
    assert len(served) == 2 and took < 4.0  # the round boundary is served too

    planning["on"] = False  # mission over (or no state): arrivals wait, the loop does not spin on them
    threading.Timer(0.02, peer.publish, (keys.key("t", "emb", 2), b"x")).start()
    took = asyncio.run(idle_for(0.3))
    assert len(served) == 2 and took >= 0.29 and len(agent.planner.inbox.inbox) == 1
    agent.planner.inbox.drain()
    planning["on"] = True

    hp = HungarianPlanner(9, 0.5, 4.0)  # nothing arrives for the assignment planner: boundaries only
    monkeypatch.setattr(agent, "planner", hp)
    t0 = time.monotonic()
    asyncio.run(agent.idle(t0 + 5.0))
    assert len(served) == 3 and time.monotonic() - t0 <= 0.5 + 0.5
