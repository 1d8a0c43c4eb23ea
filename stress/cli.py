"""``swarmd stress``: seeded stress scenarios in the lockstep harness, with tables a person can judge.

    swarmd stress smoke                      # a shipped scenario (stress/scenarios/*.toml)
    swarmd stress fig5 --seeds 40 --jobs 2   # the paper's Fig. 5 cells, both cores
    swarmd stress my.toml --set agents=6 --set 'delays_total_s=[0, 0.2]'
    swarmd stress --compare runs/harness runs/live   # the same seeds two ways: paired difference, agreement

Each run's result is written as it finishes (``<out>/runs/<task>-D<delay>-s<seed>.json``); a rerun with the
same ``--out`` skips the runs already there, so a suite runs in pieces and Ctrl-C loses nothing finished.
The summary (``summary.json``, ``summary.md``, ``fig5.png`` when there are several delays) gives per cell
the completion rate, coverage time (mean, median, 95 % bootstrap CI; a run that never covers enters as
the time limit), the increase over the same task's D = 0 cell paired by seed with its CI, ground-truth
minimum separation and violations, fallback ticks and planner rounds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

from agent.configtree import ConfigError


def _run_name(task: str, delay: float, seed: int) -> str:
    return f"{task}-D{delay:g}-s{seed}"


def _worker(args) -> tuple[str, dict]:
    sc, task, delay, seed = args
    from stress.harness import run_one

    return _run_name(task, delay, seed), run_one(sc, task, delay, seed)


def _summary(sc, results: dict[str, dict]) -> dict:
    from stress.stats import min_separation_m, paired_relative_increase, summarize

    cells = []
    base: dict[str, dict[int, float]] = {}
    for task, delay in sc.cells():
        rows = [r for r in results.values() if r["task"] == task and r["delay_total_s"] == delay]
        if not rows:
            continue
        entered = {r["seed"]: r["coverage_time_entered_s"] for r in rows}
        if delay == 0.0:
            base[task] = entered
        cells.append({
            "task": task, "delay_total_s": delay, "runs": len(rows),
            "completion_rate": sum(r["all_covered"] for r in rows) / len(rows),
            "coverage_time_s": summarize(list(entered.values())),
            "min_separation_m": min_separation_m(rows),
            "violation_steps": sum(r["violation_steps"] or 0 for r in rows),
            "fallback_ticks_pct_max": max(r["fallback_ticks_pct"] for r in rows),
            "faults": sum(r["faults"] for r in rows),
            "planner_rounds_median": summarize([r["planner_rounds_median"] or 0 for r in rows])["median"],
            "speed_x_real_time_median": summarize([r["speed_x_real_time"] for r in rows])["median"],
            "overruns": sum(r.get("overruns", 0) for r in rows),
            "late_slots": sum(r.get("late_slots", 0) for r in rows),
            # the fault timeline: the height the faulted vehicles lost, and how many fell to the ground
            "fault_height_loss_max_m": max((v for r in rows for v in r.get("fault_height_loss_m", {}).values()),
                                           default=None),
            "fault_touched_ground": sum(len(r.get("fault_touched_ground", [])) for r in rows),
            "_entered": entered,
        })
    for c in cells:
        b = base.get(c["task"])
        c["increase_over_d0"] = paired_relative_increase(b, c.pop("_entered")) if b and c["delay_total_s"] else None
    live = any(r.get("mode") == "live" for r in results.values())
    return {"scenario": sc.name, "mode": "live" if live else "harness", "compute": "live" if live else sc.compute,
            "agents": sc.agents, "rate_hz": sc.control.rate_hz,
            "time_limit_s": sc.time_limit_s, "timeline": [e.__dict__ for e in sc.timeline], "cells": cells}


def _table(s: dict) -> str:
    from swarm.paper import PAPER_DELAY_PCT

    def f(x, nd=2):
        return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"

    lines = ["| task | D (s) | runs | completed | coverage time mean [95 % CI] (s) | median (s) | "
             "increase over D = 0 [95 % CI], paired | paper | min separation (m) | violations | "
             "fallback ticks max (%) |", "|" + "---|" * 11]
    for c in s["cells"]:
        ct = c["coverage_time_s"]
        inc = c["increase_over_d0"]
        inc_text = "" if not inc or inc["pct"] is None else \
            f"{inc['pct']:+.1f} % [{inc['ci95'][0]:+.1f}, {inc['ci95'][1]:+.1f}]"
        paper = PAPER_DELAY_PCT.get((c["task"], c["delay_total_s"]))
        lines.append(f"| {c['task']} | {c['delay_total_s']:g} | {c['runs']} | {100 * c['completion_rate']:.0f} % | "
                     f"{f(ct['mean'])} [{f(ct['ci95'][0])}, {f(ct['ci95'][1])}] | {f(ct['median'])} | {inc_text} | "
                     f"{'' if paper is None else f'+{paper} %'} | {f(c['min_separation_m'])} | "
                     f"{c['violation_steps']} | {f(c['fallback_ticks_pct_max'])} |")
    if s.get("timeline"):
        lines += ["", "| task | D (s) | faults | faulted vehicles' largest height loss (m) | faulted vehicles that "
                  "touched the ground |", "|---|---|---|---|---|"]
        def who(e: dict) -> str:
            return f"vehicles {', '.join(map(str, e['side']))} cut off" if e["event"] == "partition" else \
                f"vehicle {e['vehicle']}"
        what = "; ".join(f"{e['event']} {who(e)} at +{e['after_active_s']:g} s"
                         + (f" for {e['duration_s']:g} s" if e.get("duration_s") else "") for e in s["timeline"])
        for c in s["cells"]:
            lines.append(f"| {c['task']} | {c['delay_total_s']:g} | {what} | {f(c['fault_height_loss_max_m'])} | "
                         f"{c['fault_touched_ground']} |")
    how = "Live: the real daemons and simulator as processes, over Zenoh, on the wall clock" \
        if s.get("mode") == "live" else f"Lockstep harness, compute = {s['compute']!r}"
    note = (f"\n\n{s['agents']} drones, control {s['rate_hz']:g} Hz, time limit {s['time_limit_s']:g} s; a run that "
            f"never covers enters as the time limit. {how}")
    if s["compute"] == "zero":
        note += " (computation takes no simulated time: a debugging figure, not a reported one)"
    return "\n".join(lines) + note + "."


def _plot(s: dict, path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from swarm.paper import PAPER_COVERAGE_S, PAPER_DELAY_PCT

    tasks = sorted({c["task"] for c in s["cells"]})
    if len({c["delay_total_s"] for c in s["cells"]}) < 2:
        return False
    fig, ax = plt.subplots(figsize=(6, 4))
    for task in tasks:
        cs = sorted((c for c in s["cells"] if c["task"] == task), key=lambda c: c["delay_total_s"])
        d = [c["delay_total_s"] for c in cs]
        m = [c["coverage_time_s"]["mean"] for c in cs]
        err = [[mm - c["coverage_time_s"]["ci95"][0] for mm, c in zip(m, cs)],
               [c["coverage_time_s"]["ci95"][1] - mm for mm, c in zip(m, cs)]]
        (line,) = ax.plot(d, m, marker="o", label=f"{task} (harness)")
        ax.errorbar(d, m, yerr=err, fmt="none", color=line.get_color(), capsize=3)
        if task in PAPER_COVERAGE_S:
            pd = [0.0] + sorted(dd for (t, dd) in PAPER_DELAY_PCT if t == task)
            ax.plot(pd, [PAPER_COVERAGE_S[task] * (1 + PAPER_DELAY_PCT.get((task, x), 0.0) / 100) for x in pd],
                    "x--", color=line.get_color(), label=f"{task} (paper)")
    ax.set_xlabel("total comm delay D (s)")
    ax.set_ylabel("coverage time (s), mean with 95 % CI")
    ax.set_title(f"Coverage time vs delay, {s['agents']} drones ({s['scenario']})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="swarmd stress", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("scenario", nargs="?", help="a shipped scenario's name (see --list) or a TOML file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--seeds", type=int, help="seeds per cell (the scenario's `seeds`)")
    p.add_argument("--jobs", type=int, help="harness worker processes (default: every core); live runs fly one "
                   "at a time")
    p.add_argument("--live", action="store_true", help="fly each run as a real launch (daemons, simulator, Zenoh) "
                   "on the wall clock, faults acting on the processes and the network (stress/live.py)")
    p.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", default="", metavar="HOST:PORT",
                   help="--live: serve each run's live Foxglove view (docs/viewing.md)")
    p.add_argument("--no-netns", action="store_true", help="--live on loopback even as root (by default a root "
                   "live run puts every daemon in its own network namespace)")
    p.add_argument("--out", help="run folder (default ./runs/stress-<scenario>-<timestamp>); reused: resumes")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios and exit")
    p.add_argument("--fit-compute", metavar="LAUNCH_RUN", help="fit a compute profile from a swarmd launch run "
                   "folder (its agents' solved-tick quantiles) into stress/compute/<--name>.json, and exit")
    p.add_argument("--name", default="live-2core", help="the profile's name for --fit-compute")
    p.add_argument("--compare", nargs=2, metavar=("RUNS_A", "RUNS_B"), help="compare two run folders seed by seed "
                   "(e.g. harness against --live on the same seeds): the paired coverage-time difference A - B with "
                   "its 95 %% CI and the completion agreement per cell, and exit (with --out: compare.json, .md)")
    a = p.parse_args(argv)
    if a.compare:
        return _compare(*a.compare, a.out)
    if a.fit_compute:
        from stress.compute import fit_from_launch, save_profile

        try:
            prof = fit_from_launch(Path(a.fit_compute), a.name)
        except ValueError as e:
            print(f"swarmd stress: {e}", file=sys.stderr)
            return 2
        print(f"[stress] compute profile {prof.name}: " + ", ".join(
            f"p{q:g} {v:.2f} ms" for q, v in zip(prof.pct, prof.tick_ms)) + f" -> {save_profile(prof)}")
        return 0
    from stress.scenario import SCENARIO_DIR, load_scenario

    if a.list:
        for q in sorted(SCENARIO_DIR.glob("*.toml")):
            print(q.stem)
        return 0
    if not a.scenario:
        p.error("give a scenario (a shipped name, see --list, or a TOML file)")
    from stress.harness import check_launches

    try:
        sc = load_scenario(a.scenario, [*a.set, *([f"seeds={a.seeds}"] if a.seeds else [])])
        check_launches(sc)
    except ConfigError as e:
        print(f"swarmd stress: {e}", file=sys.stderr)
        return 2
    mode = "live" if a.live else "harness"
    netns = False
    if a.foxglove and not a.live:
        print("swarmd stress: --foxglove needs --live (the harness runs in simulated time; open a run's run.mcap "
              "instead: docs/viewing.md)", file=sys.stderr)
        return 2
    if a.live:
        from stress.live import check_live, netns_available

        netns = netns_available() and not a.no_netns
        try:
            check_live(sc, netns)
        except ConfigError as e:
            print(f"swarmd stress: {e}", file=sys.stderr)
            return 2
        if a.jobs not in (None, 1):
            print("swarmd stress: --live flies one run at a time (a run is a whole swarm on this machine): drop "
                  "--jobs", file=sys.stderr)
            return 2
    else:
        from stress.harness import check_harness

        try:
            check_harness(sc)
        except ConfigError as e:
            print(f"swarmd stress: {e}", file=sys.stderr)
            return 2
    jobs = 1 if a.live else (a.jobs if a.jobs is not None else os.cpu_count() or 1)
    if jobs < 1:
        print("swarmd stress: --jobs must be >= 1", file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else Path("runs") / f"stress-{sc.name}-{mode}-{time.strftime('%Y%m%d-%H%M%S')}"
    runs = out / "runs"
    prev = out / "scenario.json"
    held = json.loads(prev.read_text()).get("mode", "harness") if prev.exists() else mode
    if held != mode:
        print(f"swarmd stress: {out} holds {held} runs; give another --out for {mode} runs", file=sys.stderr)
        return 2
    runs.mkdir(parents=True, exist_ok=True)
    prev.write_text(json.dumps({**_as_dict(sc), "mode": mode, "netns": netns}, indent=1) + "\n")
    results: dict[str, dict] = {}
    todo = []
    for task, delay in sc.cells():
        for seed in sc.seed_list:
            name = _run_name(task, delay, seed)
            f = runs / f"{name}.json"
            if f.exists():
                results[name] = json.loads(f.read_text())
            else:
                todo.append((sc, task, delay, seed))
    total = len(todo) + len(results)
    how = (f"live, {'a network namespace per daemon' if netns else 'loopback'}, one run at a time" if a.live
           else f"{jobs} worker(s)")
    print(f"[stress] {sc.name}: {len(sc.cells())} cells x {len(sc.seed_list)} seeds = {total} runs "
          f"({len(results)} already done), {how}, run folder {out}", flush=True)
    t0 = time.monotonic()
    interrupted = False
    stop = {"n": 0}

    def on_term(signum, frame):  # systemctl stop, kill: the same as Ctrl-C (the summary of what is done)
        stop["n"] += 1
        if not a.live or stop["n"] > 1:  # a live run lands its swarm first; a second signal does not wait
            raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    if a.live:
        signal.signal(signal.SIGINT, on_term)
    results_iter = _live_results(todo, out, netns, lambda: stop["n"] > 0, a.foxglove) if a.live \
        else _results(todo, jobs)
    try:
        for k, (name, r) in enumerate(results_iter, 1):
            if r is None:  # a live run interrupted: its swarm landed, and it is not a result
                raise KeyboardInterrupt
            (runs / f"{name}.json").write_text(json.dumps(r, indent=1) + "\n")
            results[name] = r
            el = time.monotonic() - t0
            eta = el / k * (len(todo) - k)
            flag = "" if r["violation_steps"] == 0 else f"  VIOLATIONS {r['violation_steps']}"
            covered = f"covered in {r['coverage_time_s']:.2f} s" if r["all_covered"] else "not covered"
            sep = "no separation measured" if r["min_separation_m"] is None else \
                f"min sep {r['min_separation_m']:.2f} m"
            speed = "live" if r.get("mode") == "live" else f"{r['speed_x_real_time']:.1f}x real time"
            print(f"[stress] {len(results)}/{total} {name}: {covered}, {sep}, {speed}  "
                  f"(elapsed {el:.0f} s, ETA {eta:.0f} s){flag}", flush=True)
    except KeyboardInterrupt:
        interrupted = True
        print(f"\n[stress] interrupted: {len(results)}/{total} runs on disk; rerun with --out {out} to go on",
              flush=True)
    s = _summary(sc, results)
    (out / "summary.json").write_text(json.dumps(s, indent=1) + "\n")
    table = _table(s)
    (out / "summary.md").write_text(table + "\n")
    plotted = _plot(s, out / "fig5.png") if results else False
    print(table)
    print(f"[stress] results in {out}/summary.json, summary.md" + (", fig5.png" if plotted else ""))
    if interrupted:
        return 130
    # a violation, or a vehicle the simulator still had armed when a live run ended, fails the suite
    return 0 if all(r["violation_steps"] == 0 and not r.get("armed_at_end_unexpected") for r in results.values()) else 1


def _compare(dir_a: str, dir_b: str, out: str | None) -> int:
    from stress.compare import compare, table

    loaded = []
    for d in (dir_a, dir_b):
        files = sorted((Path(d) / "runs").glob("*.json"))
        if not files:
            print(f"swarmd stress: {d} holds no runs ({Path(d) / 'runs'}/*.json): give a run folder of "
                  "swarmd stress", file=sys.stderr)
            return 2
        try:
            loaded.append([json.loads(f.read_text()) for f in files])
        except (OSError, ValueError) as e:
            print(f"swarmd stress: {d}: {e}", file=sys.stderr)
            return 2
    try:
        c = compare(*loaded)
    except (ValueError, KeyError) as e:
        print(f"swarmd stress: {e}", file=sys.stderr)
        return 2
    names = [Path(d).name or d for d in (dir_a, dir_b)]
    if names[0] == names[1]:
        names = ["A", "B"]
    text = table(c, *names)
    print(text)
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "compare.json").write_text(json.dumps({"a": dir_a, "b": dir_b, **c}, indent=1) + "\n")
        (Path(out) / "compare.md").write_text(f"`swarmd stress --compare {dir_a} {dir_b}`\n\n{text}\n")
        print(f"[stress] comparison in {out}/compare.json, compare.md")
    return 0


def _live_results(todo: list, out: Path, netns: bool, stop_flag, foxglove: str = ""):
    """(name, result or None when interrupted) as live runs finish, one at a time."""
    from stress.live import run_one_live

    for sc, task, delay, seed in todo:
        name = _run_name(task, delay, seed)
        view = f", live view ws://{foxglove}" if foxglove else ""
        print(f"[stress] flying {name} live (launch folder {out / 'live' / name}{view})", flush=True)
        yield name, run_one_live(sc, task, delay, seed, out / "live" / name, netns=netns, stop_flag=stop_flag,
                                 foxglove=foxglove)
        if stop_flag():
            return


def _results(todo: list, jobs: int):
    """(name, result) as runs finish: in this process for one job, else a pool of fresh processes."""
    if jobs == 1 or len(todo) <= 1:
        for item in todo:
            yield _worker(item)
        return
    import concurrent.futures as cf
    import multiprocessing

    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                initializer=_die_with_parent) as ex:
        futs = [ex.submit(_worker, item) for item in todo]
        try:
            for f in cf.as_completed(futs):
                yield f.result()
        except BaseException:
            for f in futs:
                f.cancel()
            # a run in progress is lost either way (its JSON is written when it ends): stop the workers now
            # rather than wait for their runs (the executor has no public way to)
            for proc in list(getattr(ex, "_processes", {}).values()):
                proc.terminate()
            raise


def _die_with_parent() -> None:
    """In each worker: killed with the parent however it goes (Linux), so a killed stress run leaves no
    workers computing on (a SIGTERMed parent left its two for ten minutes)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _as_dict(sc) -> dict:
    import dataclasses

    return dataclasses.asdict(sc)
