"""``swarmd view RUN``: a picture of a recorded run without Foxglove, drawn from its ``run.mcap``.

    swarmd view runs/20261222-120000                 # -> runs/20261222-120000/view.png, the scene mid-mission
    swarmd view runs/20261222-120000 --at 25 --out scene.png

Left: the scene seen from above at one instant (the same ``/scene`` message Foxglove's 3D panel draws): each vehicle's
d_safe/2 disc in its mode's colour and its d_eff/2 ring, goals (green covered, red not), subgoals, the NMPC's predicted
paths and the planner's graph. Right: ``/metrics`` over the run (goals covered, ground-truth separation).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _scenes(mcap: Path):
    from mcap.reader import make_reader

    from agent.view import protobuf_decoder

    scenes, metrics, decode = [], [], None
    with open(mcap, "rb") as f:
        for schema, ch, msg in make_reader(f).iter_messages(topics=["/scene", "/metrics"]):
            if ch.topic == "/metrics":
                metrics.append(json.loads(msg.data))
                continue
            if decode is None:
                decode = protobuf_decoder(schema.name, schema.data)
            scenes.append((msg.log_time, msg.data))
    return scenes, metrics, decode


def render(mcap: Path, png: Path, at_s: float | None = None) -> float:
    """Draw the scene at ``at_s`` seconds into the recording (default: the instant whose predicted paths are longest,
    the mission in full flight) and the metrics; returns the instant drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    scenes, metrics, decode = _scenes(mcap)
    if not scenes:
        raise ValueError(f"{mcap}: no /scene messages (a run from before the live view, or an empty recording)")
    t0 = scenes[0][0]
    if at_s is None:
        def motion(j: int) -> float:  # the horizontal length of every predicted path: the swarm in full flight
            total = 0.0
            for e in decode(scenes[j][1]).entities:
                if e.id.startswith("path"):
                    pts = np.array([(q.x, q.y) for q in e.lines[0].points])
                    total += float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))) if len(pts) > 1 else 0.0
            return total

        k = max(range(0, len(scenes), max(1, len(scenes) // 200)), key=motion)
    else:
        k = min(range(len(scenes)), key=lambda j: abs((scenes[j][0] - t0) / 1e9 - at_s))
    decoded = decode(scenes[k][1])
    at = (scenes[k][0] - t0) / 1e9
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.1, 1]})
    for e in decoded.entities:
        if e.id.startswith("vehicle"):
            inner, outer = e.spheres[0], e.spheres[1]
            p, c = inner.pose.position, inner.color
            ax.add_patch(Circle((p.y, p.x), inner.size.x / 2, color=(c.r, c.g, c.b, 0.8)))
            ax.add_patch(Circle((p.y, p.x), outer.size.x / 2, fill=False, ls="--", lw=0.8, color=(c.r, c.g, c.b)))
            ax.annotate(e.texts[0].text if e.texts else e.id, (p.y, p.x), xytext=(6, 6), textcoords="offset points",
                        fontsize=7)
        elif e.id == "goals":
            for g in e.spheres:
                ax.plot(g.pose.position.y, g.pose.position.x, "x", ms=8, mew=2,
                        color="tab:green" if g.color.g > g.color.r else "tab:red")
        elif e.id.startswith("subgoal"):
            q = e.cubes[0].pose.position
            ax.plot(q.y, q.x, "s", ms=4, color="gold")
            ln = e.lines[0].points
            ax.plot([ln[0].y, ln[1].y], [ln[0].x, ln[1].x], color="gold", lw=0.6)
        elif e.id.startswith("path"):
            pts = e.lines[0].points
            ax.plot([q.y for q in pts], [q.x for q in pts], color="c", lw=1.5)
        elif e.id == "graph" and e.lines:
            pts = e.lines[0].points
            for a, b in zip(pts[::2], pts[1::2]):
                ax.plot([a.y, b.y], [a.x, b.x], color="tab:purple", lw=0.5, alpha=0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(alpha=0.3)
    ax.set_title(f"/scene at {at:.1f} s: vehicles (d_safe/2, dashed d_eff/2), goals (x), subgoals, predicted "
                 "paths (cyan), planner graph (purple)", fontsize=8)
    if metrics:
        ts = [m["t_s"] for m in metrics]
        bx.plot(ts, [m["goals_covered"] for m in metrics], label="goals covered")
        bx.plot(ts, [m["separation_min_m"] for m in metrics], label="min separation so far (m, truth)")
        bx.plot(ts, [m["separation_now_m"] for m in metrics], label="separation now (m, truth)", alpha=0.6)
        bx.axhline(0.5, color="r", ls=":", lw=0.8, label="d_safe")
        bx.set_xlabel("launch time (s)")
        bx.legend(fontsize=8)
        bx.grid(alpha=0.3)
        bx.set_title("/metrics", fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return at


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="swarmd view", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("run", help="a run folder (swarmd launch, or a live stress run's launch folder) or its run.mcap")
    p.add_argument("--at", type=float, help="seconds into the recording (default: the mission in full flight)")
    p.add_argument("--out", help="the PNG (default: view.png in the run folder)")
    a = p.parse_args(argv)
    src = Path(a.run)
    mcap = src / "run.mcap" if src.is_dir() else src
    if not mcap.exists():
        print(f"swarmd view: {mcap}: no such recording", file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else mcap.parent / "view.png"
    try:
        at = render(mcap, out, a.at)
    except Exception as e:  # noqa: BLE001 - a truncated or foreign file: one line, not a traceback
        print(f"swarmd view: {mcap}: {e}", file=sys.stderr)
        return 2
    print(f"[view] {out}: the scene at {at:.1f} s and the run's metrics")
    return 0
