"""The swarm as a person sees it: a Foxglove scene and plots, served live over Foxglove's WebSocket protocol and
recorded into a run's MCAP as the run goes (docs/viewing.md). ``swarmd launch`` shows the whole swarm from ground
truth; ``swarmd agent --foxglove`` shows one drone's own view (itself, the neighbours its beacons gave, its plan).

Topics (stable; Foxglove's own schemas from ``foxglove-sdk``, protobuf-encoded, except ``/metrics``):

- ``/scene`` (``foxglove.SceneUpdate``, 5 Hz, frame ``swarm_ned``): entity ``vehicle<i>`` (a sphere of
  d_safe/2 in its mode's colour, the inflated d_eff/2 around it, a label), ``goals`` (green covered, red not),
  ``subgoal<i>`` (the subgoal it flies, and a line to it), ``path<i>`` (the NMPC's predicted positions over its
  horizon), ``graph`` (an edge to each of the neighbours its last GATP round used);
- ``/vehicle<i>/pose`` (``foxglove.PoseInFrame``, 20 Hz): ground truth from the simulator's feed (the launcher),
  or the beacons' estimates (a daemon);
- ``/tf`` (``foxglove.FrameTransform``, 1 Hz): ``world`` (x east, y north, z up) to ``swarm_ned``;
- ``/metrics`` (JSON, 2 Hz): goals covered, separation (now and the minimum so far), the planner's per-layer comm
  delay and round time, the NMPC step time (medians over the vehicles);
- ``/events`` (``foxglove.Log``): events, and every phase change.

:func:`scene_update` and :func:`metrics` are pure: a :class:`ViewState` in, messages out. :class:`SwarmView` is
the thin adapter: a Foxglove context with its channels, the MCAP writer and, when asked, the WebSocket server.
The server is read-only (no client publishing, services or parameters): it is never a command path, and the SDK
keeps a bounded backlog per client, dropping the oldest, so a slow viewer costs nothing anyone waits on.
"""

from __future__ import annotations

import ipaddress
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SCENE_HZ = 5.0
POSE_HZ = 20.0
METRICS_HZ = 2.0
TF_HZ = 1.0
FRAME = "swarm_ned"
DEFAULT_PORT = 8765
BACKLOG_MESSAGES = 256  # per client; the oldest go first

# phase -> RGBA: flying the mission blue, PX4 in charge orange, landing / landed grey, faults red
PHASE_COLOURS = {"flying": (0.15, 0.45, 0.95, 0.55), "takeoff": (0.3, 0.7, 0.95, 0.55),
                 "external": (1.0, 0.55, 0.0, 0.6), "landing": (0.6, 0.6, 0.6, 0.5), "landed": (0.4, 0.4, 0.4, 0.4),
                 "failsafe": (0.9, 0.1, 0.1, 0.6)}
OTHER_COLOUR = (0.7, 0.7, 0.7, 0.4)

METRICS_SCHEMA = {
    "type": "object", "title": "swarmd.Metrics",
    "properties": {k: {"type": "number"} for k in (
        "t_s", "goals_covered", "goals", "separation_now_m", "separation_min_m", "comm_delay_ms_p50",
        "round_ms_p50", "nmpc_ms_p50", "vehicles_flying")},
}


@dataclass
class ViewState:
    """What the view shows at one instant; positions NED in the swarm frame."""

    pos_ned_m: np.ndarray  # (n, 3) ground truth
    phases: dict[int, str]  # vehicle id -> phase, from its status
    goals_ne_m: np.ndarray  # (g, 2), the current stage's
    covered: np.ndarray  # (g,) bool
    altitude_m: float
    d_safe_m: float
    d_eff_m: float
    debug: dict = field(default_factory=dict)  # vehicle id -> transport.wire.Debug
    planner: dict = field(default_factory=dict)  # vehicle id -> {"comm_ms_p50": .., "round_ms_p50": ..} (status)
    separation_min_m: float = math.inf


def separation_now_m(pos_ned_m: np.ndarray) -> float:
    """The smallest distance between two known vehicles (rows that are not finite are not known)."""
    p = pos_ned_m[np.all(np.isfinite(pos_ned_m), axis=1)]
    n = len(p)
    if n < 2:
        return math.inf
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    return float(np.min(d[np.triu_indices(n, 1)]))


def scene_update(s: ViewState):
    from foxglove.messages import (
        Color,
        CubePrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        SpherePrimitive,
        TextPrimitive,
        Vector3,
    )

    def pose(p) -> Pose:
        return Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                    orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))

    def colour(c) -> Color:
        return Color(r=c[0], g=c[1], b=c[2], a=c[3])

    def ball(p, d: float, c) -> SpherePrimitive:
        return SpherePrimitive(pose=pose(p), size=Vector3(x=d, y=d, z=d), color=colour(c))

    ents = []
    known = np.all(np.isfinite(s.pos_ned_m), axis=1)
    for i, p in enumerate(s.pos_ned_m):
        vid = i + 1
        if not known[i]:
            continue
        phase = s.phases.get(vid, "?")
        c = PHASE_COLOURS.get(phase, OTHER_COLOUR)
        ents.append(SceneEntity(frame_id=FRAME, id=f"vehicle{vid}", spheres=[
            ball(p, s.d_safe_m, c), ball(p, s.d_eff_m, (c[0], c[1], c[2], 0.12))],
            texts=[TextPrimitive(pose=pose(p + np.array([0.0, 0.0, -0.6])), billboard=True, font_size=14.0,
                                 scale_invariant=True, color=colour((1, 1, 1, 1)), text=f"{vid} {phase}")]))
    z = -s.altitude_m
    ents.append(SceneEntity(frame_id=FRAME, id="goals", spheres=[
        ball((g[0], g[1], z), 0.3, (0.1, 0.8, 0.2, 0.8) if ok else (0.9, 0.15, 0.15, 0.8))
        for g, ok in zip(s.goals_ne_m, s.covered)]))
    edges = []
    for vid, d in sorted(s.debug.items()):
        if not (1 <= vid <= len(s.pos_ned_m) and known[vid - 1]):
            continue
        me = s.pos_ned_m[vid - 1]
        if d.subgoal_ne_m is not None:
            sg = (d.subgoal_ne_m[0], d.subgoal_ne_m[1], z)
            ents.append(SceneEntity(frame_id=FRAME, id=f"subgoal{vid}", cubes=[
                CubePrimitive(pose=pose(sg), size=Vector3(x=0.2, y=0.2, z=0.2), color=colour((1, 0.9, 0.1, 0.9)))],
                lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.02,
                                     points=[Point3(x=float(me[0]), y=float(me[1]), z=float(me[2])),
                                             Point3(x=float(sg[0]), y=float(sg[1]), z=float(sg[2]))],
                                     color=colour((1, 0.9, 0.1, 0.6)))]))
        if len(d.path_ned_m):
            ents.append(SceneEntity(frame_id=FRAME, id=f"path{vid}", lines=[
                LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.03,
                              points=[Point3(x=float(q[0]), y=float(q[1]), z=float(q[2])) for q in d.path_ned_m],
                              color=colour((0.2, 0.9, 0.9, 0.9)))]))
        for j in d.neighbours:
            if 1 <= j <= len(s.pos_ned_m) and known[j - 1]:
                q = s.pos_ned_m[j - 1]
                edges += [Point3(x=float(me[0]), y=float(me[1]), z=float(me[2])),
                          Point3(x=float(q[0]), y=float(q[1]), z=float(q[2]))]
    ents.append(SceneEntity(frame_id=FRAME, id="graph", lines=[
        LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=0.01, points=edges,
                      color=colour((0.8, 0.5, 1.0, 0.5)))] if edges else []))
    return SceneUpdate(entities=ents)


def metrics(s: ViewState, t_s: float) -> dict:
    def med(xs):
        xs = [x for x in xs if x is not None and x >= 0]
        return round(float(np.median(xs)), 3) if xs else None

    now = separation_now_m(s.pos_ned_m)
    return {"t_s": round(t_s, 3), "goals_covered": int(np.sum(s.covered)), "goals": int(len(s.covered)),
            "separation_now_m": round(now, 3) if math.isfinite(now) else None,
            "separation_min_m": round(s.separation_min_m, 3) if math.isfinite(s.separation_min_m) else None,
            "comm_delay_ms_p50": med([p.get("comm_ms_p50") for p in s.planner.values()]),
            "round_ms_p50": med([p.get("round_ms_p50") for p in s.planner.values()]),
            "nmpc_ms_p50": med([d.nmpc_ms for d in s.debug.values()]),
            "vehicles_flying": sum(ph == "flying" for ph in s.phases.values())}


def protobuf_decoder(schema_name: str, file_descriptor_set: bytes):
    """``bytes -> message`` for a channel's protobuf schema as Foxglove advertises it and MCAP stores it (readers of
    a recording: swarm/snapshot.py, the tests)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name)).FromString


def parse_bind(text: str) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``:PORT`` (loopback and 8765 by default); ValueError with one line."""
    host, sep, port = text.rpartition(":") if ":" in text else (text, "", "")
    host = host or "127.0.0.1"
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"--foxglove {text!r}: expected HOST:PORT with an IP address, e.g. 127.0.0.1:8765") from None
    try:
        p = int(port) if sep else DEFAULT_PORT
    except ValueError:
        raise ValueError(f"--foxglove {text!r}: the port must be a number") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"--foxglove {text!r}: the port must be in [0, 65535]")
    return host, p


def is_loopback(host: str) -> bool:
    return ipaddress.ip_address(host).is_loopback


class SwarmView:
    """The channels, the MCAP recording (``mcap_path``) and, with ``bind``, the live WebSocket server."""

    def __init__(self, n: int, mcap_path: Path | None, bind: tuple[str, int] | None = None,
                 name: str = "swarmd") -> None:
        import foxglove
        from foxglove.channels import FrameTransformChannel, LogChannel, PoseInFrameChannel, SceneUpdateChannel

        self.ctx = foxglove.Context()
        self.scene = SceneUpdateChannel("/scene", context=self.ctx)
        self._pose_channel = lambda vid: PoseInFrameChannel(f"/vehicle{vid}/pose", context=self.ctx)  # noqa: E731
        self.poses = {i + 1: self._pose_channel(i + 1) for i in range(n)}  # more as more vehicles are heard
        self.tf = FrameTransformChannel("/tf", context=self.ctx)
        self.events = LogChannel("/events", context=self.ctx)
        self.metrics_ch = foxglove.Channel("/metrics", schema=METRICS_SCHEMA, message_encoding="json",
                                           context=self.ctx)
        self._agent_events: dict[int, object] = {}
        self.writer = foxglove.open_mcap(str(mcap_path), allow_overwrite=True, context=self.ctx) \
            if mcap_path is not None else None
        self.server = None
        if bind is not None:
            # read-only: no capabilities (no client publish, services, parameters)
            self.server = foxglove.start_server(name=name, host=bind[0], port=bind[1], capabilities=[],
                                                context=self.ctx, message_backlog_size=BACKLOG_MESSAGES)
        self._next = {"scene": 0.0, "pose": 0.0, "metrics": 0.0, "tf": 0.0}
        self.published = {"scene": 0, "pose": 0, "metrics": 0}

    @property
    def port(self) -> int | None:
        return None if self.server is None else self.server.port

    def due(self, t_s: float) -> bool:
        """Whether :meth:`update` at ``t_s`` would send anything."""
        return t_s >= min(self._next.values())

    def update(self, t_s: float, s: ViewState) -> None:
        """Log what is due at ``t_s`` (seconds, any monotonic origin)."""
        from foxglove.messages import FrameTransform, Pose, PoseInFrame, Quaternion, Timestamp, Vector3

        stamp = Timestamp.from_epoch_secs(time.time())
        if t_s >= self._next["tf"]:
            self._next["tf"] = t_s + 1.0 / TF_HZ
            # NED to a z-up world: x east, y north, z up (a 180 degree turn about the north-east diagonal)
            h = math.sqrt(0.5)
            self.tf.log(FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id=FRAME,
                                       translation=Vector3(x=0.0, y=0.0, z=0.0),
                                       rotation=Quaternion(x=h, y=h, z=0.0, w=0.0)))
        if t_s >= self._next["pose"]:
            self._next["pose"] = t_s + 1.0 / POSE_HZ
            for i, p in enumerate(s.pos_ned_m):
                if not np.all(np.isfinite(p)):
                    continue
                ch = self.poses.get(i + 1) or self.poses.setdefault(i + 1, self._pose_channel(i + 1))
                ch.log(PoseInFrame(timestamp=stamp, frame_id=FRAME, pose=Pose(
                    position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                    orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))))
            self.published["pose"] += 1
        if t_s >= self._next["scene"]:
            self._next["scene"] = t_s + 1.0 / SCENE_HZ
            self.scene.log(scene_update(s))
            self.published["scene"] += 1
        if t_s >= self._next["metrics"]:
            self._next["metrics"] = t_s + 1.0 / METRICS_HZ
            self.metrics_ch.log(json.dumps(metrics(s, t_s)))
            self.published["metrics"] += 1

    def event(self, text: str, *, name: str = "launch", log_time_ns: int | None = None, warning: bool = False,
              channel: str = "/events") -> None:
        from foxglove.channels import LogChannel
        from foxglove.messages import Log, LogLevel, Timestamp

        ns = log_time_ns if log_time_ns is not None else time.time_ns()
        ch = self.events
        if channel != "/events":
            ch = self._agent_events.setdefault(channel, LogChannel(channel, context=self.ctx))
        ch.log(Log(timestamp=Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000),
                   level=LogLevel.Warning if warning else LogLevel.Info, message=text, name=name), log_time=ns)

    def close(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self.writer is not None:
            self.writer.close()
            self.writer = None
