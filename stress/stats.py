"""Statistics for seeded runs (docs/design.md §6): means with 95 % bootstrap CIs, paired by seed."""

from __future__ import annotations

import numpy as np

BOOTSTRAP = 10_000


def bootstrap_ci(values, *, stat=np.mean, level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI of ``stat`` over ``values`` (seeded, so a table is reproducible)."""
    x = np.asarray(values, dtype=float)
    if len(x) == 0:
        return (float("nan"), float("nan"))
    if len(x) == 1:
        return (float(x[0]), float(x[0]))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), size=(BOOTSTRAP, len(x)))
    s = stat(x[idx], axis=1)
    lo, hi = np.quantile(s, [(1 - level) / 2, 1 - (1 - level) / 2])
    return (float(lo), float(hi))


def min_separation_m(runs: list[dict]) -> float | None:
    """The closest any two vehicles came over these runs' result records, or None where no run measured one (a
    run interrupted before its first physics step)."""
    v = [r["min_separation_m"] for r in runs if r["min_separation_m"] is not None]
    return min(v) if v else None


def summarize(values) -> dict:
    x = np.asarray(values, dtype=float)
    lo, hi = bootstrap_ci(x)
    return {"n": int(len(x)), "mean": float(x.mean()) if len(x) else None,
            "median": float(np.median(x)) if len(x) else None, "ci95": [lo, hi]}


def paired_relative_increase(base: dict[int, float], other: dict[int, float]) -> dict:
    """Relative increase of the mean over the base cell, in percent, on the seeds both have; the CI resamples
    seeds as pairs: 100 (mean(other) - mean(base)) / mean(base)."""
    seeds = sorted(set(base) & set(other))
    if not seeds:
        return {"n": 0, "pct": None, "ci95": [None, None]}
    b = np.array([base[s] for s in seeds])
    o = np.array([other[s] for s in seeds])
    pct = float(100.0 * (o.mean() - b.mean()) / b.mean())
    if len(seeds) == 1:
        return {"n": 1, "pct": pct, "ci95": [pct, pct]}
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(seeds), size=(BOOTSTRAP, len(seeds)))
    bm, om = b[idx].mean(axis=1), o[idx].mean(axis=1)
    r = 100.0 * (om - bm) / bm
    lo, hi = np.quantile(r, [0.025, 0.975])
    return {"n": len(seeds), "pct": pct, "ci95": [float(lo), float(hi)]}


def paired_difference(a: dict[int, float], b: dict[int, float]) -> dict:
    """Mean of a - b over the seeds both have, with a 95 % percentile-bootstrap CI that resamples seeds as pairs."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return {"n": 0, "mean": None, "ci95": [None, None]}
    d = np.array([a[s] - b[s] for s in seeds], dtype=float)
    lo, hi = bootstrap_ci(d)
    return {"n": len(seeds), "mean": float(d.mean()), "ci95": [lo, hi]}
