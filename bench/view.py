"""``swarmd bench view``: what a connected live viewer costs the laptop swarm (docs/viewing.md).

For each seed, two ``swarmd launch`` runs on the same spawn layout and mission, in alternating order: without
``--foxglove``, and with it and a Foxglove WebSocket client connected and subscribed to every channel (in this
process's thread, decoding nothing: it stands in for the Foxglove app, which would run on another machine). Both
record the run's MCAP. Reported per run and paired by seed: the CPU of every process of the run in flight (agents,
simulator, launcher) as a share of the machine, the agents' missed ticks (median and worst), violations.

    swarmd bench view --agents 10 --seeds 3 --task circle --out docs/bench/view.json
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import tempfile
import threading
from pathlib import Path

import numpy as np


def _client(port: int, stop: threading.Event, counts: dict) -> None:
    """Subscribe to everything the server advertises; count the bytes until ``stop``."""
    import websockets

    async def run() -> None:
        for _ in range(600):  # the server comes up with the launch
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", max_size=None,
                                              subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
                break
            except OSError:
                await asyncio.sleep(0.1)
        else:
            return
        async with ws:
            subs = 0
            while not stop.is_set():
                try:
                    msg = await asyncio.wait_for(ws.recv(), timeout=0.2)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(msg, str):
                    m = json.loads(msg)
                    if m.get("op") == "advertise":
                        new = [{"id": subs + k + 1, "channelId": ch["id"]} for k, ch in enumerate(m["channels"])]
                        subs += len(new)
                        try:
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                        except websockets.ConnectionClosed:  # the launch ended while channels came and went
                            return
                else:
                    counts["messages"] += 1
                    counts["bytes"] += len(msg)

    asyncio.run(run())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one(task: str, seed: int, a, viewer: bool, base: int, folder: Path) -> dict:
    from swarm.launch import LaunchConfig, agent_reports, run_launch

    port = _free_port()
    counts = {"messages": 0, "bytes": 0}
    stop = threading.Event()
    th = threading.Thread(target=_client, args=(port, stop, counts), daemon=True) if viewer else None
    if th:
        th.start()
    cfg = LaunchConfig(agents=a.agents, task=task, seed=seed, time_limit_s=a.time_limit, base_port=base,
                       foxglove=f"127.0.0.1:{port}" if viewer else "")
    try:
        with open(folder / "launch.log", "w") as log:
            s = run_launch(cfg, folder, progress=log)
    finally:
        stop.set()
        if th:
            th.join(5)
    ticks = [r["ticks"]["missed_pct"] for r in agent_reports(folder).values()]
    cpu = (s["total_cpu_pct_of_machine"] or 0.0) + ((s["simulator_cpu_pct_of_core"] or 0.0)
                                                   + s["launcher_cpu_pct_of_core"]) / (os.cpu_count() or 1)
    return {"task": task, "seed": seed, "viewer": viewer, "cpu_pct_of_machine": round(cpu, 2),
            "agents_cpu_pct_of_machine": s["total_cpu_pct_of_machine"],
            "launcher_cpu_pct_of_core": s["launcher_cpu_pct_of_core"],
            "simulator_cpu_pct_of_core": s["simulator_cpu_pct_of_core"],
            "missed_ticks_pct_median": float(np.median(ticks)) if ticks else None,
            "missed_ticks_pct_max": max(ticks) if ticks else None, "violation_steps": s["violation_steps"],
            "min_separation_m": s["min_separation_m"], "coverage_time_s": s["coverage_time_s"],
            "viewer_messages": counts["messages"], "viewer_bytes": counts["bytes"]}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="swarmd bench view", description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--first-seed", type=int, default=3200)
    p.add_argument("--task", default="circle", choices=["circle", "zone"])
    p.add_argument("--time-limit", type=float, default=40.0)
    p.add_argument("--base-port", type=int, default=21000)
    p.add_argument("--out", help="write the rows and the paired differences here (JSON)")
    p.add_argument("--keep", help="keep the launch folders under this folder")
    a = p.parse_args(argv)
    if a.seeds < 1 or not 1 <= a.agents <= 50:
        p.error("--seeds must be >= 1 and --agents in [1, 50]")
    import signal

    from bench.cli import machine

    def on_term(signum, frame):  # a killed benchmark must still land its drones and stop its daemons
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    rows = []
    root = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="swarmd-bench-view-"))
    for k in range(a.seeds):
        seed = a.first_seed + k
        order = (False, True) if k % 2 == 0 else (True, False)  # alternate, so drift over time cancels
        for viewer in order:
            folder = root / f"s{seed}-{'viewer' if viewer else 'none'}"
            folder.mkdir(parents=True, exist_ok=True)
            r = _one(a.task, seed, a, viewer, a.base_port, folder)
            rows.append(r)
            print(f"[bench view] seed {seed} {'viewer' if viewer else 'no viewer'}: CPU {r['cpu_pct_of_machine']:.1f} "
                  f"% of the machine, missed ticks median {r['missed_ticks_pct_median']} % max "
                  f"{r['missed_ticks_pct_max']} %, violations {r['violation_steps']}, viewer got "
                  f"{r['viewer_messages']} messages", flush=True)
    pairs = []
    for seed in sorted({r["seed"] for r in rows}):
        with_v = next(r for r in rows if r["seed"] == seed and r["viewer"])
        without = next(r for r in rows if r["seed"] == seed and not r["viewer"])
        pairs.append({"seed": seed,
                      "cpu_points": round(with_v["cpu_pct_of_machine"] - without["cpu_pct_of_machine"], 2),
                      "missed_median_points": round((with_v["missed_ticks_pct_median"] or 0)
                                                    - (without["missed_ticks_pct_median"] or 0), 3)})
    cpu_d = [q["cpu_points"] for q in pairs]
    miss_d = [q["missed_median_points"] for q in pairs]
    out = {"machine": machine(), "agents": a.agents, "task": a.task, "rows": rows, "pairs": pairs,
           "cpu_points_mean": round(float(np.mean(cpu_d)), 2),
           "missed_median_points_mean": round(float(np.mean(miss_d)), 3)}
    print(f"[bench view] with a viewer, paired over {len(pairs)} seeds: CPU {out['cpu_points_mean']:+.2f} points of "
          f"the machine (per seed {cpu_d}), missed ticks median {out['missed_median_points_mean']:+.3f} points "
          f"(per seed {miss_d})")
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if all(r["violation_steps"] == 0 for r in rows) else 1
