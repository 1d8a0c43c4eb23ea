"""The simulator's frozen, validated config tree (``[sim]`` in a TOML file)."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Literal

from agent.configtree import ConfigError, build, load_toml
from flight.mavlink_io import read_signing_key

MAX_PORT = 65535


@dataclass(frozen=True)
class RealismConfig:
    """Sensor noise, link latency, wind and battery. Defaults follow the issue's profile."""

    enabled: bool = True
    pos_noise_m: float = 0.02
    vel_noise_mps: float = 0.05
    telemetry_latency_s: float = 0.02
    wind_mean_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_mps: float = 1.0
    gust_tau_s: float = 2.0
    battery_capacity_mah: float = 5000.0
    battery_cells: int = 4
    battery_drain_scale: float = 1.0  # > 1 drains faster (for tests of low-battery behaviour)
    # the position estimate's error against truth (sim/realism.py): "mocap" = the white noise above only;
    # "px4-sih" = PX4 v1.16 SIH's EKF2, a slowly wandering bias of ~0.2 m horizontally and ~0.3 m vertically
    estimator: Literal["mocap", "px4-sih"] = "mocap"
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("pos_noise_m", "vel_noise_mps", "telemetry_latency_s", "gust_sigma_mps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        if self.telemetry_latency_s > 1.0:
            raise ValueError("telemetry_latency_s must be <= 1 s")
        if self.gust_tau_s <= 0:
            raise ValueError("gust_tau_s must be > 0")
        if self.battery_capacity_mah <= 0 or self.battery_cells < 1 or self.battery_drain_scale < 0:
            raise ValueError("battery_capacity_mah and battery_cells must be positive, battery_drain_scale >= 0")

    @classmethod
    def off(cls) -> RealismConfig:
        return cls(enabled=False)


@dataclass(frozen=True)
class FeedConfig:
    """Ground-truth neighbour feed: all true states to every vehicle's feed port."""

    enabled: bool = True
    base_port: int = 14700
    rate_hz: float = 20.0
    added_age_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz <= 200:
            raise ValueError("rate_hz must be in (0, 200]")
        if not 0 <= self.added_age_s <= 5.0:
            raise ValueError("added_age_s must be in [0, 5] s")


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of the swarm frame's origin (PX4 SITL's default home)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        if not (-90 < self.lat_deg < 90 and -180 <= self.lon_deg <= 180):
            raise ValueError("lat_deg/lon_deg out of range")


@dataclass(frozen=True)
class SimConfig:
    vehicles: int = 4
    host: str = "127.0.0.1"
    # where vehicle i's companion is, when not on ``host`` (one address per vehicle: swarmd launch --netns puts
    # each daemon in its own network namespace)
    vehicle_hosts: tuple[str, ...] = ()
    bind_base_port: int = 14580  # vehicle i listens on bind_base_port + i
    send_base_port: int = 14540  # and sends to send_base_port + i (PX4 SITL defaults)
    physics_hz: float = 500.0
    control_hz: float = 250.0  # PX4 inner loops (attitude, rate, allocation); motors held between
    wake_hz: float = 250.0  # pacing loop wake-ups; physics substeps in between
    engine: Literal["casadi", "numpy"] = "casadi"  # numpy: the readable reference, several times the CPU
    compile_kernel: bool = True  # build the casadi tick to C once (cached); False: CasADi's interpreter
    # COM_OBL_RC_ACT at start: PX4's default (0, needs RC: swarmd refuses it), or what a swarm sets
    failsafe_action: Literal["px4-default", "hold", "land"] = "px4-default"
    offboard_loss_timeout_s: float = 1.0  # COM_OF_LOSS_T at start (PX4's default; a swarm sets 0.5)
    speed: float = 1.0  # demos and viewing only; daemons expect real time
    spawn_spacing_m: float = 2.0  # grid layout when spawn_ned_m is empty
    spawn_ne_m: tuple[tuple[float, float], ...] = ()
    spawn_yaw_deg: float = 0.0
    first_sysid: int = 1  # vehicle i has MAVLink sysid first_sysid + i (a host simulating part of a swarm)
    # every vehicle's MAVLink 2 signing key at boot, as PX4 keeps it from an earlier SETUP_SIGNING (64 hex chars);
    # empty: no key until a SETUP_SIGNING sets one (docs/simulator.md#signing)
    mavlink_signing_key_hex: str = ""
    mavlink_signing_key_file: str = ""  # or the key in a file (64 hex chars)
    min_spawn_spacing_m: float = 1.0
    separation_threshold_m: float = 0.5  # d_safe: closer pairs count as violations
    drag: bool = True
    log_dir: str = ""
    log_rate_hz: float = 20.0
    realism: RealismConfig = field(default_factory=RealismConfig)
    feed: FeedConfig = field(default_factory=FeedConfig)
    origin: GeoOrigin = field(default_factory=GeoOrigin)

    def __post_init__(self) -> None:
        if not 1 <= self.vehicles <= 250:
            raise ValueError(f"vehicles must be in [1, 250] (MAVLink sysids), got {self.vehicles}")
        if not 1 <= self.first_sysid <= 251 - self.vehicles:
            raise ValueError(f"first_sysid must leave every sysid in [1, 250], got {self.first_sysid}")
        if self.physics_hz < 500:
            raise ValueError(f"physics_hz must be >= 500, got {self.physics_hz}")
        ratio = self.physics_hz / self.control_hz if self.control_hz > 0 else 0.0
        if not (100 <= self.control_hz <= self.physics_hz and abs(ratio - round(ratio)) < 1e-9):
            raise ValueError("control_hz must be >= 100 and divide physics_hz")
        if not 10 <= self.wake_hz <= self.physics_hz:
            raise ValueError("wake_hz must be in [10, physics_hz]")
        if not 0.1 <= self.offboard_loss_timeout_s <= 60.0:
            raise ValueError(f"offboard_loss_timeout_s must be in [0.1, 60] s, got {self.offboard_loss_timeout_s}")
        if not 0.05 <= self.speed <= 20:
            raise ValueError(f"speed must be in [0.05, 20], got {self.speed}")
        if self.vehicle_hosts and len(self.vehicle_hosts) != self.vehicles:
            raise ValueError(f"vehicle_hosts has {len(self.vehicle_hosts)} addresses for {self.vehicles} vehicles")
        if self.spawn_ne_m and len(self.spawn_ne_m) != self.vehicles:
            raise ValueError(f"spawn_ne_m has {len(self.spawn_ne_m)} points for {self.vehicles} vehicles")
        if self.spawn_spacing_m <= 0 or self.min_spawn_spacing_m < 0 or self.separation_threshold_m < 0:
            raise ValueError("spacings and thresholds must be positive")
        if not 0 < self.log_rate_hz <= 200:
            raise ValueError("log_rate_hz must be in (0, 200]")
        self.mavlink_signing_key  # noqa: B018 (reads and checks the key now)
        self._check_ports()
        self._check_spawn()

    @property
    def mavlink_signing_key(self) -> str:
        """Every vehicle's signing key at boot as 64 hex chars, or empty."""
        return read_signing_key(self.mavlink_signing_key_hex, self.mavlink_signing_key_file)

    def port_ranges(self) -> dict[str, range]:
        n = self.vehicles
        ranges = {
            "bind_base_port": range(self.bind_base_port, self.bind_base_port + n),
            "send_base_port": range(self.send_base_port, self.send_base_port + n),
        }
        if self.feed.enabled:
            ranges["feed.base_port"] = range(self.feed.base_port, self.feed.base_port + n)
        return ranges

    def _check_ports(self) -> None:
        ranges = self.port_ranges()
        for name, r in ranges.items():
            if r.start < 1024 or r.stop - 1 > MAX_PORT:
                raise ValueError(f"{name}: ports {r.start}..{r.stop - 1} outside 1024..{MAX_PORT}")
        for (a, ra), (b, rb) in itertools.combinations(ranges.items(), 2):
            lo, hi = max(ra.start, rb.start), min(ra.stop, rb.stop)
            if lo < hi:
                raise ValueError(
                    f"port layout overlaps: {a} {ra.start}..{ra.stop - 1} and {b} {rb.start}..{rb.stop - 1} "
                    f"share {lo}..{hi - 1} for {self.vehicles} vehicles; choose bases further apart")

    def spawn_points_ne_m(self) -> list[tuple[float, float]]:
        if self.spawn_ne_m:
            return [tuple(p) for p in self.spawn_ne_m]
        cols = math.ceil(math.sqrt(self.vehicles))
        return [(float(i // cols) * self.spawn_spacing_m, float(i % cols) * self.spawn_spacing_m)
                for i in range(self.vehicles)]

    def _check_spawn(self) -> None:
        pts = self.spawn_points_ne_m()
        for (i, a), (j, b) in itertools.combinations(enumerate(pts), 2):
            d = math.dist(a, b)
            if d < self.min_spawn_spacing_m:
                raise ValueError(f"spawn points of vehicles {i} and {j} are {d:.2f} m apart, "
                                 f"closer than min_spawn_spacing_m = {self.min_spawn_spacing_m} m")


def load_sim_config(path: str | None = None, **overrides) -> SimConfig:
    """The ``[sim]`` table of a TOML file (or defaults), then CLI overrides (None = keep)."""
    data: dict = {}
    if path:
        doc = load_toml(path)
        unknown = sorted(set(doc) - {"sim"})
        if unknown:
            raise ConfigError(f"{path}: unknown table [{unknown[0]}] (expected [sim])")
        data = dict(doc.get("sim", {}))
    for key, value in overrides.items():
        if value is None:
            continue
        if "." in key:
            table, sub = key.split(".", 1)
            data.setdefault(table, {})
            data[table] = {**data[table], sub: value}
        else:
            data[key] = value
    return build(SimConfig, data, "sim")
