"""``swarmd bench coverage``: planner coverage exactly as docs/design.md §6 defines it.

Point robots in the 20 x 20 m area, N random starts and goals (evaluation seeds,
disjoint from training), 10 Hz point-mass steps toward subgoals held between 2 Hz
planner ticks; a goal counts when some robot is within c = 0.2 m at the instant T_f.
Rows: the GATP bundles found (GATP-f1, GCN-f1, GATP-f2), the Hungarian expert (upper
reference) and nearest-goal greedy (lower reference), the paper's figures beside ours.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from agent.gatp import shipped_bundle
from sim.planning import (
    PlanningParams,
    evaluation_seed,
    expert_subgoals,
    greedy_subgoals,
    random_scenario,
    rollout_coverage,
    validation_seed,
)

T_FINAL_S = [10.0, 20.0, 30.0, 40.0]
TEAM_SIZES = [10, 20, 30, 40, 50]
# Paper (Figs. 2-3), percent; the N=50 @ 40 s values follow from the reported drops.
PAPER = {
    "gatp-f1": {"n10": {10.0: 86.15, 40.0: 94.55}, "drop_10_50_at_40": 23.5},
    "gcn-f1": {"n10": {10.0: 86.65, 40.0: 95.00}, "drop_10_50_at_40": 34.5},
    "gatp-f2": {"n10": {10.0: 81.45, 40.0: 91.25}, "drop_10_50_at_40": 24.5},
}
ARCHS = ["gatp-f1", "gcn-f1", "gatp-f2"]


def gatp_policy(runtime, s_p: float):
    from agent.observation import subgoal_from_output

    def policy(pos, goals):
        return subgoal_from_output(pos, runtime.swarm(pos, goals), s_p)
    return policy


def with_terminal_rule(policy, radius_m: float):
    """``policy`` with the local terminal rule applied to its subgoals (agent/terminal.py)."""
    from agent.terminal import swarm_terminal

    return lambda pos, goals: swarm_terminal(pos, policy(pos, goals), goals, radius_m)


def evaluate(policy, n: int, scenarios: int, params: PlanningParams, progress=None,
             seeds=evaluation_seed) -> np.ndarray:
    """Coverage fractions (scenarios, len(T_FINAL_S)) on the test scenarios (``seeds``: validation_seed to choose)."""
    out = []
    for k in range(scenarios):
        starts, goals = random_scenario(n, np.random.default_rng(seeds(n, k)), params)
        out.append(rollout_coverage(policy, starts, goals, T_FINAL_S, params))
        if progress:
            progress(k + 1)
    return np.array(out)


def _plots(results: dict, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def figure(filename: str, xlabel: str, ylabel: str, title: str, draw) -> str:
        fig, ax = plt.subplots(figsize=(6, 4))
        draw(ax)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / filename, dpi=120)
        plt.close(fig)
        return filename

    def vs_tf(ax) -> None:
        colour = {}
        for name, r in results.items():
            if "10" in r["coverage_pct"]:
                (line,) = ax.plot(T_FINAL_S, r["coverage_pct"]["10"], marker="o", label=name)
                colour[name] = line.get_color()
        for arch, p in PAPER.items():
            # the paper's marker in the colour of our row of that architecture (the row named for it first)
            rows = sorted((n for n, r in results.items() if r.get("architecture") == arch and n in colour),
                          key=lambda n: n != arch)
            ax.scatter(list(p["n10"]), list(p["n10"].values()), marker="x", label=f"{arch} (paper)",
                       color=colour[rows[0]] if rows else "black")

    def vs_n(ax) -> None:
        for name, r in results.items():
            ns = sorted(int(n) for n in r["coverage_pct"])
            ax.plot(ns, [r["coverage_pct"][str(n)][-1] for n in ns], marker="o", label=name)

    return [figure("coverage_vs_tf.png", "T_f (s)", "coverage (%)", "Coverage vs T_f, N = 10", vs_tf),
            figure("coverage_vs_n.png", "N robots", "coverage at T_f = 40 s (%)", "Coverage vs N, T_f = 40 s", vs_n)]


def _table(results: dict, sizes: list[int]) -> str:
    lines = ["| planner | " + " | ".join(f"N=10 @ {t:.0f} s" for t in T_FINAL_S) + " | "
             + " | ".join(f"N={n} @ 40 s" for n in sizes if n != 10)
             + " | drop 10→50 @ 40 s (points) | paper N=10 @ 10 s / 40 s | paper drop |",
             "|" + "---|" * (3 + len(T_FINAL_S) + len([n for n in sizes if n != 10]) + 1)]
    for name, r in results.items():
        cov = r["coverage_pct"]
        row = [f"{v:.2f}" for v in cov.get("10", [float("nan")] * 4)]
        row += [f"{cov[str(n)][-1]:.2f}" if str(n) in cov else "" for n in sizes if n != 10]
        drop = r.get("drop_10_50_at_40")
        paper = PAPER.get(r.get("architecture", ""), {})
        pn = paper.get("n10", {})
        lines.append(f"| {name} | " + " | ".join(row) + f" | {'' if drop is None else f'{drop:.2f}'} | "
                     + (f"{pn[10.0]} / {pn[40.0]}" if pn else "") + f" | {paper.get('drop_10_50_at_40', '')} |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    from bench.cli import write_results

    p = argparse.ArgumentParser(prog="swarmd bench coverage", description=__doc__)
    p.add_argument("--scenarios", type=int, help="scenarios per N (default 200, as docs/design.md §6; --quick: 10)")
    p.add_argument("--sizes", type=int, nargs="+", default=TEAM_SIZES)
    p.add_argument("--bundle", action="append", default=[], metavar="NAME=DIR",
                   help="evaluate this bundle (repeatable); default: the shipped bundles")
    p.add_argument("--quick", action="store_true", help="10 scenarios, N in {10, 50} (CI)")
    p.add_argument("--terminal-radius", type=float, nargs="*", default=[], metavar="M",
                   help="also evaluate each bundle with the local terminal rule at these radii (agent/terminal.py; "
                        "docs/planner.md#the-terminal-rule), side by side with the paper's planner")
    p.add_argument("--seed-set", default="test", choices=["test", "validation"],
                   help="test: the reported scenarios; validation: disjoint ones, for choosing settings")
    p.add_argument("--out", default="bench_results")
    p.add_argument("--record-manifest", action="store_true",
                   help="write each evaluated bundle's results into its manifest's metrics[SEED_SET] (with the seeds, "
                        "date and command); with --seed-set validation also the guard subset that "
                        "tests/agent/test_shipped_bundles.py checks")
    args = p.parse_args(argv)
    if args.quick:
        args.sizes = [10, 50]
    if args.scenarios is None:
        args.scenarios = 10 if args.quick else 200
    params = PlanningParams()
    s_p = params.spatial_horizon_m
    planners: dict[str, tuple] = {}
    bundles = dict(b.split("=", 1) for b in args.bundle) if args.bundle else {
        a: str(shipped_bundle(a)) for a in ARCHS if shipped_bundle(a)}
    missing = [] if args.bundle else [a for a in ARCHS if a not in bundles]  # only for the shipped set
    from agent.gatp import GatpRuntime

    if any(not 0 < r <= 20 for r in args.terminal_radius):
        p.error("--terminal-radius values must be in (0, 20] m")
    for name, d in bundles.items():
        rt = GatpRuntime.load(d)
        planners[name] = (gatp_policy(rt, s_p), rt.info.architecture)
        for r in args.terminal_radius:
            planners[f"{name} + terminal rule {r:g} m"] = (with_terminal_rule(gatp_policy(rt, s_p), r), "")
    seeds = validation_seed if args.seed_set == "validation" else evaluation_seed
    planners["expert (Hungarian)"] = (lambda pos, g: expert_subgoals(pos, g, s_p), "")
    planners["greedy (nearest goal)"] = (lambda pos, g: greedy_subgoals(pos, g, s_p), "")
    results: dict = {}
    per_scenario: dict = {}  # planner -> N -> (scenarios, len(T_FINAL_S)) coverage fractions
    t0 = time.monotonic()
    for name, (policy, arch) in planners.items():
        cov = {}
        for n in args.sizes:
            def progress(k, name=name, n=n):
                print(f"\r[bench coverage] {name:<22} N={n:<3} scenario {k}/{args.scenarios} "
                      f"({time.monotonic() - t0:.0f} s)", end="", flush=True)
            arr = evaluate(policy, n, args.scenarios, params, progress, seeds)
            per_scenario.setdefault(name, {})[n] = arr
            cov[str(n)] = (100.0 * arr.mean(axis=0)).tolist()
        drop = cov["10"][-1] - cov["50"][-1] if "10" in cov and "50" in cov else None
        results[name] = {"architecture": arch, "coverage_pct": cov, "drop_10_50_at_40": drop,
                         "bundle": bundles.get(name)}
    print()
    table = _table(results, args.sizes)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = _plots(results, out)
    note = ""
    if missing:
        note = "\n\nNo bundle for: " + ", ".join(missing) + " (not trained yet: no row rather than a made-up one)."
    write_results(out, "coverage", {"scenarios": args.scenarios, "seed_set": args.seed_set, "sizes": args.sizes,
                                    "t_final_s": T_FINAL_S, "terminal_radius_m": args.terminal_radius,
                                    "results": results, "paper": {k: {"n10": {str(t): v for t, v in p["n10"].items()},
                                                                      "drop": p["drop_10_50_at_40"]}
                                                                  for k, p in PAPER.items()},
                                    "plots": files, "missing_bundles": missing}, table + note)
    print(table + note)
    print(f"[bench coverage] results in {out}/coverage.json, coverage.md, " + ", ".join(files))
    if args.record_manifest:
        for name, d in bundles.items():
            _record(d, name, args, results, per_scenario, seeds, argv)
            print(f"[bench coverage] {d}/manifest.json: metrics[{args.seed_set!r}] written")
    return 0


GUARD_N, GUARD_SCENARIOS = 10, 10  # the shipped bundles' guard: the first validation scenarios at N = 10, T_f = 40 s
GUARD_TOLERANCE_POINTS = 2.0  # two goals of the guard's hundred: float differences between machines, no more


def guard_coverage_pct(per_scenario_n10: np.ndarray) -> float:
    """The guard's figure from per-scenario coverage at N = 10 (its first GUARD_SCENARIOS rows, at T_f = 40 s)."""
    return round(100.0 * float(per_scenario_n10[:GUARD_SCENARIOS, -1].mean()), 2)


def _rounded(cov: dict) -> dict:
    return {n: [round(v, 2) for v in vals] for n, vals in cov.items()}


def _record(bundle_dir: str, name: str, args, results: dict, per_scenario: dict, seeds, argv: list[str]) -> None:
    from agent.gatp import record_metrics

    rules = {k.split(" + terminal rule ")[1].removesuffix(" m"): _rounded(v["coverage_pct"])
             for k, v in results.items() if k.startswith(f"{name} + terminal rule ")}
    rec = {"scenarios": args.scenarios, "seeds": f"sim.planning.{seeds.__name__}(N, 0..{args.scenarios - 1})",
           "first_seed": {str(n): seeds(n, 0) for n in args.sizes}, "t_final_s": T_FINAL_S,
           "date": time.strftime("%Y-%m-%d"), "command": "swarmd bench coverage " + " ".join(argv),
           "coverage_pct": _rounded(results[name]["coverage_pct"]), "terminal_rule_coverage_pct": rules,
           "expert_coverage_pct": _rounded(results["expert (Hungarian)"]["coverage_pct"])}
    record_metrics(bundle_dir, args.seed_set, rec)
    if args.seed_set == "validation" and GUARD_N in per_scenario[name] and args.scenarios >= GUARD_SCENARIOS:
        guard = {"n": GUARD_N, "scenarios": GUARD_SCENARIOS, "t_final_s": T_FINAL_S[-1],
                 "seeds": f"sim.planning.validation_seed({GUARD_N}, 0..{GUARD_SCENARIOS - 1})",
                 "tolerance_points": GUARD_TOLERANCE_POINTS,
                 "coverage_pct": guard_coverage_pct(per_scenario[name][GUARD_N]),
                 "terminal_rule_coverage_pct": {
                     r: guard_coverage_pct(per_scenario[f"{name} + terminal rule {r} m"][GUARD_N]) for r in rules}}
        record_metrics(bundle_dir, "guard", guard)


__all__ = ["main", "evaluate"]
