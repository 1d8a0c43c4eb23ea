"""The run folder's artifacts a person opens: the trajectory plot and an MCAP log (Foxglove).

MCAP channels (JSON encoding, JSON-schema): ``/vehicle<i>/pose`` as ``foxglove.PoseInFrame``
(frame ``swarm_ned``) from the simulator's ground truth, ``/events`` (simulator events),
``/agent<i>/events`` (each daemon's report events, stamped from the daemon's start).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

POSE_SCHEMA = {
    "type": "object", "title": "foxglove.PoseInFrame",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {
            "position": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
            "orientation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}}},
    },
}
EVENT_SCHEMA = {"type": "object", "title": "swarmd.Event",
                "properties": {"t_s": {"type": "number"}, "id": {"type": "integer"}, "text": {"type": "string"}}}


def plot_trajectories(path: Path, truth_pos: np.ndarray, plan, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(7, 7))
    if truth_pos.size:
        for i in range(truth_pos.shape[1]):
            ax.plot(truth_pos[:, i, 1], truth_pos[:, i, 0], lw=1)
            ax.plot(truth_pos[0, i, 1], truth_pos[0, i, 0], "k.", ms=4)
            ax.add_patch(Circle((truth_pos[-1, i, 1], truth_pos[-1, i, 0]), 0.25, fill=False, ls=":", lw=0.8))
    for k, st in enumerate(plan.stages):
        ax.plot(st.goals_ne_m[:, 1], st.goals_ne_m[:, 0], "x", ms=7, label=f"goals, stage {k + 1} ({st.task})")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ct = summary.get("coverage_time_s")
    md = summary.get("min_separation_m")
    ax.set_title(f"{', '.join(summary['mission']['stages'])} · coverage time "
                 f"{f'{ct:.1f} s' if ct is not None else 'incomplete'} · min separation "
                 f"{f'{md:.2f} m' if md is not None else '-'} (dotted: d_safe/2 around the final positions)",
                 fontsize=9)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_mcap(path: Path, run_dir: Path) -> None:
    from mcap.writer import Writer

    traj = run_dir / "sim" / "trajectory.csv"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="swarmd")
        pose_schema = w.register_schema("foxglove.PoseInFrame", "jsonschema", json.dumps(POSE_SCHEMA).encode())
        ev_schema = w.register_schema("swarmd.Event", "jsonschema", json.dumps(EVENT_SCHEMA).encode())
        channels: dict[str, int] = {}

        def channel(topic: str, schema: int) -> int:
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "json", schema)
            return channels[topic]

        def put(topic: str, schema: int, t_s: float, msg: dict) -> None:
            ns = int(max(t_s, 0.0) * 1e9)
            w.add_message(channel(topic, schema), log_time=ns, publish_time=ns, data=json.dumps(msg).encode())

        if traj.exists():
            with traj.open() as fh:
                for row in csv.DictReader(fh):
                    t = float(row["t_s"])
                    sec = int(t)
                    put(f"/vehicle{int(row['id']) + 1}/pose", pose_schema, t, {
                        "timestamp": {"sec": sec, "nsec": int((t - sec) * 1e9)}, "frame_id": "swarm_ned",
                        "pose": {"position": {"x": float(row["north_m"]), "y": float(row["east_m"]),
                                              "z": float(row["down_m"])},
                                 "orientation": {"x": float(row["qx"]), "y": float(row["qy"]), "z": float(row["qz"]),
                                                 "w": float(row["qw"])}}})
        events = run_dir / "sim" / "events.jsonl"
        if events.exists():
            for line in events.read_text().splitlines():
                e = json.loads(line)
                put("/events", ev_schema, e["t_s"], {"t_s": e["t_s"], "id": e["id"], "text": e["event"]})
        for rep in sorted(run_dir.glob("agent*.json")):
            r = json.loads(rep.read_text())
            for e in r.get("events", []):
                put(f"/agent{r['id']}/events", ev_schema, e["t_s"],
                    {"t_s": e["t_s"], "id": r["id"], "text": f"{e['kind']}: {e['text']}"})
        w.finish()
