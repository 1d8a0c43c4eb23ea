"""``swarmd bench swarm``: the laptop swarm's acceptance numbers, seeded runs of ``swarmd launch``.

For each task (circle formation, zone coverage) ``--runs`` seeded launches of ``--agents``
daemons against the simulator in real time, realism on: ground-truth separation at every
physics step, coverage time (docs/design.md §6: from all vehicles at altitude to every goal
covered at once, c = 0.2 m), goals left uncovered, missed NMPC ticks and CPU (the agents in
flight, the simulator and the launcher, as a share of the machine's cores).

Beside each run, the same planner on the same spawn layout and goals in the planning
benchmark's point-mass world (docs/design.md §6 dynamics: 2 m/s, subgoals at 2 Hz): the planner's
own coverage time, without the flight stack; and the planner with the flight stack's
minimum-jerk reference tracked ideally (re-planned from the reference's state at every
planner tick, no NMPC, no barrier), so a slow run can be traced to the planner, the
reference or the controller. ``--point-mass-only`` computes those columns alone (a minute,
no real time).
"""

from __future__ import annotations

import argparse
import os
import signal
import tempfile
from pathlib import Path

import numpy as np

from agent.rounds import DEFAULT_DEADLINE_S, GATP_EXCHANGES, MISS_CAUSES, delay_settings
from flight import DEFAULT_QP_INTERFACE, QP_INTERFACES
from swarm.paper import PAPER_COVERAGE_S as PAPER_S
from swarm.paper import PAPER_DELAY_PCT


def _run(task: str, seed: int, args, base: int, keep: Path | None, total_delay_s: float = 0.0,
         insecure: bool = False) -> dict:
    from swarm.launch import LaunchConfig, run_launch

    d, deadline = delay_settings(total_delay_s)
    cfg = LaunchConfig(agents=args.agents, task=task, seed=seed, rate_hz=args.rate_hz, nodes=args.nodes,
                       time_limit_s=args.time_limit, base_port=base, planner=args.planner, bundle=args.bundle,
                       planner_wake=args.planner_wake, emb_delay_s=d, layer_deadline_s=deadline,
                       qp_interface=args.qp_interface, insecure=insecure)
    with tempfile.TemporaryDirectory() as tmp:
        name = f"{task}-{seed}" + (f"-D{total_delay_s:g}" if total_delay_s else "") + ("-plain" if insecure else "")
        out = keep / name if keep else Path(tmp)
        s = run_launch(cfg, out, progress=open(os.devnull, "w"))
    cores = os.cpu_count() or 1
    total = (s["total_cpu_pct_of_machine"] or 0.0) + ((s["simulator_cpu_pct_of_core"] or 0.0)
                                                       + s["launcher_cpu_pct_of_core"]) / cores
    return {"task": task, "seed": seed, "total_delay_s": total_delay_s, "secured": not insecure,
            "security": s["security"], "coverage_time_s": s["coverage_time_s"],
            "all_covered": s["all_covered"],
            "uncovered": s["uncovered_at_end"], "min_separation_m": s["min_separation_m"],
            "violation_steps": s["violation_steps"], "missed_ticks_pct_max": s["missed_ticks_pct_max"],
            "cpu_pct_of_machine": round(total, 1), "agents_cpu_pct_of_machine": s["total_cpu_pct_of_machine"],
            "end_reason": s["end_reason"], "planner": s["planner"], "planner_bundle_sha256": _bundle_sha(cfg),
            **{k: s.get(k) for k in TABLE_I}, "planner_layer_misses": s.get("planner_layer_misses") or {}}


# the paper's Table I (docs/design.md §6) as the daemons measured it in each run
TABLE_I = ("planner_inference_ms_median", "planner_comm_delay_ms_median", "planner_comm_delay_ms_p99_max",
           "planner_round_ms_median", "planner_round_ms_p99_max", "planner_layers_full_fraction_min",
           "nmpc_solve_ms_median", "nmpc_solve_ms_p99_max", "missed_ticks_pct_max")


def _point_mass(task: str, seed: int, args) -> dict:
    from agent.gatp import GatpRuntime
    from bench.coverage import gatp_policy
    from sim.planning import PlanningParams, expert_subgoals, time_to_cover_all
    from swarm.launch import LaunchConfig, plan_mission, resolve_planner, spawn_points

    cfg = LaunchConfig(agents=args.agents, task=task, seed=seed, planner=args.planner, bundle=args.bundle,
                       time_limit_s=args.time_limit)
    kind, bundle, text = resolve_planner(cfg)
    if kind == "gatp":
        rt = _RUNTIMES.get(bundle) or _RUNTIMES.setdefault(bundle, GatpRuntime.load(bundle))
        policy, s_p = gatp_policy(rt, rt.info.spatial_horizon_m), rt.info.spatial_horizon_m
    else:  # every daemon's assignment from a full view of the swarm
        s_p = PlanningParams().spatial_horizon_m
        policy = lambda pos, goals: expert_subgoals(pos, goals, s_p)  # noqa: E731
    goals = plan_mission(cfg).stages[0].goals_ne_m
    starts = spawn_points(args.agents, seed)
    params = PlanningParams(spatial_horizon_m=s_p)
    return {"task": task, "seed": seed, "planner": text,
            "planner_point_mass_s": time_to_cover_all(policy, starts, goals, params, t_max_s=args.time_limit),
            "planner_min_jerk_s": _min_jerk_cover_time(policy, starts, goals, params, args.time_limit)}


def _min_jerk_cover_time(policy, starts, goals, params, t_max_s: float, dt_s: float = 0.05) -> float | None:
    """Coverage time when every robot follows the flight stack's minimum-jerk reference exactly, re-planned
    from the reference's own state to each new subgoal at the planner's rate (the ideal controller)."""
    from flight.controller import ControllerConfig
    from flight.reference import MinJerk
    from sim.planning import covered_fraction

    cc = ControllerConfig()
    refs = [MinJerk.hold(0.0, np.r_[p, 0.0]) for p in starts]
    per_plan = int(round(1.0 / (params.plan_hz * dt_s)))
    for k in range(int(round(t_max_s / dt_s)) + 1):
        t = k * dt_s
        states = [r.sample(t) for r in refs]
        pos = np.array([st[0][0][:2] for st in states])
        if covered_fraction(pos, goals, params.coverage_m) == 1.0:  # the point-mass world's rule
            return round(t, 3)
        if k % per_plan == 0:
            sub = policy(pos, goals)
            refs = [MinJerk.plan(t, np.r_[pos[i], 0.0], np.r_[st[1][0][:2], 0.0], np.r_[st[2][0][:2], 0.0],
                                 np.r_[sub[i], 0.0], v_max_mps=cc.v_max_mps, a_ref_mps2=cc.a_ref_mps2,
                                 t_min_s=cc.t_min_s) for i, st in enumerate(states)]
    return None


_RUNTIMES: dict = {}


def main(argv: list[str]) -> int:
    from bench.cli import write_results

    p = argparse.ArgumentParser(prog="swarmd bench swarm", description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--tasks", default="circle,zone")
    p.add_argument("--rate-hz", type=float, default=20.0)
    p.add_argument("--nodes", type=int, default=10)
    p.add_argument("--planner", default="auto", choices=["auto", "gatp", "hungarian"])
    p.add_argument("--bundle", default="", help="a GATP model bundle folder (default: the shipped GATP-f1)")
    p.add_argument("--planner-wake", default="arrival", choices=["arrival", "tick"],
                   help="the daemons' planner.wake (docs/transport.md)")
    p.add_argument("--qp-interface", default=DEFAULT_QP_INTERFACE, choices=QP_INTERFACES,
                   help="the daemons' NMPC QP path (docs/flight.md#solver)")
    p.add_argument("--delays", default="", metavar="D,D,...",
                   help="the delay study (docs/design.md §6): total comm delay per round D in seconds, e.g. "
                        "0,0.1,0.2,0.4,0.6; each exchange delayed D/2, layer deadline D/2 + 0.1 s")
    p.add_argument("--no-delay-from", default="", metavar="SWARM_JSON",
                   help="with --delays: take the D = 0 runs from this earlier bench swarm result (same settings)")
    p.add_argument("--name", default="", help="results file name (default swarm, or swarm_delay with --delays)")
    p.add_argument("--time-limit", type=float, default=60.0)
    p.add_argument("--base-port", type=int, default=25000)
    p.add_argument("--keep", help="keep every run folder under this directory")
    p.add_argument("--point-mass-only", action="store_true",
                   help="only the planner's coverage time on each layout in the point-mass world (no flight stack)")
    p.add_argument("--security", default="on", choices=["on", "both"],
                   help="on: every launch secured (TLS, ACL, signed missions and MAVLink, the launcher's default); "
                        "both: each seed flown secured and --insecure back to back (order alternating), paired")
    p.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + runs - 1")
    p.add_argument("--out", default="bench_results")
    args = p.parse_args(argv)

    def on_term(signum, frame):  # a killed benchmark must still land its drones and stop its daemons
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    keep = Path(args.keep) if args.keep else None
    rows = []
    tasks = [t for t in args.tasks.split(",") if t]
    if args.point_mass_only:
        return _point_mass_table(tasks, args)
    if args.security == "both":
        return _security_study(tasks, args, keep)
    if args.delays:
        try:
            delays = [float(x) for x in args.delays.split(",") if x.strip()]
        except ValueError:
            p.error(f"--delays must be comma-separated seconds, got {args.delays!r}")
        if not delays or any(not 0 <= d <= 5 for d in delays):
            p.error("--delays must list values in [0, 5] s")
        return _delay_study(tasks, delays, args, keep)
    for task in tasks:
        for seed in _seeds(args):
            r = _run(task, seed, args, args.base_port, keep)
            pm = _point_mass(task, seed, args)
            r["planner_point_mass_s"], r["planner_min_jerk_s"] = pm["planner_point_mass_s"], pm["planner_min_jerk_s"]
            rows.append(r)
            print(f"[bench swarm] {task} seed {seed}: coverage {r['coverage_time_s']} s, min sep "
                  f"{r['min_separation_m']:.2f} m, violations {r['violation_steps']}, missed max "
                  f"{r['missed_ticks_pct_max']} %, CPU {r['cpu_pct_of_machine']} % ({r['end_reason']}); the planner "
                  f"alone, point mass: {_secs(r['planner_point_mass_s'])}, "
                  f"ideal min-jerk: {_secs(r['planner_min_jerk_s'])}",
                  flush=True)
    lines = [f"{args.agents} agents, {args.rate_hz:g} Hz / {args.nodes} nodes, planner: {rows[0]['planner']}", "",
             "| task | runs | all covered | coverage time mean ± std (s) | paper (s) | min separation (m) | "
             "violation steps | missed ticks max (%) | CPU of the machine median / max (%) | "
             "planner alone, point mass: covered, mean (s) | planner + min-jerk, ideal tracking: covered, mean (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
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
                         "cpu_pct_median": round(float(np.median(cpu)), 1), "cpu_pct_max": max(cpu),
                         **_pm_summary(rs)}
        m = summary[task]
        ct_text = f"{m['coverage_time_mean_s']} ± {m['coverage_time_std_s']}" if ct else "-"
        lines.append(f"| {task} | {m['runs']} | {m['all_covered']} | {ct_text} | {PAPER_S.get(task, '')} | "
                     f"{m['min_separation_m']} | {m['violation_steps']} | {m['missed_ticks_pct_max']} | "
                     f"{m['cpu_pct_median']} / {m['cpu_pct_max']} | {m['point_mass_covered']} of {m['runs']}, "
                     f"{m['point_mass_mean_s']} | {m['min_jerk_covered']} of {m['runs']}, {m['min_jerk_mean_s']} |")
    lines += ["", "The paper's Table I inside the daemons (median over runs of each run's figure; p99s are the "
              "worst agent's; " + ("a layer is computed when its last neighbour's embedding arrives)"
                                  if args.planner_wake == "arrival" else
                                  "the planner's layers wait for the control tick that polls them)"), "",
              "| task | GATP inference per round (ms) | comm delay per layer median / p99 (ms) | round time median "
              "/ p99 (ms) | layers with every neighbour (worst agent) | NMPC step median / p99 (ms) |",
              "|---|---|---|---|---|---|"]
    for task in tasks:
        rs = [r for r in rows if r["task"] == task]
        m = {k: _median_of(rs, k) for k in TABLE_I}
        full = m["planner_layers_full_fraction_min"]
        lines.append(f"| {task} | {m['planner_inference_ms_median']} | {m['planner_comm_delay_ms_median']} / "
                     f"{m['planner_comm_delay_ms_p99_max']} | {m['planner_round_ms_median']} / "
                     f"{m['planner_round_ms_p99_max']} | {'-' if full is None else f'{100 * full:.1f} %'} | "
                     f"{m['nmpc_solve_ms_median']} / {m['nmpc_solve_ms_p99_max']} |")
    lines.append("| paper, on board | 1.03 | 26.04 | 51-134 | | |")
    lines += ["", "Layers aggregated without a neighbour, one per (round, layer, neighbour) missed, summed over every "
              "daemon of every run, by cause (agent/rounds.py MISS_CAUSES):", "",
              "| task | " + " | ".join(c.replace("_", " ") for c in MISS_CAUSES) + " |",
              "|---|" + "---|" * len(MISS_CAUSES)]
    for task in tasks:
        rs = [r for r in rows if r["task"] == task]
        lines.append(f"| {task} | " + " | ".join(str(sum(r.get("planner_layer_misses", {}).get(c, 0) for r in rs))
                                              for c in MISS_CAUSES) + " |")
    for r in rows:
        if not r["all_covered"]:
            lines.append(f"\n{r['task']} seed {r['seed']}: not all covered ({r['end_reason']}); uncovered "
                         + ", ".join(f"goal {u['goal']} (nearest robot {u['nearest_m']} m)" for u in r["uncovered"]))
    table = "\n".join(lines)
    out = write_results(args.out, args.name or "swarm", {"runs": rows, "summary": summary, "paper_coverage_s": PAPER_S,
                                            "settings": vars(args)}, table)
    print(table)
    print(f"[bench swarm] results in {out}/{args.name or 'swarm'}.json")
    return 0




def _seeds(args) -> range:
    return range(args.first_seed, args.first_seed + args.runs)


def _security_study(tasks: list[str], args, keep: Path | None) -> int:
    """The secured launch against the plain one (--insecure) on the same seeds, each pair back to back with the
    order alternating by seed, so that a drift of the host falls on both: the security issue's acceptance (the
    secured swarm meets the plain one's criteria) and what security costs."""
    from bench.cli import write_results
    from stress.stats import paired_relative_increase, summarize

    rows = []
    for task in tasks:
        for seed in _seeds(args):
            for insecure in ((False, True) if seed % 2 == 0 else (True, False)):
                r = _run(task, seed, args, args.base_port, keep, insecure=insecure)
                rows.append(r)
                print(f"[bench swarm] {task} seed {seed} {'plain' if insecure else 'secured'}: coverage "
                      f"{r['coverage_time_s']} s, min sep {r['min_separation_m']:.2f} m, violations "
                      f"{r['violation_steps']}, missed max {r['missed_ticks_pct_max']} %, CPU "
                      f"{r['cpu_pct_of_machine']} % ({r['end_reason']})", flush=True)
    lines = [f"{args.agents} agents, {args.rate_hz:g} Hz / {args.nodes} nodes, planner: {rows[0]['planner']}, "
             f"seeds {args.first_seed}-{args.first_seed + args.runs - 1}, each flown secured and plain back to back; "
             f"incomplete runs enter coverage time as the {args.time_limit:g} s limit", "",
             "| task | launch | all covered | coverage time mean [95 % CI] (s) | min separation (m) | violation steps "
             "| missed ticks max (%) | CPU of the machine mean [95 % CI] (%) |", "|---|---|---|---|---|---|---|---|"]
    summary = {}
    fmt = lambda v: "-" if v["mean"] is None else f"{v['mean']:.2f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]"  # noqa: E731
    for task in tasks:
        for secured in (True, False):
            rs = [r for r in rows if r["task"] == task and r["secured"] == secured]
            ct = [r["coverage_time_s"] if r["coverage_time_s"] is not None else args.time_limit for r in rs]
            cpu = [r["cpu_pct_of_machine"] for r in rs]
            m = {"runs": len(rs), "all_covered": sum(r["all_covered"] for r in rs),
                 "coverage_time_s": summarize(ct), "cpu_pct_of_machine": summarize(cpu),
                 "min_separation_m": round(min(r["min_separation_m"] for r in rs), 3),
                 "violation_steps": sum(r["violation_steps"] for r in rs),
                 "missed_ticks_pct_max": max(r["missed_ticks_pct_max"] for r in rs)}
            summary[f"{task}/{'secured' if secured else 'plain'}"] = m
            lines.append(f"| {task} | {'secured' if secured else 'plain (--insecure)'} | {m['all_covered']} of "
                         f"{m['runs']} | {fmt(m['coverage_time_s'])} | {m['min_separation_m']} | "
                         f"{m['violation_steps']} | {m['missed_ticks_pct_max']} | {fmt(m['cpu_pct_of_machine'])} |")
    pair = {}
    for task in tasks:
        ct = lambda r: r["coverage_time_s"] if r["coverage_time_s"] is not None else args.time_limit  # noqa: E731
        side = lambda secured, f, task=task: {r["seed"]: f(r) for r in rows  # noqa: E731
                                              if r["task"] == task and r["secured"] == secured}
        pair[task] = {"coverage_time_pct": paired_relative_increase(side(False, ct), side(True, ct)),
                      "cpu_pct": paired_relative_increase(side(False, lambda r: r["cpu_pct_of_machine"]),
                                                          side(True, lambda r: r["cpu_pct_of_machine"]))}
        lines.append(f"\n{task}, secured against plain, paired by seed: coverage time "
                     f"{_pct_ci(pair[task]['coverage_time_pct'])}, CPU {_pct_ci(pair[task]['cpu_pct'])}"
                     + (f" (only {args.runs} pairs: a bootstrap CI on so few understates the spread)"
                        if args.runs < 10 else ""))
    table = "\n".join(lines)
    name = args.name or "swarm_security"
    out = write_results(args.out, name, {"runs": rows, "summary": summary, "paired": pair, "settings": vars(args)},
                        table)
    print(table)
    print(f"[bench swarm] results in {out}/{name}.json")
    return 0


def _pct_ci(v: dict) -> str:
    return "-" if v["pct"] is None else f"{v['pct']:+.1f} % [{v['ci95'][0]:+.1f}, {v['ci95'][1]:+.1f}]"


def _delay_study(tasks: list[str], delays: list[float], args, keep: Path | None) -> int:
    """Coverage time against the total comm delay D (paper Fig. 5): every (task, D) on the same seeds."""
    from bench.cli import write_results

    rows = _no_delay_rows(args.no_delay_from, tasks, args) if args.no_delay_from else []
    reused = {(r["task"], r["seed"]) for r in rows}
    n = len(tasks) * len(delays) * args.runs
    for task in tasks:
        for delay in delays:
            for seed in range(args.runs):
                if delay == 0 and (task, seed) in reused:
                    continue
                r = _run(task, seed, args, args.base_port, keep, total_delay_s=delay)
                rows.append(r)
                print(f"[bench swarm] {len(rows)}/{n} {task} D = {delay:g} s seed {seed}: coverage "
                      f"{r['coverage_time_s']} s, min sep {r['min_separation_m']:.2f} m, violations "
                      f"{r['violation_steps']}, missed max {r['missed_ticks_pct_max']} %, round "
                      f"{r['planner_round_ms_median']} ms, CPU {r['cpu_pct_of_machine']} % ({r['end_reason']})",
                      flush=True)
    summary = {}
    lines = [f"{args.agents} agents, {args.rate_hz:g} Hz / {args.nodes} nodes, planner: {rows[0]['planner']}, "
             f"{args.runs} seeded runs per cell (the same seeds in every cell); D = total comm delay per round, "
             f"each of the {GATP_EXCHANGES} exchanges delayed D/{GATP_EXCHANGES}, layer deadline D/"
             f"{GATP_EXCHANGES} + {DEFAULT_DEADLINE_S:g} s"
             + (f"; the D = 0 runs are those of {args.no_delay_from}" if args.no_delay_from else ""), "",
             "| task | D (s) | all covered | coverage time mean ± std (s) | vs D = 0, ours | vs D = 0, paper | "
             "min separation (m) | violation steps | missed ticks max (%) | round time median (ms) | "
             "layers with every neighbour (worst agent of any run) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for task in tasks:
        base = None
        for delay in delays:
            rs = [r for r in rows if r["task"] == task and r["total_delay_s"] == delay]
            ct = [r["coverage_time_s"] for r in rs if r["coverage_time_s"] is not None]
            mean = round(float(np.mean(ct)), 2) if ct else None
            if delay == 0:
                base = mean
            rel = round(100.0 * (mean / base - 1.0), 1) if mean is not None and base else None
            m = {"runs": len(rs), "all_covered": sum(r["all_covered"] for r in rs), "coverage_time_mean_s": mean,
                 "coverage_time_std_s": round(float(np.std(ct)), 2) if ct else None, "vs_no_delay_pct": rel,
                 "paper_vs_no_delay_pct": PAPER_DELAY_PCT.get((task, delay)),
                 "min_separation_m": round(min(r["min_separation_m"] for r in rs), 3),
                 "violation_steps": sum(r["violation_steps"] for r in rs),
                 "missed_ticks_pct_max": max(r["missed_ticks_pct_max"] for r in rs),
                 "round_ms_median": _median_of(rs, "planner_round_ms_median"),
                 "layers_full_min": min((r["planner_layers_full_fraction_min"] for r in rs
                                         if r["planner_layers_full_fraction_min"] is not None), default=None)}
            summary[f"{task}@{delay:g}"] = m
            pct = lambda x: "-" if x is None else f"{x:+.1f} %"  # noqa: E731
            full = m["layers_full_min"]
            ct_text = "-" if mean is None else f"{mean} ± {m['coverage_time_std_s']}"
            lines.append(f"| {task} | {delay:g} | {m['all_covered']} of {m['runs']} | {ct_text} | "
                         f"{pct(rel)} | {pct(m['paper_vs_no_delay_pct'])} | {m['min_separation_m']} | "
                         f"{m['violation_steps']} | {m['missed_ticks_pct_max']} | {m['round_ms_median']} | "
                         f"{'-' if full is None else f'{100 * full:.1f} %'} |")
    for r in rows:
        if not r["all_covered"]:
            lines.append(f"\n{r['task']} D = {r['total_delay_s']:g} s seed {r['seed']}: not all covered "
                         f"({r['end_reason']}); uncovered " + ", ".join(
                             f"goal {u['goal']} (nearest robot {u['nearest_m']} m)" for u in r["uncovered"]))
    table = "\n".join(lines)
    name = args.name or "swarm_delay"
    out = write_results(args.out, name, {"runs": rows, "summary": summary, "paper_coverage_s": PAPER_S,
                                         "paper_vs_no_delay_pct": {f"{t}@{d:g}": v for (t, d), v in
                                                                   PAPER_DELAY_PCT.items()},
                                         "settings": vars(args)}, table)
    _delay_plot(out / f"{name}.png", tasks, delays, summary)
    print(table)
    print(f"[bench swarm] results in {out}/{name}.json, plot {name}.png")
    return 0


# what must match for an earlier `bench swarm` result to stand in for the D = 0 cell
_SAME_SETTINGS = ("agents", "rate_hz", "nodes", "planner", "bundle", "planner_wake", "time_limit", "qp_interface")
_OLD_DEFAULTS = {"bundle": "", "qp_interface": "casadi"}  # results from before a setting existed flew these


def _bundle_sha(cfg) -> str | None:
    """The GATP bundle's manifest checksum (it holds the graphs' checksums): which model flew."""
    import hashlib

    from swarm.launch import resolve_planner

    kind, bundle, _ = resolve_planner(cfg)
    if kind != "gatp":
        return None
    return hashlib.sha256((Path(bundle) / "manifest.json").read_bytes()).hexdigest()[:16]


def _no_delay_rows(path: str, tasks: list[str], args) -> list[dict]:
    """The D = 0 runs of an earlier plain `bench swarm` with the same settings (no need to fly them twice)."""
    import json

    try:
        res = json.loads(Path(path).read_text())
        settings, runs = res["settings"], res["runs"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"swarmd bench swarm: --no-delay-from {path}: not a bench swarm result ({e})") from None
    diff = [k for k in _SAME_SETTINGS if settings.get(k, _OLD_DEFAULTS.get(k)) != getattr(args, k)]
    if settings.get("delays"):
        diff.append("delays (it is a delay study)")
    if diff:
        raise SystemExit(f"swarmd bench swarm: --no-delay-from {path} was run with other settings: {', '.join(diff)}")
    rows = [dict(r, total_delay_s=0.0) for r in runs if r["task"] in tasks and r["seed"] < args.runs]
    from swarm.launch import LaunchConfig, resolve_planner

    cfg = LaunchConfig(planner=args.planner, bundle=args.bundle)
    text, sha = resolve_planner(cfg)[2], _bundle_sha(cfg)
    for r in rows:
        if r["planner"] != text or r.get("planner_bundle_sha256", sha) != sha:
            raise SystemExit(f"swarmd bench swarm: --no-delay-from {path} flew another model ({r['planner']})")
    if any("planner_bundle_sha256" not in r for r in rows):
        print(f"[bench swarm] note: {path} predates bundle checksums; its model is matched by path only", flush=True)
    missing = [(t, s) for t in tasks for s in range(args.runs) if not any(r["task"] == t and r["seed"] == s
                                                                            for r in rows)]
    if missing:
        raise SystemExit(f"swarmd bench swarm: --no-delay-from {path} lacks runs {missing}")
    return rows


def _delay_plot(path: Path, tasks: list[str], delays: list[float], summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for task, colour in zip(tasks, ("tab:blue", "tab:orange", "tab:green")):
        cells = [(d, summary[f"{task}@{d:g}"]) for d in delays if summary[f"{task}@{d:g}"]["coverage_time_mean_s"]]
        if not cells:
            continue
        ax.errorbar([d for d, _ in cells], [m["coverage_time_mean_s"] for _, m in cells],
                    yerr=[m["coverage_time_std_s"] for _, m in cells], color=colour, marker="o", capsize=3,
                    label=f"{task}, ours")
        if task in PAPER_S:  # the paper's relative figures on its own D = 0 time
            pd = [0.0] + [d for (t, d) in PAPER_DELAY_PCT if t == task]
            ax.plot(pd, [PAPER_S[task] * (1 + PAPER_DELAY_PCT.get((task, d), 0.0) / 100) for d in pd],
                    color=colour, ls="--", marker="x", label=f"{task}, paper")
    ax.set_xlabel("total comm delay per round D (s)")
    ax.set_ylabel("coverage time (s)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _median_of(rows: list[dict], key: str) -> float | None:
    xs = [r[key] for r in rows if r.get(key) is not None]
    return round(float(np.median(xs)), 3) if xs else None


def _secs(t: float | None) -> str:
    return "not all covered within the limit" if t is None else f"{t} s"


def _pm_summary(rows: list[dict]) -> dict:
    out = {}
    for name in ("point_mass", "min_jerk"):
        ts = [r[f"planner_{name}_s"] for r in rows if r[f"planner_{name}_s"] is not None]
        out |= {f"{name}_covered": len(ts), f"{name}_mean_s": round(float(np.mean(ts)), 2) if ts else None,
                f"{name}_median_s": round(float(np.median(ts)), 2) if ts else None}
    return out


def _point_mass_table(tasks: list[str], args) -> int:
    rows = [_point_mass(task, seed, args) for task in tasks for seed in range(args.runs)]
    lines = [f"The planner alone on `swarmd launch`'s layouts, point-mass world (docs/design.md §6), {args.agents} "
             f"robots, planner: {rows[0]['planner']}", "",
             "| task | world | runs | all covered within the limit | coverage time mean / median (s) | per seed (s) |",
             "|---|---|---|---|---|---|"]
    for task in tasks:
        rs = [r for r in rows if r["task"] == task]
        m = _pm_summary(rs)
        for name, label in (("point_mass", "point mass"), ("min_jerk", "min-jerk reference, ideal tracking")):
            per = ", ".join("-" if r[f"planner_{name}_s"] is None else f"{r[f'planner_{name}_s']:g}" for r in rs)
            lines.append(f"| {task} | {label} | {len(rs)} | {m[f'{name}_covered']} | {m[f'{name}_mean_s']} / "
                         f"{m[f'{name}_median_s']} | {per} |")
    table = "\n".join(lines)
    print(table)
    from bench.cli import write_results

    out = write_results(args.out, "swarm_point_mass", {"runs": rows, "settings": vars(args)}, table)
    print(f"[bench swarm] results in {out}/swarm_point_mass.json")
    return 0
