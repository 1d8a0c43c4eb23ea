"""The launcher's mission monitor, sans-I/O: statuses, positions and ``now_s`` in, an end reason out.

It decides what ``swarmd launch`` reports and when it ends a run (docs/design.md §6 and §9):

- the mission is *active* once every vehicle has reached the mission altitude (each the first time);
- a stage is covered when every goal has a vehicle within c, judged on ground truth, or on each vehicle's own
  estimate (its beacons) when an estimator-error profile is on; a sequence moves to its next stage then, and
  the run's coverage time is the last stage's;
- the run ends (every vehicle of this host is told to land) when the mission was covered 2 s ago, every
  agent reports an outcome, the time limit passed, every agent refuses take-off for 5 s, the launcher's own
  deadline passed before the mission became active, every local agent exited, or some of the swarm's vehicles
  never reported join_timeout_s after a local vehicle took off (the report names them: the others would fly
  blind of them);
- after that it stops once every local vehicle is down (or its daemon exited), or 40 s after the end.

The launcher (swarm/launch.py) feeds it from Zenoh and its child processes; tests feed it directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.config import JOIN_TIMEOUT_S
from agent.mission import COVERAGE_M, MissionPlan, covered, goal_distances_m

DOWN_PHASES = ("landed", "ready", "preflight_failed", "estop", "observe_only")
AIRBORNE_PHASES = ("takeoff", "flying", "landing")


@dataclass(frozen=True)
class MonitorConfig:
    altitude_tolerance_m: float = 0.3  # "at altitude" for the mission's start
    covered_hold_s: float = 2.0  # the run ends this long after coverage (the formation is shown holding)
    time_limit_grace_s: float = 5.0
    refusal_s: float = 5.0  # every agent refusing take-off this long ends the run
    startup_s: float = 60.0  # the launcher's deadline: start-up plus the time limit plus a margin
    margin_s: float = 30.0
    land_repeat_s: float = 2.0  # land commands are idempotent; one may be lost
    landing_timeout_s: float = 40.0
    outcome_grace_s: float = 5.0  # after every agent reports "complete", how long truth may take to agree
    join_timeout_s: float = JOIN_TIMEOUT_S  # from the first local take-off, every swarm vehicle must have reported

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"monitor.{name} must be a positive number")


@dataclass(frozen=True)
class MonitorStep:
    ended: str | None = None  # the end reason, on the step the run ends
    send_land: bool = False  # tell every local vehicle to land now
    stop: bool = False  # the run is over: stop the daemons and the simulator


class MissionMonitor:
    def __init__(self, plan: MissionPlan, n: int, local: list[int], spawn_pos_ned_m: np.ndarray, t0_s: float, *,
                 judge_on_estimate: bool = False, cfg: MonitorConfig = MonitorConfig()) -> None:
        self.plan, self.n, self.local, self.cfg, self.t0_s = plan, n, list(local), cfg, t0_s
        self.judge_on_estimate = judge_on_estimate
        self.pos = np.array(spawn_pos_ned_m, dtype=float)  # ground truth, the swarm's (every host's share)
        self.est = self.pos.copy()  # each vehicle's own estimate (judge_on_estimate only)
        self.stage = 0
        self.statuses: dict[int, dict] = {}
        self.live_min_m = math.inf  # min separation over the truth fed in (20 Hz across hosts)
        self.active_at: float | None = None  # seconds after t0
        self.covered_at: float | None = None
        self.end_reason: str | None = None
        self.truth_goal_distance_max_m: float | None = None
        self.pos_at_end: np.ndarray | None = None
        self._reached_alt = np.zeros(n, dtype=bool)
        self._refusing_since: float | None = None
        self._done_since: float | None = None
        self._landing_since: float | None = None
        self._next_land = -math.inf
        self._deadline = t0_s + cfg.startup_s + plan.time_limit_s + cfg.margin_s
        self.first_takeoff_s: float | None = None  # seconds after t0 a local vehicle was first seen airborne
        self.missing_at_end: list[int] = []  # vehicle ids that never reported, when that ended the run

    # --- inputs -----------------------------------------------------------------------------------
    def on_status(self, vehicle_id: int, info: dict) -> None:
        self.statuses[vehicle_id] = info

    def missing(self) -> list[int]:
        """Vehicle ids of the swarm (1..n) that have not reported a status."""
        return [v for v in range(1, self.n + 1) if v not in self.statuses]

    def on_truth(self, states: list[tuple[int, np.ndarray]]) -> None:
        """(vehicle index, NED position) for the vehicles one simulator reports."""
        pos = self.pos.copy()
        for i, p in states:
            if 0 <= i < self.n:
                pos[i] = p
        self.pos = pos
        if self.n > 1:
            d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(self.n) * 1e9
            self.live_min_m = min(self.live_min_m, float(d.min()))

    def on_estimate(self, vehicle_id: int, pos_ned_m) -> None:
        if 1 <= vehicle_id <= self.n:
            self.est[vehicle_id - 1] = pos_ned_m

    @property
    def mission_everywhere(self) -> bool:
        """Every daemon reports the mission (the launcher re-publishes it until then)."""
        return len(self.statuses) >= self.n and all(s.get("mission") == self.plan.mission_id
                                                    for s in self.statuses.values())

    def interrupt(self) -> None:
        self.end_reason = "interrupted"

    # --- the step ---------------------------------------------------------------------------------
    def step(self, now_s: float, agents_exited: int) -> MonitorStep:
        cfg, plan = self.cfg, self.plan
        t = now_s - self.t0_s
        if self.first_takeoff_s is None and any(
                v - 1 in self.local and s.get("phase") in AIRBORNE_PHASES for v, s in self.statuses.items()):
            self.first_takeoff_s = t
        self._reached_alt |= np.abs(self.pos[:, 2] + plan.altitude_m) < cfg.altitude_tolerance_m
        if self.active_at is None and self._reached_alt.all():
            self.active_at = t
        if self.active_at is not None and self.covered_at is None and self._landing_since is None:
            self._judge_coverage(t)
        if self._landing_since is None:
            reason = self._end_reason(now_s, t, agents_exited)
            if reason is None:
                return MonitorStep()
            self.end_reason = reason
            self.pos_at_end = self.pos.copy()
            self._landing_since = now_s
            self._next_land = now_s + cfg.land_repeat_s
            return MonitorStep(ended=reason, send_land=True)
        land = now_s >= self._next_land
        if land:
            self._next_land = now_s + cfg.land_repeat_s
        # down: a phase on the ground, or PX4 flying it (external) and reporting it disarmed (PX4's Land finished)
        down = [j for j, s in self.statuses.items() if j - 1 in self.local and (
            s.get("phase") in DOWN_PHASES or (s.get("phase") == "external" and s.get("armed") is False))]
        stop = (len(down) == len(self.local) or agents_exited == len(self.local)
                or now_s - self._landing_since > cfg.landing_timeout_s)
        return MonitorStep(send_land=land, stop=stop)

    def _judged(self) -> np.ndarray:
        """Each vehicle as (north, east, height above its take-off ground), the coverage rule's input
        (agent.mission.covered). On truth: the simulator's flat ground is z = 0. On the estimate: each vehicle as
        it knows itself, its beacon's north and east and the height its status reports, which is what it flies
        to. An estimate's z carries the take-off bias (PX4 SIH: -0.54 to +0.42 m on one stress run), so on z alone
        no goal was ever within c in 3-D while every vehicle was within 0.11 m horizontally (docs/agent.md)."""
        if not self.judge_on_estimate:
            return np.column_stack([self.pos[:, :2], -self.pos[:, 2]])
        judged = np.column_stack([self.est[:, :2], -self.est[:, 2]])
        for v, info in self.statuses.items():
            alt = info.get("alt_m")
            if 1 <= v <= self.n and info.get("phase") in AIRBORNE_PHASES and isinstance(alt, (int, float)) \
                    and math.isfinite(alt):
                judged[v - 1, 2] = float(alt)
        return judged

    def covered_now(self) -> np.ndarray:
        """Per goal of the current stage: covered now, by the rule the run is judged on."""
        return covered(self.plan.stages[self.stage].goals_ne_m, self._judged(), self.plan.altitude_m)

    def _judge_coverage(self, t: float) -> None:
        goals = self.plan.stages[self.stage].goals_ne_m
        d = goal_distances_m(goals, self._judged(), self.plan.altitude_m)
        if not (d.min(axis=1) < COVERAGE_M).all():
            return
        if self.stage + 1 < len(self.plan.stages):
            self.stage += 1
            return
        self.covered_at = t
        # the true distance from each goal to the vehicle that covers it on the estimate
        who = d.argmin(axis=1)
        truth = np.column_stack([self.pos[:, :2], -self.pos[:, 2]])
        true_d = goal_distances_m(goals, truth, self.plan.altitude_m)[np.arange(len(goals)), who]
        self.truth_goal_distance_max_m = round(float(true_d.max()), 3)

    def _end_reason(self, now_s: float, t: float, agents_exited: int) -> str | None:
        cfg, st = self.cfg, self.statuses
        done = [s for s in st.values() if s.get("outcome")]
        refusing = len(st) == self.n and all(s.get("refusal") and s.get("phase") == "ready" for s in st.values())
        self._refusing_since = (self._refusing_since or now_s) if refusing else None
        if self.covered_at is not None and t - self.covered_at > cfg.covered_hold_s:
            return "covered"
        if len(done) == self.n:
            outcomes = sorted({s["outcome"] for s in done})
            # the daemons judge coverage on their estimates, this monitor on ground truth (docs/design.md §6): a
            # "complete" lets it go on judging for outcome_grace_s, so the run does not end a moment before the
            # truth shows the goals covered (a CI run ended with two goals 0.23 and 0.31 m off that way)
            self._done_since = self._done_since if self._done_since is not None else now_s
            if outcomes != ["complete"] or self.covered_at is not None or \
                    now_s - self._done_since > cfg.outcome_grace_s:
                return "agents report the mission " + ",".join(outcomes)
        if self.active_at is not None and t - self.active_at > self.plan.time_limit_s + cfg.time_limit_grace_s:
            return "time limit"
        if self._refusing_since is not None and now_s - self._refusing_since > cfg.refusal_s:
            why = next(iter(s.get("refusal") for s in st.values()))
            return f"every agent refuses takeoff ({why})"
        if (self.first_takeoff_s is not None and t - self.first_takeoff_s > cfg.join_timeout_s
                and self.missing()):
            self.missing_at_end = self.missing()
            return (f"join timeout: vehicles {','.join(map(str, self.missing_at_end))} never reported "
                    f"{cfg.join_timeout_s:g} s after take-off")
        if now_s > self._deadline:
            return "launcher deadline (agents never all reached altitude)"
        if agents_exited == len(self.local):
            return "all agents exited"
        return None

    def uncovered_at_end(self) -> list[dict]:
        """The last stage's goals without a vehicle within c when the run ended (docs/design.md §9: a robot
        lost mid-mission leaves goals uncovered, and the report names them), with the nearest one's distance."""
        if self.covered_at is not None or self.pos_at_end is None:
            return []
        goals = self.plan.stages[-1].goals_ne_m
        truth = np.column_stack([self.pos_at_end[:, :2], -self.pos_at_end[:, 2]])
        d = goal_distances_m(goals, truth, self.plan.altitude_m).min(axis=1)
        return [{"goal": int(k), "ne_m": goals[k].round(2).tolist(), "nearest_m": round(float(d[k]), 2)}
                for k in np.flatnonzero(d >= COVERAGE_M)]

    def coverage(self) -> dict:
        """What the run's summary reports about the mission."""
        return {"active_at": self.active_at, "covered_at": self.covered_at, "end_reason": self.end_reason,
                "truth_goal_distance_max_m": self.truth_goal_distance_max_m, "pos_at_end": self.pos_at_end,
                "uncovered_at_end": self.uncovered_at_end()}
