"""PX4 swarm conformance check: several swarmd vehicles on several real PX4 v1.16 SITL (SIH quadx) instances.

Not part of CI (PX4's source is not on the package registries); docs/px4.md says how to build PX4.

    python tools/px4_swarm.py --px4-build ~/PX4-Autopilot/build/px4_sitl_default --out runs/px4-swarm

Two parts (``--parts daemons,swap``), each on fresh PX4 instances with PX4's default parameters, every home
set apart by PX4_HOME_LAT/LON and each daemon given the true spawn point (SIH's first ground-truth fix) as its
origin:

- ``daemons``: three ``swarmd agent`` daemons (Zenoh on loopback, the shipped planner, the px4-sih estimator
  budget, missions signed by a throwaway operator key) fly a circle mission and then a zone mission sent with
  ``swarmd mission``, are told to land with ``swarmd command land``, and are stopped with SIGTERM.
- ``swap``: two ``swarmd fly`` processes take off 8 m apart and fly head-on to each other's spawn point; each
  one's neighbour is the other's PX4 estimate plus its origin (what a beacon carries), relayed at 20 Hz on the
  ``--feed-port`` datagram format, stamped on receipt.

It asserts, from SIH's ground truth (HIL_STATE_QUATERNION on UDP 19410 + i): the smallest 3-D distance
between any two vehicles at any sample is at least d_safe (0.5 m); both missions complete; every process exits
0 with its vehicle landed and disarmed; PX4's HEARTBEAT says disarmed; no vehicle rises above 0.2 m in the
30 s after the exits. Results go to ``--out/results.json`` with each process's log and summary.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
from px4_conformance import (  # noqa: E402 - same plumbing
    EARTH_R_M,
    Truth,
    estimate_error,
    run_all,
    start_px4,
    stop,
    ulog_estimate_error,
)
from pymavlink import mavutil  # noqa: E402

REF_LL = (47.397742, 8.545594)  # SIH's default home: the swarm frame's origin here
D_SAFE_M = 0.5
GCS_PORT = 14550
FEED_BASE_PORT = 14700
ZENOH_BASE_PORT = 7640
SWARM = "px4check"


def home_of(ne_m: tuple[float, float]) -> tuple[float, float]:
    lat = REF_LL[0] + math.degrees(ne_m[0] / EARTH_R_M)
    lon = REF_LL[1] + math.degrees(ne_m[1] / (EARTH_R_M * math.cos(math.radians(REF_LL[0]))))
    return lat, lon


class GcsLink:
    """Every instance's GCS link (they all send to 14550, one sysid each): LOCAL_POSITION_NED at 20 Hz,
    the armed flag from HEARTBEAT."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", GCS_PORT))
        self.sock.setblocking(False)
        self.mav = mavutil.mavlink.MAVLink(None, srcSystem=250)
        self.addr: dict[int, tuple] = {}
        self.armed: dict[int, bool] = {}
        self.local: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}  # sysid: (t_recv_wall, pos, vel)
        self.samples: dict[int, list[tuple[float, float, float, float]]] = {}  # sysid: (t_monotonic, n, e, d)
        self.target: dict[int, tuple[float, float, float]] = {}  # sysid: ATTITUDE_TARGET thrust, roll, pitch (deg)
        self.attitude: dict[int, tuple[float, float]] = {}  # sysid: ATTITUDE roll, pitch (deg), PX4's estimate
        self.log: dict[int, list[tuple]] = {}  # sysid: one estimate-<i>.csv row per LOCAL_POSITION_NED

    def poll(self) -> list[int]:
        """Reads what arrived; the sysids with a new LOCAL_POSITION_NED."""
        fresh = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                return fresh
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a bad datagram is skipped
                continue
            for m in msgs:
                sid = m.get_srcSystem()
                if sid not in self.addr and m.get_type() == "HEARTBEAT":
                    self.addr[sid] = addr
                    for mid in (mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
                                mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE):  # 20 Hz: the estimate, what it was sent
                        msg = self.mav.command_long_encode(sid, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                           mid, 50000, 0, 0, 0, 0, 0)
                        self.sock.sendto(msg.pack(self.mav), addr)
                if m.get_type() == "HEARTBEAT" and m.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4:
                    self.armed[sid] = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                elif m.get_type() == "LOCAL_POSITION_NED":
                    self.local[sid] = (time.time(), np.array([m.x, m.y, m.z]), np.array([m.vx, m.vy, m.vz]))
                    self.samples.setdefault(sid, []).append((time.monotonic(), m.x, m.y, m.z))
                    self.log.setdefault(sid, []).append((time.monotonic(), m.x, m.y, m.z, m.vz, m.vx, m.vy,
                                                         *self.target.get(sid, (math.nan,) * 3),
                                                         *self.attitude.get(sid, (math.nan,) * 2)))
                elif m.get_type() == "ATTITUDE_TARGET":
                    w, x, y, z = m.q
                    roll = math.degrees(math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
                    pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
                    self.target[sid] = (m.thrust, roll, pitch)
                elif m.get_type() == "ATTITUDE":
                    self.attitude[sid] = (math.degrees(m.roll), math.degrees(m.pitch))
                    fresh.append(sid)

    def close(self) -> None:
        self.sock.close()


def separation(truths: list[Truth], t_from: float, t_to: float) -> dict:
    """The smallest pairwise 3-D truth distance over [t_from, t_to], each vehicle's truth linearly
    interpolated onto the union of the sample times (SIH sends HIL_STATE_QUATERNION at about 50 Hz)."""
    tracks = [np.array(t.ned) for t in truths]
    if any(len(tr) < 10 for tr in tracks):
        return {"min_m": None, "error": "too few ground-truth samples"}
    grid = np.unique(np.concatenate([tr[:, 0] for tr in tracks]))
    lo, hi = max(t_from, *(tr[0, 0] for tr in tracks)), min(t_to, *(tr[-1, 0] for tr in tracks))
    grid = grid[(grid >= lo) & (grid <= hi)]
    pos = np.stack([np.column_stack([np.interp(grid, tr[:, 0], tr[:, k]) for k in (1, 2, 3)]) for tr in tracks])
    best, where = math.inf, None
    for a, b in itertools.combinations(range(len(truths)), 2):
        d = np.linalg.norm(pos[a] - pos[b], axis=1)
        k = int(np.argmin(d))
        if d[k] < best:
            best, where = float(d[k]), {"pair": [a + 1, b + 1], "t_s": round(float(grid[k] - t_from), 2),
                                        "alt_m": [round(-float(pos[a][k, 2]), 2), round(-float(pos[b][k, 2]), 2)]}
    return {"min_m": round(best, 3), "at": where, "samples": len(grid)}


class Fleet:
    """N PX4 instances, their ground truth and GCS links; the vehicles' true spawn points once settled."""

    def __init__(self, build: Path, work: Path, spawns_ne_m: list[tuple[float, float]]) -> None:
        self.truths = [Truth(i, REF_LL) for i in range(len(spawns_ne_m))]
        self.procs = [start_px4(build, work, i, home_of(ne)) for i, ne in enumerate(spawns_ne_m)]
        self.gcs = GcsLink()

    def poll(self) -> list[int]:
        for t in self.truths:
            t.poll()
        return self.gcs.poll()

    def wait(self, seconds: float, until=None, step=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            fresh = self.poll()
            if step is not None:
                step(fresh)
            if until is not None and until():
                return True
            time.sleep(0.02)
        return until is None

    def origins(self) -> list[tuple[float, float]]:
        """Each vehicle's true spawn point in the swarm frame (its first SIH fix): where its EKF origin is."""
        return [(t.ned[0][1], t.ned[0][2]) for t in self.truths]

    def max_alt_m(self, t_from: float) -> float:
        return max((s[1] for t in self.truths for s in t.samples if s[0] >= t_from), default=float("nan"))

    def record(self, work: Path, t0: float, t_from: float, t_to: float) -> list[dict]:
        """Each vehicle's truth track to truth-<i>.csv (swarm frame, s after t0), and PX4's estimate against
        it over [t_from, t_to] (both from their first sample on the ground, as in px4_conformance)."""
        errs = []
        for i, tr in enumerate(self.truths):
            with open(work / f"truth-{i + 1}.csv", "w") as f:
                f.write("t_s,north_m,east_m,down_m\n")
                f.writelines(f"{t - t0:.3f},{n:.3f},{e:.3f},{d:.3f}\n" for t, n, e, d in tr.ned)
            with open(work / f"estimate-{i + 1}.csv", "w") as f:  # PX4's estimate (its local frame), setpoint
                f.write("t_s,north_m,east_m,down_m,v_down_mps,v_north_mps,v_east_mps,thrust,roll_sp_deg,"
                        "pitch_sp_deg,roll_deg,pitch_deg\n")
                f.writelines(f"{row[0] - t0:.3f}," + ",".join(f"{v:.3f}" for v in row[1:]) + "\n"
                             for row in self.gcs.log.get(i + 1, []))
            est = type("Samples", (), {"samples": self.gcs.samples.get(i + 1, [])})()
            rel = Truth.__new__(Truth)  # the same track, from its own first fix (estimate_error's convention)
            rel.ned = [(t, n - tr.ned[0][1], e - tr.ned[0][2], d - tr.ned[0][3]) for t, n, e, d in tr.ned]
            errs.append(estimate_error(rel, est, t_from, t_to))
        return errs

    def close(self) -> None:
        for p in self.procs:
            stop(p)
        for t in self.truths:
            t.close()
        self.gcs.close()


def _ended(fleet: Fleet, res: dict, work: Path, procs: list[subprocess.Popen], name: str, t0: float,
           t_in_air_s: float) -> list[dict]:
    """Once every process has exited: exit codes, separation and PX4's estimate error (from ``t_in_air_s`` after
    ``t0`` to 10 s before now) on the truth, each process's summary (``<name><i>.json``), then the 30 s after
    the exits (no vehicle rises, PX4 says disarmed). Returns the summaries."""
    t_end = time.monotonic()
    res["exit_codes"] = [p.wait() for p in procs]
    res["separation"] = separation(fleet.truths, t0, t_end)
    res["estimate_error"] = fleet.record(work, t0, t0 + t_in_air_s, t_end - 10.0)
    res["estimate_error_px4_clock"] = [ulog_estimate_error(work / f"instance_{i}") for i in range(len(fleet.truths))]
    reps = [_summary(work / f"{name}{i + 1}.json") for i in range(len(procs))]
    res["missed_pct"] = [(r.get("ticks") or {}).get("missed_pct") for r in reps]
    res["armed_at_exit"] = [r.get("armed_at_exit") for r in reps]
    res["phase_at_exit"] = [r.get("phase") for r in reps]
    t_exit = time.monotonic()
    fleet.wait(30.0)
    res["max_alt_after_exit_m"] = round(fleet.max_alt_m(t_exit), 3)
    res["px4_armed_after"] = {str(k): v for k, v in sorted(fleet.gcs.armed.items())}
    return reps


def _summary(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def part_daemons(build: Path, out: Path, swarmd: str) -> dict:
    import tomli_w

    work = out / "daemons"
    work.mkdir(parents=True, exist_ok=True)
    spawns = [(5.0, 6.5), (5.0, 10.0), (5.0, 13.5)]  # 3.5 m apart: clear of the px4-sih barrier (2.64 m)
    fleet = Fleet(build, work, spawns)
    res: dict = {"part": "daemons", "vehicles": len(spawns)}
    agents: list[subprocess.Popen] = []
    try:
        fleet.wait(10.0)  # PX4 boots, the EKF converges
        origins = fleet.origins()
        res["spawn_truth_ne_m"] = [[round(n, 3), round(e, 3)] for n, e in origins]
        subprocess.run([swarmd, "keys", "operator", "--name", "check", "--dir", str(work / "keys"), "--force"],
                       check=True, capture_output=True)
        zp = [f"tcp/127.0.0.1:{ZENOH_BASE_PORT + i}" for i in range(len(spawns))]
        peers = list(itertools.chain(*(("--peer", z) for z in zp)))
        for i, (n, e) in enumerate(origins):
            tree = {"swarm": SWARM,
                    "link": {"connect": f"udpin://127.0.0.1:{14540 + i}", "origin_ned_m": [n, e, 0.0],
                             "set_px4_params": "swarm"},
                    "transport": {"listen": [zp[i]], "connect": zp[:i], "multicast_scouting": False},
                    "safety": {"estimator": "px4-sih"},
                    "security": {"operator_keys": [str(work / "keys" / "check.pub")],
                                 "replay_state": str(work / f"agent{i + 1}.replay.json")}}
            (work / f"agent{i + 1}.toml").write_text(tomli_w.dumps(tree))
            log = open(work / f"agent{i + 1}.log", "w")  # noqa: SIM115 - closed with the process
            agents.append(subprocess.Popen([swarmd, "agent", "--config", str(work / f"agent{i + 1}.toml"),
                                            "--id", str(i + 1), "--summary", str(work / f"agent{i + 1}.json")],
                                           stdout=log, stderr=subprocess.STDOUT))
        t0 = time.monotonic()
        fleet.wait(8.0)  # the daemons connect, read and set the parameters, find each other

        from transport import keys
        from transport.backend import SessionConfig, open_backend
        from transport.wire import Status, WireError, decode

        bus = open_backend(SessionConfig(connect=tuple(zp), lease_ms=1000))
        sub = bus.subscribe(keys.all_of(SWARM, "status"), capacity=4096)
        status: dict[int, dict] = {}

        def read_status(_fresh) -> None:
            for key, payload in sub.drain():
                try:
                    st = decode(payload, expected=Status, key_id=keys.parse(key)[2])
                except (WireError, ValueError):
                    continue
                status[st.vehicle_id] = dict(st.info)

        def mission(task: str) -> dict:
            mid = f"{task}-{int(time.time())}"
            cmd = [swarmd, "mission", "--task", task, "--agents", str(len(spawns)), "--vehicles", f"1-{len(spawns)}",
                   "--time-limit", "60", "--altitude", "2", "--id", mid, "--swarm", SWARM,
                   "--key", str(work / "keys" / "check.key"), "--wait", "5", *peers]
            sent = subprocess.run(cmd, capture_output=True, text=True)
            (work / f"mission-{task}.log").write_text(sent.stdout + sent.stderr)
            t_sent = time.monotonic()
            done = fleet.wait(150.0, until=lambda: len(status) == len(spawns) and all(
                s.get("mission") == mid and s.get("outcome") for s in status.values()), step=read_status)
            outcomes = sorted({s.get("outcome") or "-" for s in status.values()})
            return {"task": task, "id": mid, "sent_rc": sent.returncode, "ended": done, "outcomes": outcomes,
                    "time_s": round(time.monotonic() - t_sent, 1)}

        res["missions"] = [mission("circle")]
        if res["missions"][0]["ended"]:
            res["missions"].append(mission("zone"))
        land = subprocess.run([swarmd, "command", "land", "--swarm", SWARM, "--key", str(work / "keys" / "check.key"),
                               *peers], capture_output=True, text=True)
        (work / "command-land.log").write_text(land.stdout + land.stderr)
        fleet.wait(90.0, until=lambda: len(status) == len(spawns) and all(
            s.get("phase") in ("landed", "ready") and s.get("armed") is False for s in status.values()),
            step=read_status)
        res["phases_before_stop"] = {str(k): s.get("phase") for k, s in sorted(status.items())}
        sub.close()
        bus.close()
        for a in agents:
            a.send_signal(signal.SIGTERM)
        for a in agents:
            try:
                a.wait(60)
            except subprocess.TimeoutExpired:
                a.kill()
        _ended(fleet, res, work, agents, "agent", t0, t_in_air_s=15.0)
        res["pass"] = bool(
            res["separation"]["min_m"] is not None and res["separation"]["min_m"] >= D_SAFE_M
            and len(res["missions"]) == 2 and all(m["ended"] and m["outcomes"] == ["complete"] for m in res["missions"])
            and res["exit_codes"] == [0] * len(spawns) and res["armed_at_exit"] == [False] * len(spawns)
            and not any(res["px4_armed_after"].values()) and len(res["px4_armed_after"]) == len(spawns)
            and res["max_alt_after_exit_m"] < 0.2)
    finally:
        for a in agents:
            if a.poll() is None:
                a.kill()
        fleet.close()
    return res


def part_swap(build: Path, out: Path, swarmd: str, relay: bool = True) -> dict:
    from flight.neighbours import encode_truth_feed

    work = out / "swap"
    work.mkdir(parents=True, exist_ok=True)
    spawns = [(10.0, 6.0), (10.0, 14.0)]
    fleet = Fleet(build, work, spawns)
    res: dict = {"part": "swap", "vehicles": len(spawns), "neighbour_relayed": relay}
    flies: list[subprocess.Popen] = []
    feed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        fleet.wait(10.0)
        origins = fleet.origins()
        res["spawn_truth_ne_m"] = [[round(n, 3), round(e, 3)] for n, e in origins]
        for i, (n, e) in enumerate(origins):
            gn, ge = origins[1 - i]
            log = open(work / f"fly{i + 1}.log", "w")  # noqa: SIM115 - closed with the process
            flies.append(subprocess.Popen(
                [swarmd, "fly", "--connect", f"udpin://127.0.0.1:{14540 + i}", "--sysid", str(i + 1),
                 "--origin", f"{n:.3f},{e:.3f}", "--goto", f"{gn:.3f},{ge:.3f},2",
                 "--land-after", "5", "--timeout", "90",
                 "--set-px4-params", "swarm", "--estimator", "px4-sih", "--feed-port", str(FEED_BASE_PORT + i),
                 "--quiet", "--summary", str(work / f"fly{i + 1}.json")], stdout=log, stderr=subprocess.STDOUT))

        def relay_step(fresh: list[int]) -> None:  # each vehicle's PX4 estimate in the swarm frame, to the other
            for sid in fresh if relay else ():
                if not 1 <= sid <= len(spawns):
                    continue
                t, p, v = fleet.gcs.local[sid]
                n, e = origins[sid - 1]
                # ids 0-based, as the simulator's feed
                data = encode_truth_feed(t, np.array([sid - 1]), (p + [n, e, 0.0])[None], v[None])
                for j in range(len(spawns)):
                    if j != sid - 1:
                        feed.sendto(data, ("127.0.0.1", FEED_BASE_PORT + j))

        t0 = time.monotonic()
        fleet.wait(150.0, until=lambda: all(f.poll() is not None for f in flies), step=relay_step)
        for f in flies:
            if f.poll() is None:
                f.kill()
                res["error"] = "swarmd fly did not exit within 150 s"
        reps = _ended(fleet, res, work, flies, "fly", t0, t_in_air_s=8.0)
        res["reached_s"] = [r.get("reached_s") for r in reps]
        ends = [np.array(t.ned[-1][1:3]) for t in fleet.truths]
        res["end_to_goal_m"] = [round(float(np.linalg.norm(ends[i] - np.array(origins[1 - i]))), 2)
                                for i in range(len(spawns))]
        res["pass"] = bool(
            res["separation"]["min_m"] is not None and res["separation"]["min_m"] >= D_SAFE_M
            and res["exit_codes"] == [0, 0] and res["armed_at_exit"] == [False, False]
            and res["phase_at_exit"] == ["landed", "landed"] and max(res["end_to_goal_m"]) < 1.5
            and len(res["px4_armed_after"]) == 2 and not any(res["px4_armed_after"].values())
            and res["max_alt_after_exit_m"] < 0.2 and "error" not in res)
    finally:
        for f in flies:
            if f.poll() is None:
                f.kill()
        feed.close()
        fleet.close()
    return res


PARTS = {"daemons": part_daemons, "swap": part_swap}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--px4-build", required=True, help="PX4's build/px4_sitl_default folder")
    p.add_argument("--out", default="runs/px4-swarm")
    p.add_argument("--parts", default="daemons,swap", help="comma-separated: " + ",".join(PARTS))
    p.add_argument("--swarmd", default=os.path.join(os.path.dirname(sys.executable), "swarmd"))
    p.add_argument("--swap-blind", action="store_true",
                   help="diagnostic: fly the swap part without relaying the neighbour (the check then fails on "
                        "separation if the vehicles meet; it isolates the landing from the barrier)")
    args = p.parse_args(argv)
    build = Path(args.px4_build).expanduser().resolve()
    if not (build / "bin" / "px4").exists():
        print(f"px4_swarm: no PX4 binary under {build}/bin (build PX4 first: docs/px4.md)", file=sys.stderr)
        return 2
    parts = [s.strip() for s in args.parts.split(",") if s.strip()]
    bad = [s for s in parts if s not in PARTS]
    if bad or not parts:
        print(f"px4_swarm: unknown part {bad[0] if bad else '(none)'!r}; choose from {','.join(PARTS)}",
              file=sys.stderr)
        return 2
    def run(name: str):
        if name == "swap" and args.swap_blind:
            return lambda out: part_swap(build, out, args.swarmd, relay=False)
        return lambda out: PARTS[name](build, out, args.swarmd)

    return run_all(Path(args.out), [run(name) for name in parts], "parts")


if __name__ == "__main__":
    sys.exit(main())
