"""Two run folders of the same scenario compared seed by seed: ``swarmd stress --compare A B``.

The stress-harness issue asks whether the lockstep harness stands for the live swarm: the same seeds flown both
ways, the paired difference in coverage time (A - B) with its 95 % CI, and how often the two agree on whether
the run covered every goal. Nothing here reads a clock or a file: ``compare`` takes the runs' result records
(the ``runs/*.json`` a run folder holds) and returns a record; the CLI reads and writes.
"""

from __future__ import annotations

import math

from stress.stats import min_separation_m, paired_difference


def _cells(results: list[dict]) -> dict[tuple[str, float], dict[int, dict]]:
    out: dict[tuple[str, float], dict[int, dict]] = {}
    for r in results:
        out.setdefault((r["task"], float(r["delay_total_s"])), {})[int(r["seed"])] = r
    return out


def _mean(rows: list[dict], key: str) -> float:
    return sum(r[key] for r in rows) / len(rows)


def compare(a: list[dict], b: list[dict]) -> dict:
    """Per (task, delay) cell, over the seeds both hold. Raises ValueError (one line) when no cell and seed is
    common to both: the comparison would be empty, not zero."""
    ca, cb = _cells(a), _cells(b)
    cells = []
    for key in sorted(set(ca) & set(cb)):
        seeds = sorted(set(ca[key]) & set(cb[key]))
        if not seeds:
            continue
        ra, rb = [ca[key][s] for s in seeds], [cb[key][s] for s in seeds]
        diff = paired_difference({s: r["coverage_time_entered_s"] for s, r in zip(seeds, ra)},
                                 {s: r["coverage_time_entered_s"] for s, r in zip(seeds, rb)})
        agree = sum(x["all_covered"] == y["all_covered"] for x, y in zip(ra, rb))
        cells.append({
            "task": key[0], "delay_total_s": key[1], "seeds": seeds, "n": len(seeds),
            "coverage_time_entered_mean_s": [_mean(ra, "coverage_time_entered_s"),
                                             _mean(rb, "coverage_time_entered_s")],
            "difference_s": diff,  # a - b, paired by seed
            "completion": [sum(r["all_covered"] for r in ra) / len(ra), sum(r["all_covered"] for r in rb) / len(rb)],
            "completion_agreement": agree / len(seeds),
            "min_separation_m": [min_separation_m(ra), min_separation_m(rb)],
            "violation_steps": [sum(r["violation_steps"] or 0 for r in ra), sum(r["violation_steps"] or 0 for r in rb)],
            # ticks without a fresh solved setpoint on time (docs/design.md §6): where a modelling gap shows first
            "fallback_ticks_pct_mean": [_mean(ra, "fallback_ticks_pct"), _mean(rb, "fallback_ticks_pct")],
        })
    if not cells:
        raise ValueError("the two run folders have no (task, delay, seed) in common: nothing to compare")
    return {"cells": cells}


def table(c: dict, name_a: str, name_b: str) -> str:
    def f(x, nd=2):
        return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"

    lines = [f"| task | D (s) | seeds | coverage time mean, {name_a} / {name_b} (s) | {name_a} - {name_b}, paired "
             f"[95 % CI] (s) | CI holds 0 | completed, {name_a} / {name_b} | same completion | min separation, "
             f"{name_a} / {name_b} (m) | violations | fallback ticks mean (%) |", "|" + "---|" * 11]
    for x in c["cells"]:
        d = x["difference_s"]
        holds = d["ci95"][0] <= 0.0 <= d["ci95"][1]
        ma, mb = x["coverage_time_entered_mean_s"]
        pa, pb = x["completion"]
        sa, sb = x["min_separation_m"]
        va, vb = x["violation_steps"]
        fa, fb = x["fallback_ticks_pct_mean"]
        lines.append(f"| {x['task']} | {x['delay_total_s']:g} | {x['n']} | {f(ma)} / {f(mb)} | {d['mean']:+.2f} "
                     f"[{d['ci95'][0]:+.2f}, {d['ci95'][1]:+.2f}] | {'yes' if holds else '**no**'} | "
                     f"{100 * pa:.0f} % / {100 * pb:.0f} % | {100 * x['completion_agreement']:.0f} % | "
                     f"{f(sa)} / {f(sb)} | {va} / {vb} | {f(fa, 1)} / {f(fb, 1)} |")
    return "\n".join(lines) + ("\n\nA run that never covers enters as the time limit. The CI resamples seeds as "
                               "pairs (percentile bootstrap).")
