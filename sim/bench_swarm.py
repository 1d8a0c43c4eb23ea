"""``swarmd bench swarm``: the laptop swarm's acceptance numbers, seeded runs of ``swarmd launch``.

For each task (circle formation, zone coverage) ``--runs`` seeded launches of ``--agents``
daemons against the simulator in real time, realism on: ground-truth separation at every
physics step, coverage time (DESIGN.md §6: from all vehicles at altitude to every goal
covered at once, c = 0.2 m), goals left uncovered, missed NMPC ticks and CPU (the agents in
flight, the simulator and the launcher, as a share of the machine's cores).
"""

from __future__ import annotations

import argparse
import os
import signal
import tempfile
from pathlib import Path

import numpy as np

PAPER_S = {"circle": 11.6, "zone": 15.6}  # implied by the paper's delay-robustness figures (D = 0)


def _run(task: str, seed: int, args, base: int, keep: Path | None) -> dict:
    from sim.launch import LaunchConfig, run_launch

    cfg = LaunchConfig(agents=args.agents, task=task, seed=seed, rate_hz=args.rate_hz, nodes=args.nodes,
                       time_limit_s=args.time_limit, base_port=base, planner=args.planner)
    with tempfile.TemporaryDirectory() as tmp:
        out = keep / f"{task}-{seed}" if keep else Path(tmp)
        s = run_launch(cfg, out, progress=open(os.devnull, "w"))
    cores = os.cpu_count() or 1
    total = (s["total_cpu_pct_of_machine"] or 0.0) + ((s["simulator_cpu_pct_of_core"] or 0.0)
                                                       + s["launcher_cpu_pct_of_core"]) / cores
    return {"task": task, "seed": seed, "coverage_time_s": s["coverage_time_s"], "all_covered": s["all_covered"],
            "uncovered": s["uncovered_at_end"], "min_separation_m": s["min_separation_m"],
            "violation_steps": s["violation_steps"], "missed_ticks_pct_max": s["missed_ticks_pct_max"],
            "cpu_pct_of_machine": round(total, 1), "agents_cpu_pct_of_machine": s["total_cpu_pct_of_machine"],
            "end_reason": s["end_reason"], "planner": s["planner"]}


def main(argv: list[str]) -> int:
    from sim.bench import write_results

    p = argparse.ArgumentParser(prog="swarmd bench swarm", description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--tasks", default="circle,zone")
    p.add_argument("--rate-hz", type=float, default=20.0)
    p.add_argument("--nodes", type=int, default=10)
    p.add_argument("--planner", default="auto", choices=["auto", "gatp", "hungarian"])
    p.add_argument("--time-limit", type=float, default=60.0)
    p.add_argument("--base-port", type=int, default=25000)
    p.add_argument("--keep", help="keep every run folder under this directory")
    p.add_argument("--out", default="bench_results")
    args = p.parse_args(argv)

    def on_term(signum, frame):  # a killed benchmark must still land its drones and stop its daemons
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    keep = Path(args.keep) if args.keep else None
    rows = []
    tasks = [t for t in args.tasks.split(",") if t]
    for task in tasks:
        for seed in range(args.runs):
            r = _run(task, seed, args, args.base_port, keep)
            rows.append(r)
            print(f"[bench swarm] {task} seed {seed}: coverage {r['coverage_time_s']} s, min sep "
                  f"{r['min_separation_m']:.2f} m, violations {r['violation_steps']}, missed max "
                  f"{r['missed_ticks_pct_max']} %, CPU {r['cpu_pct_of_machine']} % ({r['end_reason']})", flush=True)
    lines = [f"{args.agents} agents, {args.rate_hz:g} Hz / {args.nodes} nodes, planner: {rows[0]['planner']}", "",
             "| task | runs | all covered | coverage time mean ± std (s) | paper (s) | min separation (m) | "
             "violation steps | missed ticks max (%) | CPU of the machine median / max (%) |",
             "|---|---|---|---|---|---|---|---|---|"]
    summary = {}
    for task in tasks:
        rs = [r for r in rows if r["task"] == task]
        ct = [r["coverage_time_s"] for r in rs if r["coverage_time_s"] is not None]
        cpu = [r["cpu_pct_of_machine"] for r in rs]
        summary[task] = {"runs": len(rs), "all_covered": sum(r["all_covered"] for r in rs),
                         "coverage_time_mean_s": round(float(np.mean(ct)), 2) if ct else None,
                         "coverage_time_std_s": round(float(np.std(ct)), 2) if ct else None,
                         "min_separation_m": round(min(r["min_separation_m"] for r in rs), 3),
                         "violation_steps": sum(r["violation_steps"] for r in rs),
                         "missed_ticks_pct_max": max(r["missed_ticks_pct_max"] for r in rs),
                         "cpu_pct_median": round(float(np.median(cpu)), 1), "cpu_pct_max": max(cpu)}
        m = summary[task]
        ct_text = f"{m['coverage_time_mean_s']} ± {m['coverage_time_std_s']}" if ct else "-"
        lines.append(f"| {task} | {m['runs']} | {m['all_covered']} | {ct_text} | {PAPER_S.get(task, '')} | "
                     f"{m['min_separation_m']} | {m['violation_steps']} | {m['missed_ticks_pct_max']} | "
                     f"{m['cpu_pct_median']} / {m['cpu_pct_max']} |")
    for r in rows:
        if not r["all_covered"]:
            lines.append(f"\n{r['task']} seed {r['seed']}: not all covered ({r['end_reason']}); uncovered "
                         + ", ".join(f"goal {u['goal']} (nearest robot {u['nearest_m']} m)" for u in r["uncovered"]))
    table = "\n".join(lines)
    out = write_results(args.out, "swarm", {"runs": rows, "summary": summary, "paper_coverage_s": PAPER_S,
                                            "settings": vars(args)}, table)
    print(table)
    print(f"[bench swarm] results in {out}/swarm.json")
    return 0
