"""``swarmd bench discovery``: how long N daemons' Zenoh sessions take to find each other on a bridge.

Each of N processes runs in its own network namespace (``swarm.netns``, as ``swarmd launch --netns``),
opens a session with the daemon's transport settings (peer mode, lease 1 s), declares its liveliness
token and waits until it sees every other one's: the daemon's join (liveliness and beacons ride the
same sessions). Discovery either by explicit peers (every process connects to one endpoint in the root
namespace, as the daemons connect to their launcher) or by Zenoh multicast scouting (no endpoints).
The time per process is from when it begins opening its session (its Python start-up excluded; the
processes start one after another, so the first ones also wait for the later ones) to the last token
it sees; each start is a fresh set of processes and namespaces. Needs root.

    swarmd bench discovery --daemons 10 --starts 10 --mode scouting
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from bench.cli import write_results

KEY = "swarmd/discovery/alive"
PORT = 7447


def _child(vid: int, n: int, listen: str, connect: list[str], scouting: bool, timeout_s: float) -> int:
    t0 = time.monotonic()
    from transport.backend import SessionConfig, open_backend

    bus = open_backend(SessionConfig(listen=(listen,), connect=tuple(connect), multicast_scouting=scouting,
                                     lease_ms=1000))
    t_open = time.monotonic()
    tok = bus.declare_token(f"{KEY}/{vid}")
    sub = bus.liveliness(f"{KEY}/*", capacity=1024)
    seen: set[int] = set()
    t_all = None
    while time.monotonic() - t0 < timeout_s:
        for key, kind in sub.drain():
            if kind == b"put":
                seen.add(int(key.rsplit("/", 1)[1]))
        if len(seen - {vid}) >= n - 1:
            t_all = time.monotonic()
            break
        time.sleep(0.005)
    print(json.dumps({"id": vid, "open_s": round(t_open - t0, 3), "all_s": None if t_all is None else
                      round(t_all - t0, 3), "seen": len(seen - {vid})}), flush=True)
    time.sleep(1.0)  # stay up a moment so the slower ones still see this token
    tok.undeclare()
    sub.close()
    bus.close()
    return 0 if t_all is not None else 1


def one_start(n: int, mode: str, timeout_s: float) -> list[dict]:
    from swarm import netns
    from swarm.launch import endpoint
    from transport.backend import SessionConfig, open_backend

    layout = netns.create(list(range(1, n + 1)))
    hub = None
    try:
        connect = []
        if mode == "peers":  # the launcher's role: one endpoint everyone connects to
            hub = open_backend(SessionConfig(listen=(endpoint(layout.bridge_addr, PORT),), lease_ms=1000))
            connect = [endpoint(layout.bridge_addr, PORT)]
        procs = []
        for v in range(1, n + 1):
            args = [*layout.exec_prefix(v), sys.executable, "-m", "bench.discovery", "--child", str(v), "--daemons",
                    str(n), "--listen", endpoint(layout.addr(v), PORT), "--timeout", str(timeout_s)]
            args += [a for c in connect for a in ("--connect", c)] + (["--scouting"] if mode == "scouting" else [])
            procs.append(subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True))
        rows = []
        for p in procs:
            out, _ = p.communicate(timeout=timeout_s + 30)
            line = (out.strip().splitlines() or ["{}"])[-1]
            rows.append(json.loads(line) if line.startswith("{") else {"all_s": None})
        return rows
    finally:
        if hub is not None:
            hub.close()
        netns.destroy(layout)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="swarmd bench discovery", description=__doc__.split("\n\n")[0])
    p.add_argument("--daemons", type=int, default=10)
    p.add_argument("--starts", type=int, default=10)
    p.add_argument("--mode", choices=["peers", "scouting", "both"], default="both")
    p.add_argument("--timeout", type=float, default=60.0, help="a process that has not seen all by then fails")
    p.add_argument("--out", default="bench_results")
    p.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--listen", default="", help=argparse.SUPPRESS)
    p.add_argument("--connect", action="append", default=[], help=argparse.SUPPRESS)
    p.add_argument("--scouting", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        return _child(a.child, a.daemons, a.listen, a.connect, a.scouting, a.timeout)
    if not 2 <= a.daemons <= 50 or not 1 <= a.starts <= 100:
        print("swarmd bench discovery: --daemons must be in [2, 50] and --starts in [1, 100]", file=sys.stderr)
        return 2
    from swarm.netns import NetnsError

    modes = ["peers", "scouting"] if a.mode == "both" else [a.mode]
    results, lines = {}, ["| discovery | daemons | starts | failed | per start: max over daemons, median (s) | "
                          "max (s) | every daemon, median (s) |", "|---|---|---|---|---|---|---|"]
    try:
        for mode in modes:
            per_start, every, failed = [], [], 0
            for k in range(a.starts):
                rows = one_start(a.daemons, mode, a.timeout)
                t = [r.get("all_s") for r in rows]
                failed += sum(x is None for x in t)
                ok = [x for x in t if x is not None]
                every += ok
                per_start.append(max(ok) if len(ok) == len(t) else None)
                print(f"[discovery] {mode} start {k + 1}/{a.starts}: all {a.daemons} joined in "
                      f"{per_start[-1] if per_start[-1] is not None else 'NOT ALL'} s", flush=True)
            done = [x for x in per_start if x is not None]
            results[mode] = {"per_start_max_s": per_start, "daemon_s": every, "failed": failed,
                             "median_s": float(np.median(done)) if done else None,
                             "max_s": float(max(done)) if done else None}
            lines.append(f"| {mode} | {a.daemons} | {a.starts} | {failed} | "
                         f"{results[mode]['median_s'] if done else '-'} | {results[mode]['max_s'] if done else '-'} | "
                         f"{float(np.median(every)) if every else '-'} |")
    except NetnsError as e:
        print(f"swarmd bench discovery: {e}", file=sys.stderr)
        return 2
    out = write_results(a.out, "discovery", {"daemons": a.daemons, "starts": a.starts, "modes": results},
                        "\n".join(lines))
    print("\n".join(lines))
    print(f"[discovery] results in {out}/discovery.json, discovery.md")
    return 0 if all(r["failed"] == 0 for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
