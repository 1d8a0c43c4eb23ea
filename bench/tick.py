"""``swarmd bench tick``: where a control tick's CPU goes, stage by stage, for each vehicle of a real launch.

    swarmd bench tick [--agents 10] [--rate-hz 100 20] [--nodes 15] [--task circle] [--seed 3213]
                      [--time-limit 40] [--out docs/bench] [--keep DIR]

One ``swarmd launch`` (simulator, daemons, Zenoh with TLS, signed missions: everything the one-laptop swarm
runs), paced at ``--rate-hz``, with every daemon timing its ticks on the CPU clock (``control.profile_ticks``,
flight/profile.py). A tick's row runs from its start to the next tick's start, so "all in" is everything the
daemon's process spent per tick: MAVLink in (the datagrams parsed between ticks), the link's poll, the state and
observer, the neighbours' barrier slots, the NMPC, the setpoint, the send, the daemon's per-tick hook (beacons,
commands, status), the time between ticks (the planner's rounds and asyncio), the rest of the main thread
(``loop``), and the process's other threads (Zenoh's). Only flying ticks count. The table gives, per stage, the
median over the vehicles of each vehicle's median and p99, and the worst vehicle's p99. Where the loop fell behind
and skipped slots, a row covers them all; "all in per slot" divides each row by the slots it covers. Each rate in
``--rate-hz`` is its own launch, one after the other, in one run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench.cli import machine, write_results
from flight.profile import STAGES

TARGET_MEDIAN_US, TARGET_P99_US = 800.0, 2000.0  # per vehicle per tick, all in, at 100 Hz (docs/bench/tick.md)


def summarize(reports: dict[int, dict]) -> dict:
    """The per-vehicle profiles of a launch's agent reports, and their medians over the vehicles."""
    per = {vid: r["tick_profile"] for vid, r in reports.items() if r.get("tick_profile", {}).get("ticks")}
    if not per:
        raise ValueError("no daemon reported a tick profile (did the launch fly?)")

    def over(key: str, q: str) -> dict:
        vals = [(p[key] if key.startswith("all_in") else p["stages"][key])[q] for p in per.values()]
        return {"median": round(statistics.median(vals), 1), "max": round(max(vals), 1)}

    rows = {s: {"median_us": over(s, "median_us"), "p99_us": over(s, "p99_us"), "mean_us": over(s, "mean_us")}
            for s in (*STAGES, "all_in", "all_in_per_slot")}
    skipped = sum(p["ticks_with_skipped_slots"] for p in per.values())
    return {"vehicles": len(per), "ticks": {vid: p["ticks"] for vid, p in per.items()}, "stages": rows,
            "ticks_with_skipped_slots_pct": round(100.0 * skipped / sum(p["ticks"] for p in per.values()), 1),
            "per_vehicle": per}


def table(res: dict) -> str:
    s = res["summary"]["stages"]
    lines = [f"{res['agents']} daemons at {res['rate_hz']:g} Hz, N = {res['nodes']}, {res['task']} seed {res['seed']}"
             f" ({res['summary']['vehicles']} vehicles profiled; missed ticks max {res['missed_ticks_pct_max']} %, "
             f"{res['summary']['ticks_with_skipped_slots_pct']} % of ticks after skipped slots; the daemons "
             f"{res['agents_cpu_pct_of_machine']} % of the machine; violations {res['violation_steps']})", "",
             "| stage | median (us) | p99 (us) | worst vehicle's p99 (us) | mean (us) |", "|---|---|---|---|---|"]
    for name in (*STAGES, "all_in", "all_in_per_slot"):
        r = s[name]
        label = {"all_in": "**all in**", "all_in_per_slot": "all in per slot"}.get(name, name)
        lines.append(f"| {label} | {r['median_us']['median']} | {r['p99_us']['median']} | {r['p99_us']['max']} | "
                     f"{r['mean_us']['median']} |")
    med, p99 = s["all_in"]["median_us"]["median"], s["all_in"]["p99_us"]["median"]

    def verdict(ok: bool) -> str:
        return "met" if ok else "not met"

    lines += ["", f"Target per vehicle per tick, all in: median <= {TARGET_MEDIAN_US:g} us and p99 <= "
              f"{TARGET_P99_US:g} us. Median {med} us ({verdict(med <= TARGET_MEDIAN_US)}), p99 {p99} us "
              f"({verdict(p99 <= TARGET_P99_US)})."]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="swarmd bench tick", description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=10)
    ap.add_argument("--rate-hz", type=float, nargs="+", default=[100.0])
    ap.add_argument("--nodes", type=int, default=15)
    ap.add_argument("--task", default="circle")
    ap.add_argument("--seed", type=int, default=3213)
    ap.add_argument("--time-limit", type=float, default=40.0)
    ap.add_argument("--base-port", type=int, default=27000)
    ap.add_argument("--out", default="docs/bench")
    ap.add_argument("--keep", help="keep the launch's run folder here")
    a = ap.parse_args(argv)
    from swarm.launch import LaunchConfig, agent_reports, run_launch
    try:
        cfgs = [LaunchConfig(agents=a.agents, task=a.task, seed=a.seed, rate_hz=r, nodes=a.nodes,
                             time_limit_s=a.time_limit, base_port=a.base_port, profile_ticks=True) for r in a.rate_hz]
    except ValueError as e:
        print(f"swarmd bench tick: {e}", file=sys.stderr)
        return 2
    results, md = [], ["# `swarmd bench tick`", ""]
    for cfg in cfgs:
        print(f"[bench tick] {cfg.agents} daemons at {cfg.rate_hz:g} Hz, {cfg.task} seed {cfg.seed}, up to "
              f"{cfg.time_limit_s:g} s", flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(a.keep) / f"{cfg.rate_hz:g}hz" if a.keep else Path(tmp)
            s = run_launch(cfg, out, progress=open(os.devnull, "w"))
            try:
                summary = summarize(agent_reports(out))
            except ValueError as e:
                print(f"swarmd bench tick: {e}; the launch ended {s.get('end_reason')}", file=sys.stderr)
                return 1
        res = {"agents": cfg.agents, "rate_hz": cfg.rate_hz, "nodes": cfg.nodes, "task": cfg.task, "seed": cfg.seed,
               "security": s.get("security"), "end_reason": s.get("end_reason"), "all_covered": s.get("all_covered"),
               "violation_steps": s.get("violation_steps"), "missed_ticks_pct_max": s.get("missed_ticks_pct_max"),
               "agents_cpu_pct_of_machine": s.get("total_cpu_pct_of_machine"), "summary": summary}
        results.append(res)
        md += [table(res), ""]
        print(table(res), flush=True)
    m = machine()
    md += [f"`swarmd bench tick {' '.join(argv)}`, {time.strftime('%Y-%m-%d')}, {m['cpu']}, {m['cores']} cores, "
           f"Python {m['python']}."]
    write_results(a.out, "tick", {"runs": results, "command": "swarmd bench tick " + " ".join(argv)}, "\n".join(md))
    print(f"[bench tick] wrote {Path(a.out) / 'tick.json'} and tick.md")
    return 0
