"""The daemon's config: one TOML file per drone, one frozen typed tree (docs/design.md §4 defaults).

Unknown keys and bad values are refused with the key path and the reason
(``agent.configtree``); CLI overrides for the common keys go through the same checks.

    id = 3
    swarm = "lab"
    [link]        connect = "serial:///dev/ttyAMA0:921600", origin_ned_m = [0, 4, 0]
    [transport]   listen = ["tcp/0.0.0.0:7447"], connect = [...], multicast_scouting = false
    [planner]     kind = "gatp", bundle = "", period_s = 0.5, layer_deadline_s = 0.1, terminal_radius_m = 0.5
    [control]     rate_hz = 100, nodes = 15, horizon_s = 1.5, qp_interface = "riccati"
    [safety]      battery_land_pct = 20, clock_offset_limit_s = 0.02, min_neighbours = 0, join_timeout_s = 30
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from agent.configtree import ConfigError, build, load_toml
from agent.rounds import DEFAULT_DEADLINE_S, RoundConfig
from agent.terminal import DEFAULT_RADIUS_M as DEFAULT_TERMINAL_RADIUS_M
from agent.terminal import DEFAULT_STALL_M as DEFAULT_TERMINAL_STALL_M
from flight import check_rate_hz
from flight.controller import ControllerConfig
from flight.io import LinkUrl, LinkUrlError
from flight.link import LinkConfig, parse_px4_params
from flight.mavlink_io import read_signing_key
from flight.nmpc import NmpcConfig
from flight.safety import SafetyConfig


def _derived():
    """A config object the tree builds once from its own keys (in ``__post_init__``, with :func:`_hold`) and the
    flight stack then uses as it is: one object, never a copy repacked at the use site. Not a TOML key."""
    return field(init=False, repr=False, compare=False)


def _hold(section, name: str, value) -> None:
    object.__setattr__(section, name, value)  # frozen: set once, while the section is being built


@dataclass(frozen=True)
class LinkSection:
    connect: str = "udpin://127.0.0.1:14540"  # PX4 SITL's offboard port; serial:///dev/ttyX:921600 on a drone
    sysid: int = 0  # 0: the vehicle id
    origin_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the vehicle's EKF origin in the swarm frame
    # MAVLink 2 signing with the vehicle's key (docs/flight.md#signing): 64 hex chars here, or better in a file
    # only the daemon reads (signing_key_file); both empty: an unsigned link
    signing_key_hex: str = ""
    signing_key_file: str = ""
    # PARAM_SET on the vehicle before arming, read back: "swarm" (COM_OBL_RC_ACT=5, COM_OF_LOSS_T=0.5) or
    # "NAME=VALUE,..."; empty: set nothing (the vehicle must already be configured: docs/px4.md)
    set_px4_params: str = ""

    def __post_init__(self) -> None:
        try:
            LinkUrl.parse(self.connect)
        except LinkUrlError as e:
            raise ValueError(f"connect: {e}") from None
        if self.set_px4_params:
            parse_px4_params(self.set_px4_params)
        if not 0 <= self.sysid <= 250:
            raise ValueError("sysid must be in [0, 250] (0: the vehicle id)")
        self.signing_key  # noqa: B018 (reads and checks the key now, not at link-up)

    @property
    def signing_key(self) -> str:
        """The signing key as 64 hex chars, or empty."""
        return read_signing_key(self.signing_key_hex, self.signing_key_file)

    @property
    def px4_params(self) -> tuple[tuple[str, float], ...]:
        return parse_px4_params(self.set_px4_params) if self.set_px4_params else ()


@dataclass(frozen=True)
class ImpairSection:
    """Receive-side link impairment (tests and the delay study): off unless set."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    streams: tuple[str, ...] = ("emb",)  # the paper's delay study delays embeddings only
    seed: int = 0
    burst_len: float = 0.0  # mean loss-burst length in messages (Gilbert-Elliott); 0: i.i.d. loss
    duplicate: float = 0.0  # probability a message is delivered twice
    duplicate_delay_s: float = 0.0  # the copy's lag behind the original (a replay, when long)
    emb_delay_s: float = 0.0  # the delay study's D/2, added on ``emb`` (whether or not emb is in ``streams``)

    def __post_init__(self) -> None:
        if self.delay_s < 0 or self.jitter_s < 0 or not 0 <= self.loss < 1 or not 0 <= self.emb_delay_s <= 10:
            raise ValueError("delay_s and jitter_s must be >= 0, emb_delay_s in [0, 10] s and loss in [0, 1)")
        bad = [s for s in self.streams if s not in ("emb", "beacon", "status", "mission", "cmd")]
        if bad:
            raise ValueError(f"streams: unknown stream {bad[0]!r}")
        self.rule()  # the impairment's own ranges

    def rule(self):
        from transport.impair import LinkImpairment

        return LinkImpairment(self.delay_s, self.jitter_s, self.loss, burst_len=self.burst_len,
                              duplicate=self.duplicate, duplicate_delay_s=self.duplicate_delay_s)

    def rules(self) -> dict:
        """Per-stream rules (transport.impair.stream_rules); empty when nothing is impaired."""
        from transport.impair import stream_rules

        return stream_rules(self.rule(), self.streams, self.emb_delay_s)

    @property
    def active(self) -> bool:
        return bool(self.rules())


@dataclass(frozen=True)
class TransportSection:
    backend: Literal["zenoh", "memory"] = "zenoh"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False  # true for a WiFi swarm without known endpoints
    lease_ms: int = 1000
    beacon_hz: float = 20.0
    status_hz: float = 2.0
    ping_hz: float = 1.0
    # the viewer's debug topic (subgoal, predicted path, planner graph: docs/viewing.md); 0: off. Zenoh sends it
    # only where a viewer subscribes
    debug_hz: float = 5.0
    impair: ImpairSection = field(default_factory=ImpairSection)

    def __post_init__(self) -> None:
        if not 200 <= self.lease_ms <= 60000:
            raise ValueError("lease_ms must be in [200, 60000]")
        for name in ("beacon_hz", "status_hz", "ping_hz"):
            if not 0.1 <= getattr(self, name) <= 100:
                raise ValueError(f"{name} must be in [0.1, 100]")
        if not (self.debug_hz == 0 or 0.1 <= self.debug_hz <= 20):
            raise ValueError("debug_hz must be 0 (off) or in [0.1, 20]")
        if self.backend == "zenoh" and not (self.listen or self.connect or self.multicast_scouting):
            raise ValueError("a zenoh session needs listen or connect endpoints, or multicast_scouting = true")


@dataclass(frozen=True)
class ViewSection:
    """One drone's own live Foxglove view (docs/viewing.md): "" off, else HOST:PORT to serve it on."""

    foxglove: str = ""

    def __post_init__(self) -> None:
        if self.foxglove:
            from agent.view import parse_bind

            parse_bind(self.foxglove)  # one line naming the bad address


@dataclass(frozen=True)
class PlannerSection:
    kind: Literal["gatp", "hungarian"] = "gatp"
    bundle: str = ""  # a model bundle folder; empty: the shipped GATP-f1
    period_s: float = 0.5
    layer_deadline_s: float = DEFAULT_DEADLINE_S
    spatial_horizon_m: float = 4.0  # S_p = v_max T_p
    wake: Literal["arrival", "tick"] = "arrival"  # compute a layer when its embeddings arrive, or at the next tick
    # the live daemon runs the planner on a worker thread: a slow inference never holds a control tick
    # (inline, a 300 ms GATP held the 25 Hz loop for whole rounds: docs/faults.md, scenario 15)
    off_loop: bool = True
    inject_inference_delay_s: float = 0.0  # fault injection only: every GATP inference this much slower
    # the local terminal rule (agent/terminal.py, docs/planner.md#the-terminal-rule): a goal this close that no
    # known neighbour is nearer to is taken, and a robot the planner leaves standing (its subgoal within
    # terminal_stall_m) on no goal takes an uncovered one; terminal_radius_m = 0: off, the paper's planner
    terminal_radius_m: float = DEFAULT_TERMINAL_RADIUS_M
    terminal_stall_m: float = DEFAULT_TERMINAL_STALL_M

    # the planner's round schedule, as agent.rounds runs it
    rounds: RoundConfig = _derived()

    def __post_init__(self) -> None:
        if not 0.05 <= self.period_s <= 10 or not 0 < self.layer_deadline_s <= 10:
            raise ValueError("period_s must be in [0.05, 10] s and layer_deadline_s in (0, 10] s")
        _hold(self, "rounds", RoundConfig(period_s=self.period_s, layer_deadline_s=self.layer_deadline_s))
        if not 0.5 <= self.spatial_horizon_m <= 50:
            raise ValueError("spatial_horizon_m must be in [0.5, 50] m")
        if not 0.0 <= self.inject_inference_delay_s <= 5.0:
            raise ValueError("inject_inference_delay_s must be in [0, 5] s")
        if not 0.0 <= self.terminal_radius_m <= 20.0 or not 0.0 <= self.terminal_stall_m <= 5.0:
            raise ValueError("terminal_radius_m must be in [0, 20] m (0: off) and terminal_stall_m in [0, 5] m")


@dataclass(frozen=True)
class ControlSection:
    rate_hz: float = 100.0
    # the NMPC's shooting nodes and horizon: their defaults and ranges are flight.nmpc.NmpcConfig's
    nodes: int = NmpcConfig.nodes
    horizon_s: float = NmpcConfig.horizon_s
    output: Literal["attitude", "rates"] = "attitude"
    # riccati: swarmd's own IPM in one C call; direct: hpipm in one C call; casadi: CasADi's conic
    qp_interface: Literal["riccati", "direct", "casadi"] = "riccati"
    fence_margin_m: float = 2.0  # the geofence is the mission area plus this
    # time every tick's stages on the CPU clock (flight/profile.py; swarmd bench tick): the summary's tick_profile
    profile_ticks: bool = False
    # the NMPC this section asks for (everything else at NmpcConfig's defaults): the controller flies this object
    nmpc: NmpcConfig = _derived()

    def __post_init__(self) -> None:
        check_rate_hz(self.rate_hz, "rate_hz")
        try:
            _hold(self, "nmpc", NmpcConfig(nodes=self.nodes, horizon_s=self.horizon_s, qp_interface=self.qp_interface))
        except ValueError as e:
            raise ValueError(str(e).removeprefix("nmpc.")) from None
        if not 0.5 <= self.fence_margin_m <= 100:
            raise ValueError("fence_margin_m must be in [0.5, 100] m")


JOIN_TIMEOUT_S = 30.0  # the daemon's and the launcher's (swarmd launch --join-timeout) default


@dataclass(frozen=True)
class SafetySection:
    battery_land_pct: float = 20.0
    # docs/design.md §3: refuse take-off beyond it; the barrier's radius budgets the same bound (barrier below)
    clock_offset_limit_s: float = SafetyConfig.clock_offset_bound_s
    # in flight, this daemon's clock found beyond clock_offset_limit_s flies non-cooperative (FALLBACK); beyond
    # this it lands: half a planning period, past which its rounds no longer line up with the swarm's
    clock_skew_land_s: float = 0.25
    min_neighbours: int = 0  # systemd READY waits for this many neighbours
    mission_end: Literal["hold", "land"] = "hold"  # after the mission completes or times out
    # a mission that names its vehicles: one never heard this long after take-off makes this vehicle land (it
    # would fly blind of a swarm member: no beacon, so no barrier against it)
    join_timeout_s: float = JOIN_TIMEOUT_S
    # before take-off: up to this long after the mission arrives, wait for its named vehicles to be heard, so
    # that each one's clock offset is checked first (a daemon that took off before its neighbour's first beacon
    # flew beside a clock 50 ms off, unchecked)
    join_wait_s: float = 5.0
    # the estimator the swarm flies on, and the barrier's budget for its error (each vehicle's and each
    # neighbour's): 0 = that estimator's measured p99 (flight.safety.ESTIMATE_P99_M), the smallest allowed
    estimator: Literal["mocap", "px4-sih"] = "mocap"
    estimate_error_m: float = 0.0
    # the barrier's settings (flight.safety), built from the keys above: the controller flies this object, so the
    # clock bound it budgets is the one take-off is refused beyond
    barrier: SafetyConfig = _derived()

    def __post_init__(self) -> None:
        if not 0 <= self.battery_land_pct < 100:
            raise ValueError("battery_land_pct must be in [0, 100)")
        if not 0.001 <= self.clock_offset_limit_s <= 1.0:
            raise ValueError("clock_offset_limit_s must be in [0.001, 1] s")
        if not self.clock_offset_limit_s <= self.clock_skew_land_s <= 10.0:
            raise ValueError("clock_skew_land_s must be in [clock_offset_limit_s, 10] s")
        if self.min_neighbours < 0:
            raise ValueError("min_neighbours must be >= 0")
        if not 1.0 <= self.join_timeout_s <= 600.0:
            raise ValueError("join_timeout_s must be in [1, 600] s")
        if not 0.0 <= self.join_wait_s <= self.join_timeout_s:
            raise ValueError("join_wait_s must be in [0, join_timeout_s] s")
        # a budget below the estimator's floor: refused here
        _hold(self, "barrier", SafetyConfig.for_estimator(self.estimator, self.estimate_error_m,
                                                          clock_offset_bound_s=self.clock_offset_limit_s))


@dataclass(frozen=True)
class SecuritySection:
    """Who may task and stop this vehicle (docs/security.md)."""

    # the operators' Ed25519 public keys (``swarmd keys operator``): missions and commands must carry a valid,
    # fresh, not-replayed signature of one of them. Empty: not authenticated (any process that reaches the
    # swarm's Zenoh can task or stop it; the daemon says so at start)
    operator_keys: tuple[str, ...] = ()
    window_s: float = 30.0  # a signed record's stamp this close to the swarm clock (risk-reducing commands: any)
    # where the last accepted sequence number per operator is kept across restarts; "": the state directory
    # ($STATE_DIRECTORY, else ~/.local/state/swarmd)/replay-<swarm>-<id>.json
    replay_state: str = ""
    # the swarm's TLS (``swarmd keys init`` / ``issue``, docs/security.md#transport): Zenoh over mutual TLS with
    # this CA only, and on every link the access-control list (vehicle K puts only its own streams; missions and
    # commands only from the operators named here). All three files or none; none: plain TCP, where anyone who
    # reaches an endpoint is heard
    ca_cert: str = ""
    cert: str = ""
    key: str = ""
    tls_operators: tuple[str, ...] = ()
    # the swarm's deny list (``swarmd keys revoke``, docs/security.md#revocation), signed by one of operator_keys:
    # the names in it are left out of the ACL and their vehicles' traffic is dropped. "": nothing revoked
    revoked: str = ""

    def __post_init__(self) -> None:
        from transport.pki import PkiError, common_name

        if not 1.0 <= self.window_s <= 3600.0:
            raise ValueError("window_s must be in [1, 3600] s")
        given = [bool(self.ca_cert), bool(self.cert), bool(self.key)]
        if any(given) and not all(given):
            raise ValueError("ca_cert, cert and key: give all three (the swarm's TLS) or none")
        if self.tls_operators and not all(given):
            raise ValueError("tls_operators needs the swarm's TLS (ca_cert, cert, key)")
        if self.revoked and not self.operator_keys:
            raise ValueError("revoked needs operator_keys: the deny list is checked against an operator's signature")
        for name in self.tls_operators:
            try:
                common_name("x", "operator", name)
            except PkiError as e:
                raise ValueError(f"tls_operators: {e}") from None

    @property
    def tls_files(self):
        """transport.pki.TlsFiles, or None without TLS."""
        from transport.pki import TlsFiles

        return TlsFiles(self.ca_cert, self.cert, self.key) if self.ca_cert else None


@dataclass(frozen=True)
class AgentConfig:
    id: int = 1
    swarm: str = "default"
    area_ne_m: tuple[float, float, float, float] = (0.0, 0.0, 20.0, 20.0)  # planning area: n0, e0, n1, e1
    altitude_m: float = 2.0  # flight altitude when the mission does not say
    clock_offset_s: float = 0.0  # added to the swarm clock (tests of the clock check only)
    link: LinkSection = field(default_factory=LinkSection)
    transport: TransportSection = field(default_factory=lambda: TransportSection(multicast_scouting=True))
    planner: PlannerSection = field(default_factory=PlannerSection)
    control: ControlSection = field(default_factory=ControlSection)
    safety: SafetySection = field(default_factory=SafetySection)
    security: SecuritySection = field(default_factory=SecuritySection)
    view: ViewSection = field(default_factory=ViewSection)
    # what the flight stack is built from (agent.daemon.flight_session): the controller holds the sections' own
    # NMPC and barrier objects, the link this vehicle's id, origin, key and the control rate as its odometry rate
    controller: ControllerConfig = _derived()
    link_config: LinkConfig = _derived()

    def __post_init__(self) -> None:
        from transport.keys import KeyExprError, check_swarm

        if not 1 <= self.id <= 250:
            raise ValueError("id must be in [1, 250]")
        try:
            check_swarm(self.swarm)
        except KeyExprError as e:
            raise ValueError(str(e)) from None
        n0, e0, n1, e1 = self.area_ne_m
        if not (n1 > n0 and e1 > e0):
            raise ValueError("area_ne_m must be [north_min, east_min, north_max, east_max] with max > min")
        if not 0.5 <= self.altitude_m <= 120:
            raise ValueError("altitude_m must be in [0.5, 120] m")
        if not math.isfinite(self.clock_offset_s) or abs(self.clock_offset_s) > 10:
            raise ValueError("clock_offset_s must be within +-10 s")
        if self.security.tls_files is not None and self.transport.backend == "zenoh":
            t = self.transport
            plain = [e for e in t.listen + t.connect if not e.startswith("tls/")]
            if plain:
                raise ValueError(f"transport: endpoint {plain[0]!r} is not TLS; with [security] ca_cert, cert and "
                                 "key every endpoint is tls/HOST:PORT")
            if t.multicast_scouting:
                raise ValueError("transport.multicast_scouting must be false with the swarm's TLS: list the peers' "
                                 "tls/ endpoints")
        c = self.control
        m = c.fence_margin_m
        _hold(self, "controller", ControllerConfig(rate_hz=c.rate_hz, output=c.output, safety=self.safety.barrier,
                                                   nmpc=c.nmpc, fence_lo_ned_m=(n0 - m, e0 - m, -120.0),
                                                   fence_hi_ned_m=(n1 + m, e1 + m, 1e3)))
        _hold(self, "link_config", LinkConfig(sysid=self.sysid, origin_ned_m=self.link.origin_ned_m,
                                              odometry_hz=c.rate_hz, signing_key_hex=self.link.signing_key,
                                              set_params=self.link.px4_params))

    @property
    def sysid(self) -> int:
        return self.link.sysid or self.id


def _set(tree: dict, dotted: str, value: Any) -> None:
    node = tree
    parts = dotted.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"agent.{dotted}: {p} is not a table")
    node[parts[-1]] = value


def load_agent_config(path: str | Path | None = None, **overrides: Any) -> AgentConfig:
    """The file's tree (top level, or an ``[agent]`` table), then ``overrides`` by dotted key."""
    data: dict = {}
    if path:
        raw = load_toml(path)
        data = dict(raw["agent"]) if set(raw) == {"agent"} else dict(raw)
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for k, v in overrides.items():
        if v is not None:
            _set(data, k, v)
    return build(AgentConfig, data, "agent")
