"""Stress scenarios as data: a frozen, validated tree loaded from TOML (``[scenario]``), with dotted overrides.

    name = "fig5"
    tasks = ["circle", "zone"]          # one cell per task and per total delay
    delays_total_s = [0.0, 0.1, 0.2, 0.4, 0.6]
    agents = 10
    seeds = 20                          # seeds first_seed .. first_seed + seeds - 1 (the test set by default)
    [control]  rate_hz = 20, nodes = 10
    [network]  jitter_s = 0, loss = 0, streams = ["emb"]
    [[timeline]] after_active_s = 3, event = "freeze", vehicle = 3, duration_s = 5
    [[timeline]] after_active_s = 2, event = "partition", side = [1, 2, 3, 4, 5], duration_s = 10

A wrong key or value is one line naming the key path (agent.configtree).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from agent.configtree import ConfigError, build, load_toml
from agent.terminal import DEFAULT_RADIUS_M as DEFAULT_TERMINAL_RADIUS_M

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
STREAMS = ("emb", "beacon", "status", "mission", "cmd")
# seed sets (docs/design.md §6): choices are made on validation seeds, figures are reported on test seeds
SEED_SETS = {"validation": 1000, "test": 2000}


@dataclass(frozen=True)
class ControlSection:
    rate_hz: float = 20.0  # the lockstep harness runs any rate; 20 Hz is what 10 live daemons fit on 2 cores
    nodes: int = 10
    qp_interface: Literal["riccati", "direct", "casadi"] = "riccati"

    def __post_init__(self) -> None:
        from agent.config import ControlSection as AgentControl

        # the daemon's own ranges: every drone in the harness is built from an agent config
        AgentControl(rate_hz=self.rate_hz, nodes=self.nodes, qp_interface=self.qp_interface)


@dataclass(frozen=True)
class NetworkSection:
    """Receive-side impairment in simulated time (transport.impair, the daemon's own wrapper). The total comm
    delay D of a cell (``delays_total_s``) adds D/2 to the ``emb`` stream, as the paper defines D."""

    delay_s: float = 0.0  # on ``streams``, beside the cell's D
    jitter_s: float = 0.0
    loss: float = 0.0
    burst_len: float = 0.0  # mean loss-burst length in messages (Gilbert-Elliott, long-run rate ``loss``); 0: i.i.d.
    duplicate: float = 0.0  # probability a message on ``streams`` arrives twice
    duplicate_delay_s: float = 0.0  # the copy's lag (a replay, when long)
    streams: tuple[str, ...] = ("emb",)
    range_m: float = 0.0  # radio range: links between vehicles farther apart (ground truth) are cut; 0: unlimited

    def __post_init__(self) -> None:
        if not (0.0 <= self.delay_s <= 10.0 and 0.0 <= self.jitter_s <= 10.0 and 0.0 <= self.loss < 1.0):
            raise ValueError("delay_s and jitter_s must be in [0, 10] s and loss in [0, 1)")
        bad = [s for s in self.streams if s not in STREAMS]
        if bad:
            raise ValueError(f"streams: unknown stream {bad[0]!r} (known: {', '.join(STREAMS)})")
        if not (self.range_m == 0.0 or 1.0 <= self.range_m <= 1e4):
            raise ValueError("range_m must be 0 (unlimited) or in [1, 10000] m")
        self.rule(0.0)  # the impairment's own ranges (burst length against loss, duplication)

    def rule(self, extra_delay_s: float):
        from transport.impair import LinkImpairment

        return LinkImpairment(delay_s=self.delay_s + extra_delay_s, jitter_s=self.jitter_s, loss=self.loss,
                              burst_len=self.burst_len, duplicate=self.duplicate,
                              duplicate_delay_s=self.duplicate_delay_s)


@dataclass(frozen=True)
class EventSection:
    """A fault on the timeline, counted from the instant the mission becomes active (all at altitude)."""

    after_active_s: float
    # kill: the daemon dies (SIGKILL); freeze: it stops for duration_s; partition: every link between the
    # vehicles in ``side`` and the rest is cut for duration_s (messages and liveliness), then heals;
    # link-loss: the MAVLink link between the daemon and its PX4 carries nothing either way for duration_s;
    # estimate-freeze: PX4 streams its estimator's last output from then on; estimate-jump: every position it
    # reports from then on is offset_m away (an estimator reset to a wrong place); clock-skew: the daemon's swarm
    # clock steps by offset_s (an NTP step, a bad RTC); insider (live only): a process holding vehicle ``vehicle``'s
    # swarm credential (a compromised drone) puts malformed and oversized messages on every key at rate_hz for
    # duration_s (stress/insider.py); hang (live only): the daemon stops (SIGSTOP) and never resumes by itself:
    # the launcher's watchdog, as systemd's on a drone, aborts it and starts it again (swarm/supervisor.py);
    # session-restart (live only): SIGHUP to the daemon, which restarts its Zenoh session in flight
    event: Literal["kill", "freeze", "partition", "link-loss", "estimate-freeze", "estimate-jump", "clock-skew",
                   "insider", "hang", "session-restart"]
    vehicle: int = 0  # the vehicle id (1..agents) of a kill or freeze
    duration_s: float = 0.0
    side: tuple[int, ...] = ()  # a partition's one side (vehicle ids); the other side is everyone else
    offset_m: tuple[float, float, float] = (2.0, 0.0, 0.0)  # an estimate-jump's step (NED, m)
    offset_s: float = 0.0  # a clock-skew's step (s)
    rate_hz: float = 1000.0  # an insider's messages per second

    def __post_init__(self) -> None:
        if not 0.0 <= self.after_active_s <= 3600.0:
            raise ValueError("after_active_s must be in [0, 3600] s")
        if not 1.0 <= self.rate_hz <= 5000.0:
            raise ValueError("rate_hz must be in [1, 5000]")
        if self.event in ("freeze", "partition", "link-loss", "insider") and not 0.0 < self.duration_s <= 600.0:
            raise ValueError(f"a {self.event} needs duration_s in (0, 600] s")
        if not all(math.isfinite(c) and abs(c) <= 100.0 for c in self.offset_m):
            raise ValueError("offset_m must be three finite numbers within 100 m")
        if not (math.isfinite(self.offset_s) and abs(self.offset_s) <= 60.0) or \
                (self.event == "clock-skew") != (self.offset_s != 0.0):
            raise ValueError("a clock-skew needs offset_s, a nonzero step within 60 s (and only a clock-skew has one)")
        if self.event == "partition":
            if not self.side or self.vehicle:
                raise ValueError("a partition names its vehicles in side = [...], not vehicle")
        elif self.side:
            raise ValueError(f"side is for a partition, not a {self.event}")
        elif not self.vehicle:
            raise ValueError(f"a {self.event} needs vehicle (its id)")

    @property
    def vehicles(self) -> tuple[int, ...]:
        return self.side if self.event == "partition" else (self.vehicle,)


@dataclass(frozen=True)
class Scenario:
    name: str = "scenario"
    tasks: tuple[str, ...] = ("circle",)
    delays_total_s: tuple[float, ...] = (0.0,)
    agents: int = 10
    seeds: int = 10
    seed_set: Literal["validation", "test"] = "test"
    first_seed: int = -1  # -1: the seed set's first seed
    time_limit_s: float = 60.0
    altitude_m: float = 2.0
    planner: Literal["gatp", "hungarian"] = "gatp"
    bundle: str = ""  # a GATP bundle folder; empty: the shipped GATP-f1
    # the GATP planner's local terminal rule (agent/terminal.py); 0: the paper's planner
    terminal_radius_m: float = DEFAULT_TERMINAL_RADIUS_M
    realism: bool = True
    estimator: Literal["mocap", "px4-sih"] = "mocap"
    # how long computation takes in simulated time: a profile measured in live daemons (stress/compute.py), or
    # "zero" (instant; debugging only: a figure made this way is marked so)
    compute: str = "live-2core"
    control: ControlSection = field(default_factory=ControlSection)
    network: NetworkSection = field(default_factory=NetworkSection)
    timeline: tuple[EventSection, ...] = ()

    def __post_init__(self) -> None:
        if not self.tasks or any(t not in ("circle", "zone") for t in self.tasks):
            raise ValueError("tasks must be a non-empty list of 'circle' and 'zone'")
        if not self.delays_total_s or any(not (math.isfinite(d) and 0.0 <= d <= 5.0) for d in self.delays_total_s):
            raise ValueError("delays_total_s must be a non-empty list of delays in [0, 5] s")
        if not 1 <= self.agents <= 100:
            raise ValueError("agents must be in [1, 100]")
        if not 1 <= self.seeds <= 10000:
            raise ValueError("seeds must be in [1, 10000]")
        if not 5.0 <= self.time_limit_s <= 3600.0:
            raise ValueError("time_limit_s must be in [5, 3600] s")
        if not 0.5 <= self.altitude_m <= 120.0:
            raise ValueError("altitude_m must be in [0.5, 120] m")
        if self.estimator != "mocap" and not self.realism:
            raise ValueError("estimator 'px4-sih' needs realism = true")
        if not 0.0 <= self.terminal_radius_m <= 20.0:
            raise ValueError("terminal_radius_m must be in [0, 20] m (0: off)")
        bad = [v for e in self.timeline for v in e.vehicles if not 1 <= v <= self.agents]
        if bad:
            raise ValueError(f"timeline: vehicle {bad[0]} is not one of 1..{self.agents}")
        if self.compute != "zero":
            from stress.compute import load_profile

            load_profile(self.compute)  # an unknown profile: refused with the shipped names

    @property
    def seed_list(self) -> list[int]:
        first = SEED_SETS[self.seed_set] if self.first_seed < 0 else self.first_seed
        return list(range(first, first + self.seeds))

    def cells(self) -> list[tuple[str, float]]:
        return [(t, d) for t in self.tasks for d in self.delays_total_s]


def _set(tree: dict, dotted: str, value: Any) -> None:
    node = tree
    parts = dotted.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"scenario.{dotted}: {p} is not a table")
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``key=value`` with a TOML value (``agents=3``, ``tasks=["zone"]``, ``control.rate_hz=100``)."""
    import tomllib

    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word is a string
    return key.strip(), value


def find_scenario(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise ConfigError(f"{name_or_path}: no such scenario file")
        return p
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if not shipped.exists():
        known = ", ".join(sorted(q.stem for q in SCENARIO_DIR.glob("*.toml")))
        raise ConfigError(f"no shipped scenario {name_or_path!r} (shipped: {known}; or give a .toml file)")
    return shipped


def load_scenario(name_or_path: str | None, overrides: list[str] = ()) -> Scenario:
    data: dict = {}
    if name_or_path:
        raw = load_toml(find_scenario(name_or_path))
        data = dict(raw["scenario"]) if set(raw) == {"scenario"} else dict(raw)
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for text in overrides:
        k, v = parse_override(text)
        _set(data, k, v)
    return build(Scenario, data, "scenario")
