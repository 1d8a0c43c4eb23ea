"""``swarmd bench gatp``: one robot's GATP round without communication.

encoder + L layers + decoder through the per-robot onnxruntime sessions (single thread,
no spinning), as a daemon runs them; median and p99 over many rounds. The paper
measured 1.03 ms on board.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv: list[str]) -> int:
    from agent.gatp import GatpRuntime
    from bench.cli import write_results
    from bench.coverage import ARCHS, shipped_bundle

    p = argparse.ArgumentParser(prog="swarmd bench gatp", description=__doc__)
    p.add_argument("--bundle", help="bundle folder (default: the shipped GATP-f1)")
    p.add_argument("--rounds", type=int, default=5000)
    p.add_argument("--out", default="bench_results")
    args = p.parse_args(argv)
    path = args.bundle or shipped_bundle(ARCHS[0])
    if path is None:
        print("swarmd bench gatp: no bundle shipped yet; pass --bundle DIR")
        return 2
    rt = GatpRuntime.load(path)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, rt.info.obs_dim)) * 0.3
    nbrs = rng.normal(size=(64, rt.info.neighbours, rt.info.features))
    mask = np.ones(rt.info.neighbours)
    times = []
    for k in range(args.rounds + 200):
        t0 = time.perf_counter()
        h0 = rt.encode(obs[k % 64])
        h = h0
        for l in range(rt.info.layers):
            h = rt.layer(l, h0, h, nbrs[k % 64], mask)
        rt.decode(h)
        if k >= 200:  # warm-up excluded
            times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    row = {"bundle": str(path), "architecture": rt.info.architecture, "rounds": args.rounds,
           "median_ms": round(float(np.median(ms)), 4), "p99_ms": round(float(np.percentile(ms, 99)), 4),
           "paper_on_board_ms": 1.03}
    table = ("| planner | rounds | median (ms) | p99 (ms) | paper, on board (ms) |\n|---|---|---|---|---|\n"
             f"| {row['architecture']} | {args.rounds} | {row['median_ms']} | {row['p99_ms']} | 1.03 |")
    out = write_results(args.out, "gatp_inference", {"rows": [row]}, table)
    print(table)
    print(f"[bench gatp] results in {out}/gatp_inference.json")
    return 0
