"""Tasks as data (paper §VI-B): circle formation, zone coverage, a sequence of shapes, goals
from a file. Sans-I/O: a task spec becomes goal points in the swarm frame's (north, east)
plane, checked for spacing (docs/design.md §5: points closer than d_eff + 2c cannot all be covered
at once), and a :class:`MissionPlan` of stages that every daemon advances the same way.

A mission travels on Zenoh as one ``transport.wire.Mission`` record: the goals of every
stage concatenated, the stage sizes and time limits in ``params`` (comma-separated).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flight.safety import design
from transport.wire import Mission

COVERAGE_M = 0.2  # c, docs/design.md §4
D_EFF_M = design().d_eff_m  # the flight stack's inflated radius (docs/flight.md#safety)
MIN_GOAL_SPACING_M = D_EFF_M + 2 * COVERAGE_M


class MissionError(ValueError):
    """A task spec that cannot be flown; the message says why."""


@dataclass(frozen=True)
class Stage:
    task: str
    goals_ne_m: np.ndarray  # (G, 2)
    time_limit_s: float


@dataclass(frozen=True)
class MissionPlan:
    mission_id: str
    stages: tuple[Stage, ...]
    altitude_m: float
    # the vehicle ids that fly it, when the sender knows them (the launcher does): a daemon airborne without
    # ever hearing one of them lands after safety.join_timeout_s (it would fly blind of a swarm member)
    vehicles: tuple[int, ...] = ()

    @property
    def time_limit_s(self) -> float:
        return float(sum(s.time_limit_s for s in self.stages))

    def to_wire(self, seq: int, stamp_s: float) -> Mission:
        goals = np.vstack([s.goals_ne_m for s in self.stages])
        params = {"stage_sizes": ",".join(str(len(s.goals_ne_m)) for s in self.stages),
                  "stage_limits": ",".join(f"{s.time_limit_s:g}" for s in self.stages),
                  "stage_tasks": ",".join(s.task for s in self.stages)}
        if self.vehicles:
            params["vehicles"] = ",".join(str(v) for v in self.vehicles)
        return Mission(self.mission_id, seq, stamp_s, "sequence" if len(self.stages) > 1 else self.stages[0].task,
                       goals, self.altitude_m, self.time_limit_s, params)

    @classmethod
    def from_wire(cls, m: Mission) -> MissionPlan:
        goals = np.asarray(m.goals_ne_m, dtype=float)
        try:
            sizes = [int(x) for x in str(m.params.get("stage_sizes", len(goals))).split(",")]
            limits = [float(x) for x in str(m.params.get("stage_limits", m.time_limit_s)).split(",")]
            tasks = str(m.params.get("stage_tasks", m.task)).split(",")
        except ValueError:
            raise MissionError(f"mission {m.mission_id!r}: malformed stage parameters") from None
        if sum(sizes) != len(goals) or not (len(sizes) == len(limits) == len(tasks)) or min(sizes) < 1:
            raise MissionError(f"mission {m.mission_id!r}: stage sizes do not add up to the goals")
        if not all(math.isfinite(t) and t > 0 for t in limits):
            raise MissionError(f"mission {m.mission_id!r}: stage time limits must be > 0")
        cuts = np.cumsum([0] + sizes)
        stages = tuple(Stage(t, goals[a:b], lim) for t, a, b, lim in zip(tasks, cuts[:-1], cuts[1:], limits))
        return cls(m.mission_id, stages, m.altitude_m, parse_vehicles(str(m.params.get("vehicles", "")),
                                                                      f"mission {m.mission_id!r}: vehicles"))


def parse_vehicles(text: str, what: str = "vehicles") -> tuple[int, ...]:
    """``"1-4"``, ``"1,3,5"`` or a mix (``"1-3,7"``) into sorted unique ids in [1, 65535]; "" is none."""
    ids: set[int] = set()
    for part in filter(None, (p.strip() for p in text.split(","))):
        a, sep, b = part.partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise MissionError(f"{what}: {part!r} is not an id or a FIRST-LAST range") from None
        if not 1 <= lo <= hi <= 65535:
            raise MissionError(f"{what}: {part!r} must be ids in 1..65535, first <= last")
        ids.update(range(lo, hi + 1))
    return tuple(sorted(ids))


# --- shapes ----------------------------------------------------------------------------------
def default_circle_radius_m(n: int, spacing_m: float = MIN_GOAL_SPACING_M) -> float:
    """docs/design.md §5 asks max(4 m, N (d_eff + 2c) / (2 pi)): that spaces the goals by d_eff + 2c along
    the arc, but the chord between neighbours is shorter, so the rule is applied to the chord."""
    if n < 2:
        return 4.0
    return max(4.0, spacing_m / (2 * math.sin(math.pi / n)))


def circle(n: int, center_ne_m=(10.0, 10.0), radius_m: float | None = None, phase_rad: float = 0.0,
           spacing_m: float = MIN_GOAL_SPACING_M) -> np.ndarray:
    r = default_circle_radius_m(n, spacing_m) if radius_m is None else float(radius_m)
    a = phase_rad + 2 * math.pi * np.arange(n) / n
    return np.column_stack([center_ne_m[0] + r * np.cos(a), center_ne_m[1] + r * np.sin(a)])


def _inside(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorized over points."""
    x, y = pts[:, 0], pts[:, 1]
    inside = np.zeros(len(pts), dtype=bool)
    for (x1, y1), (x2, y2) in zip(poly, np.roll(poly, -1, axis=0)):
        crosses = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (x < xi)
    return inside


def zone(n: int, polygon_ne_m) -> np.ndarray:
    """``n`` goals evenly spread over a polygon (a rectangle is four corners): Lloyd iterations
    on a dense grid of the polygon's interior, from a farthest-point start (deterministic)."""
    poly = np.asarray(polygon_ne_m, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise MissionError("zone: the polygon needs at least 3 (north, east) corners")
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    step = max(float(np.max(hi - lo)) / 120.0, 0.02)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + step, step), np.arange(lo[1], hi[1] + step, step))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    grid = grid[_inside(poly, grid)]
    if len(grid) < n:
        raise MissionError(f"zone: the polygon is too small for {n} goals")
    pick = [int(np.argmin(np.linalg.norm(grid - grid.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(grid - grid[pick[0]], axis=1)
    for _ in range(n - 1):
        pick.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(grid - grid[pick[-1]], axis=1))
    pts = grid[pick].copy()
    for _ in range(40):
        owner = np.argmin(((grid[:, None, :] - pts[None]) ** 2).sum(-1), axis=1)
        for k in range(n):
            mine = grid[owner == k]
            if len(mine):
                pts[k] = mine.mean(axis=0)
    return pts


def check_spacing(goals_ne_m: np.ndarray, what: str, min_m: float = MIN_GOAL_SPACING_M) -> None:
    g = np.asarray(goals_ne_m, dtype=float)
    if g.ndim != 2 or g.shape[1] != 2 or len(g) == 0 or not np.all(np.isfinite(g)):
        raise MissionError(f"{what}: goals must be finite (north, east) pairs")
    if len(g) > 1:
        d = np.linalg.norm(g[:, None] - g[None], axis=-1) + np.eye(len(g)) * 1e9
        i, j = np.unravel_index(np.argmin(d), d.shape)
        if d[i, j] < min_m - 1e-6:  # a circle built at exactly this chord must pass
            raise MissionError(f"{what}: goals {i} and {j} are {d[i, j]:.2f} m apart; points closer than "
                               f"d_eff + 2c = {min_m:.2f} m cannot all be covered at once")


@dataclass(frozen=True)
class TaskType:
    """A registered task: a shape of goals built from a spec. ``params``: the spec keys it reads beside the ones
    every stage has (``STAGE_KEYS``); any other key is refused, so a misspelt one is an error, not a default."""

    name: str
    summary: str  # one line, for --help
    params: tuple[str, ...]
    build: Callable[[dict, int, str, float], np.ndarray]  # (spec, goals, where, spacing_m) -> (G, 2) north, east


STAGE_KEYS = ("task", "goals", "time_limit_s")


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _numbers(spec: dict, key: str, where: str, default, count: int | None = None) -> tuple[float, ...]:
    """``spec[key]`` as finite numbers (``count`` of them, or when None a list of [north, east] pairs, flattened),
    else one line naming the key: parameters come from a command line or a file, never trusted."""
    v = spec.get(key, default)
    if count is None:
        pairs = isinstance(v, (list, tuple)) and all(isinstance(p, (list, tuple)) and len(p) == 2 for p in v)
        flat = [x for p in v for x in p] if pairs else None
    else:
        flat = v if isinstance(v, (list, tuple)) and len(v) == count else None
    if flat is None or not all(map(_finite, flat)):
        shape = f"{count} numbers" if count is not None else "a list of [north, east] pairs"
        raise MissionError(f"{where}.{key}: expected {shape}, got {v!r}")
    return tuple(float(x) for x in flat)


def _circle_goals(spec: dict, n: int, where: str, spacing_m: float) -> np.ndarray:
    center = _numbers(spec, "center_ne_m", where, (10.0, 10.0), 2)
    radius = spec.get("radius_m")
    if radius is not None and not (_finite(radius) and radius > 0):
        raise MissionError(f"{where}.radius_m: expected a number > 0, got {radius!r}")
    return circle(n, center, radius, spacing_m=spacing_m)


def _zone_goals(spec: dict, n: int, where: str, spacing_m: float) -> np.ndarray:
    if "polygon_ne_m" in spec and "rect_ne_m" in spec:
        raise MissionError(f"{where}: give polygon_ne_m or rect_ne_m, not both")
    if "polygon_ne_m" in spec:
        flat = _numbers(spec, "polygon_ne_m", where, None)
        poly = list(zip(flat[0::2], flat[1::2]))
    else:
        r = _numbers(spec, "rect_ne_m", where, (4.0, 4.0, 16.0, 16.0), 4)
        if r[0] >= r[2] or r[1] >= r[3]:
            raise MissionError(f"{where}.rect_ne_m: expected [north_min, east_min, north_max, east_max]")
        poly = [(r[0], r[1]), (r[2], r[1]), (r[2], r[3]), (r[0], r[3])]
    return zone(n, poly)


def _file_goals(spec: dict, n: int, where: str, spacing_m: float) -> np.ndarray:
    return goals_from_file(spec.get("path", ""))


# the registry: the launcher, `swarmd mission` and the tests read it; a sequence is a list of these
TASKS: dict[str, TaskType] = {t.name: t for t in (
    TaskType("circle", "goals evenly on a circle (formation)", ("center_ne_m", "radius_m"), _circle_goals),
    TaskType("zone", "goals spread evenly over a polygon or rectangle (coverage)", ("polygon_ne_m", "rect_ne_m"),
             _zone_goals),
    TaskType("file", "goals read from a JSON or CSV file of (north, east) pairs", ("path",), _file_goals),
)}
SEQUENCE = "sequence"  # stages of registered tasks, one after another


def parse_task_params(items: list[str], task: str) -> dict:
    """``KEY=VALUE`` strings from a command line (VALUE as JSON, else as text) into a task's spec, checked
    against the task's registered parameters: ``radius_m=6``, ``center_ne_m=[0, 0]``, ``path=goals.csv``."""
    t = TASKS.get(task)
    out: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise MissionError(f"--param {item!r}: expected KEY=VALUE")
        if t is None or key not in t.params:
            known = ", ".join(t.params) if t is not None else "none (a sequence's stages carry their own)"
            raise MissionError(f"--param {key}: not a parameter of task {task!r} (its parameters: {known})")
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
    return out


def task_help() -> str:
    """One line per registered task, with its parameters (for --help)."""
    return "; ".join(f"{t.name}: {t.summary} ({', '.join(t.params)})" for t in TASKS.values())


def stage_from_spec(spec: dict, n_agents: int, where: str, spacing_m: float = MIN_GOAL_SPACING_M) -> Stage:
    """One shape from a mapping: ``{task = <a registered task>, goals, time_limit_s, <its params>}``;
    ``spacing_m``: d_eff + 2c of the swarm's flight stack (larger with a less accurate estimator)."""
    name = spec.get("task")
    t = TASKS.get(name) if isinstance(name, str) else None
    if t is None:
        raise MissionError(f"{where}.task: must be one of {', '.join(TASKS)}, got {name!r}")
    unknown = sorted(set(spec) - set(STAGE_KEYS) - set(t.params))
    if unknown:
        known = ", ".join(STAGE_KEYS[1:] + t.params)
        raise MissionError(f"{where}.{unknown[0]}: not a parameter of task {name!r} (its parameters: {known})")
    n = int(spec.get("goals", n_agents))
    limit = float(spec.get("time_limit_s", 60.0))
    if not limit > 0:
        raise MissionError(f"{where}.time_limit_s: must be > 0")
    if n < 1:
        raise MissionError(f"{where}.goals: need at least one goal")
    g = t.build(spec, n, where, spacing_m)
    check_spacing(g, where, spacing_m)
    return Stage(name, np.asarray(g, dtype=float), limit)


def goals_from_file(path: str | Path) -> np.ndarray:
    """A JSON list of [north, east] pairs, or a CSV/text file of ``north,east`` lines."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise MissionError(f"goals file {p}: {e.strerror or e}") from None
    try:
        if p.suffix == ".json":
            g = np.array(json.loads(text), dtype=float)
        else:
            rows = [ln.split(",") for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
            g = np.array(rows, dtype=float)
    except (ValueError, TypeError) as e:
        raise MissionError(f"goals file {p}: not a list of (north, east) pairs ({e})") from None
    if g.ndim != 2 or g.shape[1] != 2:
        raise MissionError(f"goals file {p}: not a list of (north, east) pairs")
    return g


def plan_from_task(task: str, n_agents: int, *, altitude_m: float = 2.0, time_limit_s: float = 60.0,
                   mission_id: str = "m1", stages: list[dict] | None = None, spacing_m: float = MIN_GOAL_SPACING_M,
                   vehicles: tuple[int, ...] = (), **spec) -> MissionPlan:
    """``task``: a registered task (``TASKS``), or ``sequence`` (``stages``: a list of task specs)."""
    if not 0.5 <= altitude_m <= 120.0:
        raise MissionError(f"mission altitude {altitude_m} m outside [0.5, 120] m")
    if task == SEQUENCE:
        if not stages:
            raise MissionError("sequence: needs a non-empty list of stages")
        st = tuple(stage_from_spec({"time_limit_s": time_limit_s, **s}, n_agents, f"stages[{k}]", spacing_m)
                   for k, s in enumerate(stages))
    else:
        st = (stage_from_spec({"task": task, "time_limit_s": time_limit_s, **spec}, n_agents, task, spacing_m),)
    return MissionPlan(mission_id, st, float(altitude_m), tuple(vehicles))


# --- progress, the same rule in every daemon ------------------------------------------------------
def goal_distances_m(goals_ne_m: np.ndarray, robots_nea_m: np.ndarray, altitude_m: float) -> np.ndarray:
    """(goals, robots) 3-D distances from each goal, at the mission's altitude, to each robot given as
    (north, east, height above its own take-off ground); a robot whose height is not known (nan) is at
    infinity: it covers nothing (docs/design.md §6: coverage is judged in 3-D)."""
    g = np.asarray(goals_ne_m, dtype=float).reshape(-1, 2)
    r = np.asarray(robots_nea_m, dtype=float)
    if r.ndim != 2 or r.shape[1] != 3:
        raise ValueError(f"robots must be (n, 3) rows of north, east, height; got shape {r.shape}")
    d_ne = g[:, None, :] - r[None, :, :2]
    d_up = r[None, :, 2] - altitude_m
    d = np.sqrt(np.einsum("grk,grk->gr", d_ne, d_ne) + d_up * d_up)
    return np.where(np.isnan(d), np.inf, d)


def covered(goals_ne_m: np.ndarray, robots_nea_m: np.ndarray, altitude_m: float,
            c_m: float = COVERAGE_M) -> np.ndarray:
    """Per goal: some robot within c in 3-D (``goal_distances_m``)."""
    if len(robots_nea_m) == 0:
        return np.zeros(len(goals_ne_m), dtype=bool)
    return goal_distances_m(goals_ne_m, robots_nea_m, altitude_m).min(axis=1) < c_m


class MissionProgress:
    """Which stage is active: a stage ends when all its goals are covered at once (held for
    ``hold_s``) or its time limit passes; after the last stage the mission is complete or timed out."""

    def __init__(self, plan: MissionPlan, started_s: float, hold_s: float = 1.0) -> None:
        self.plan = plan
        self.stage = 0
        self.stage_started_s = started_s
        self.hold_s = hold_s
        self._all_since: float | None = None
        self.outcome: str | None = None  # "complete" | "timeout"
        self.stage_results: list[dict] = []

    @property
    def goals_ne_m(self) -> np.ndarray:
        return self.plan.stages[min(self.stage, len(self.plan.stages) - 1)].goals_ne_m

    def update(self, t_s: float, robots_nea_m: np.ndarray) -> str | None:
        """``robots_nea_m``: (north, east, height above own take-off ground) per robot (``covered``). Returns an
        event text when the stage changes or the mission ends."""
        if self.outcome:
            return None
        st = self.plan.stages[self.stage]
        cov = covered(st.goals_ne_m, robots_nea_m, self.plan.altitude_m)
        if cov.all():
            self._all_since = t_s if self._all_since is None else self._all_since
        else:
            self._all_since = None
        done = self._all_since is not None and t_s - self._all_since >= self.hold_s
        late = t_s - self.stage_started_s >= st.time_limit_s
        if not (done or late):
            return None
        self.stage_results.append({"stage": self.stage, "task": st.task, "covered": bool(done),
                                   "time_s": round((self._all_since if done else t_s) - self.stage_started_s, 3),
                                   "uncovered_goals": [] if done else np.flatnonzero(~cov).tolist()})
        text = f"stage {self.stage} ({st.task}) " + ("covered" if done else "timed out")
        self.stage += 1
        self.stage_started_s = t_s
        self._all_since = None
        if self.stage >= len(self.plan.stages):
            self.stage -= 1
            self.outcome = "complete" if all(r["covered"] for r in self.stage_results) else "timeout"
            text += f"; mission {self.outcome}"
        return text
