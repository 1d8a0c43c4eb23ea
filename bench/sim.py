"""``swarmd bench sim``: CPU share of the simulator process at real-time pace.

For each N the simulator runs as its own process (``swarmd sim run``) with full
telemetry and the realism profile on, while this process plays N companions: each
drains its vehicle's telemetry, streams SET_ATTITUDE_TARGET at 100 Hz (as the daemon
will), switches to OFFBOARD and arms, so every vehicle is flying. The simulator's CPU
time is read from /proc over a measurement window after takeoff.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import subprocess
import sys
import time

from flight.mavlink_io import COMPANION_COMPID, PX4_MAIN_OFFBOARD, DatagramParser, Encoder, mavlink

M = mavlink
CLK_TCK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


class _Companion(asyncio.DatagramProtocol):
    """Parses its vehicle's telemetry (as the daemon will) and keeps altitude with a PD loop."""

    def __init__(self) -> None:
        self.rx_bytes = 0
        self.rx_datagrams = 0
        self.parser = DatagramParser()
        self.z_m = 0.0
        self.vz_mps = 0.0

    def datagram_received(self, data, addr) -> None:
        self.rx_bytes += len(data)
        self.rx_datagrams += 1
        for m in self.parser.parse(data).messages:
            if m.get_msgId() == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                self.z_m, self.vz_mps = m.z, m.vz

    def thrust(self, hover: float, alt_m: float) -> float:
        return min(max(hover * (1.0 + 0.3 * (self.z_m + alt_m) + 0.4 * self.vz_mps), 0.2), 0.8)

    def error_received(self, exc) -> None:
        pass


async def _drive(n: int, bind_base: int, send_base: int, window_s: float, sim_pid: int, hover: float,
                 setpoint_hz: float) -> dict:
    loop = asyncio.get_running_loop()
    comps, transports, encs = [], [], []
    for i in range(n):
        comp = _Companion()
        tr, _ = await loop.create_datagram_endpoint(lambda c=comp: c, local_addr=("127.0.0.1", send_base + i))
        comps.append(comp)
        transports.append(tr)
        encs.append(Encoder(i + 1, COMPANION_COMPID))
    mask = 7

    def send_all(thrust: float | None) -> None:
        for i in range(n):
            thr = comps[i].thrust(hover, 2.0) if thrust is None else thrust
            msg = M.MAVLink_set_attitude_target_message(0, i + 1, 1, mask, [1.0, 0, 0, 0], 0, 0, 0, thr)
            transports[i].sendto(encs[i].pack(msg), ("127.0.0.1", bind_base + i))

    def command(i: int, cmd: int, *p: float) -> None:
        pp = list(p) + [0.0] * (7 - len(p))
        transports[i].sendto(encs[i].pack(M.MAVLink_command_long_message(i + 1, 1, cmd, 0, *pp)),
                             ("127.0.0.1", bind_base + i))

    period = 1.0 / setpoint_hz
    t0 = time.monotonic()
    k = 0
    phase = "stream"
    cpu0 = wall0 = None
    sent = 0
    while True:
        now = time.monotonic() - t0
        if phase == "stream" and now > 1.3:
            phase = "climb"
        if phase == "climb" and k % 25 == 0:  # idempotent, repeated in case a datagram is lost
            for i in range(n):
                command(i, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0)
                command(i, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        elif phase == "climb" and now > 4.0:
            phase = "measure"
            cpu0, wall0 = _cpu_s(sim_pid), time.monotonic()
            rx0 = sum(c.rx_datagrams for c in comps)
        elif phase == "measure" and time.monotonic() - wall0 >= window_s:
            cpu1, wall1 = _cpu_s(sim_pid), time.monotonic()
            rx = sum(c.rx_datagrams for c in comps) - rx0
            break
        thrust = 0.0 if phase == "stream" else None
        send_all(thrust)
        sent += n
        k += 1
        await asyncio.sleep(max(0.0, t0 + k * period - time.monotonic()))
    for tr in transports:
        tr.close()
    return {"cpu_s": cpu1 - cpu0, "wall_s": wall1 - wall0, "rx_datagrams_per_s": rx / (wall1 - wall0),
            "setpoints_sent": sent}


def run_one(n: int, window_s: float, bases: tuple[int, int, int], setpoint_hz: float) -> dict:
    bind_base, send_base, feed_base = bases
    out_dir = f"/tmp/swarmd-bench-sim-{os.getpid()}-{n}"
    cmd = [sys.executable, "-m", "agent.cli", "sim", "run", "--vehicles", str(n), "--quiet", "--realism",
           "--bind-base", str(bind_base), "--send-base", str(send_base), "--feed-base", str(feed_base),
           "--out", out_dir, "--duration", str(window_s + 8.0)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(1.5)  # imports and socket setup, outside the measurement
        if proc.poll() is not None:
            raise RuntimeError(f"simulator exited early: {proc.stderr.read()}")
        from flight.airframe import SIH_QUADX

        r = asyncio.run(_drive(n, bind_base, send_base, window_s, proc.pid, SIH_QUADX.hover_thrust_norm,
                               setpoint_hz))
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    import json
    from pathlib import Path

    summary = json.loads((Path(out_dir) / "summary.json").read_text())
    flying = sum(1 for v in summary["final_state"] if v["armed"] and not v["landed"])
    return {
        "vehicles": n,
        "cpu_share_of_one_core": r["cpu_s"] / r["wall_s"],
        "window_s": round(r["wall_s"], 2),
        "telemetry_datagrams_per_s": round(r["rx_datagrams_per_s"], 1),
        "setpoint_rate_hz_per_vehicle": setpoint_hz,
        "flying_at_end": flying,
        "sim_slip_s": summary["slip_s"],
        "bad_input": summary["bad_input"],
    }


def main(argv: list[str]) -> int:
    from bench.cli import write_results

    p = argparse.ArgumentParser(prog="swarmd bench sim", description=__doc__)
    p.add_argument("--vehicles", type=int, nargs="+", default=[1, 10, 50])
    p.add_argument("--window", type=float, default=15.0, help="measurement window per N, s")
    p.add_argument("--repeats", type=int, default=3, help="windows per N (median reported)")
    p.add_argument("--setpoint-hz", type=float, default=100.0)
    p.add_argument("--out", default="bench_results")
    p.add_argument("--quick", action="store_true", help="one short window per N (CI)")
    args = p.parse_args(argv)
    if args.quick:
        args.window, args.repeats = 4.0, 1
    rows = []
    for n in args.vehicles:
        shares, runs = [], []
        for rep in range(args.repeats):
            print(f"[bench sim] N={n} run {rep + 1}/{args.repeats} ({args.window:.0f} s window)...", flush=True)
            res = run_one(n, args.window, (41000, 42000, 43000), args.setpoint_hz)
            shares.append(res["cpu_share_of_one_core"])
            runs.append(res)
        row = dict(runs[-1])
        row["cpu_share_of_one_core"] = round(statistics.median(shares), 4)
        row["cpu_share_runs"] = [round(s, 4) for s in shares]
        rows.append(row)
        print(f"[bench sim] N={n}: {100 * row['cpu_share_of_one_core']:.1f} % of one core "
              f"(runs {', '.join(f'{100 * s:.1f}' for s in shares)}), flying {row['flying_at_end']}/{n}, "
              f"slip {row['sim_slip_s']} s", flush=True)
    targets = {1: None, 10: 0.25, 50: None}
    lines = ["| vehicles | sim CPU (% of one core, median) | runs | telemetry datagrams/s | flying | slip (s) |"
             " target |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        t = targets.get(r["vehicles"])
        target = "<= 25 %" if t else ("real time (slip 0)" if r["vehicles"] == 50 else "")
        lines.append(f"| {r['vehicles']} | {100 * r['cpu_share_of_one_core']:.1f} | "
                     f"{', '.join(f'{100 * s:.1f}' for s in r['cpu_share_runs'])} | {r['telemetry_datagrams_per_s']} | "
                     f"{r['flying_at_end']}/{r['vehicles']} | {r['sim_slip_s']} | {target} |")
    table = "\n".join(lines)
    out = write_results(args.out, "sim_cpu", {"rows": rows, "window_s": args.window, "repeats": args.repeats},
                        table)
    print(table)
    print(f"[bench sim] results in {out}/sim_cpu.json and sim_cpu.md")
    return 0
