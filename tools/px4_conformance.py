"""PX4 conformance check: fly ``swarmd fly`` against a real PX4 v1.16 SITL (SIH quadx) and check the landing.

Not part of CI (PX4's source is not on the package registries); docs/px4.md says how to build PX4.

    python tools/px4_conformance.py --px4-build ~/PX4-Autopilot/build/px4_sitl_default --out runs/px4-check

For each landing path (``--land-after``, Ctrl-C = SIGINT, SIGTERM) it starts a fresh PX4 instance 0 with
PX4's default parameters, runs ``swarmd fly --set-px4-params swarm --goto 2,0,2``, and asserts:
the command exits 0 with the vehicle disarmed in its summary; PX4's HEARTBEAT says disarmed; the SIH
ground truth (HIL_STATE_QUATERNION on UDP 19410) never rises above 0.2 m in the 30 s after the exit
(no failsafe re-take-off); the true downward speed at touchdown is at most 0.5 m/s. Results go to
``--out/results.json``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

TRUTH_PORT = 19410
EARTH_R_M = 6371000.0
TOUCHDOWN_MAX_MPS = 0.5  # the true (SIH) downward speed at touchdown a landing path may have (issue: every path)


class Estimate:
    """PX4's own estimate (LOCAL_POSITION_NED at 20 Hz on the GCS link, 14550), to compare with SIH's truth."""

    def __init__(self) -> None:
        self.c = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=250)
        self.samples: list[tuple[float, float, float, float]] = []
        self._asked = False

    def poll(self) -> None:
        while True:
            m = self.c.recv_match(blocking=False)
            if m is None:
                return
            if m.get_srcSystem() != 1:
                continue
            if not self._asked:
                self._asked = True
                self.c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                             mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50000, 0, 0, 0, 0, 0)
            if m.get_type() == "LOCAL_POSITION_NED":
                self.samples.append((time.monotonic(), m.x, m.y, m.z))

    def close(self) -> None:
        self.c.close()


def estimate_error(truth: Truth, est: Estimate, t_from: float, t_to: float) -> dict:
    """PX4's estimate against SIH truth (both relative to their first sample on the ground), in flight."""
    import numpy as np

    tr = np.array(truth.ned)
    es = np.array([s for s in est.samples if t_from <= s[0] <= t_to])
    if len(tr) < 10 or len(es) < 10:
        return {}
    k = np.searchsorted(tr[:, 0], es[:, 0]).clip(1, len(tr) - 1)
    return error_summary(es[:, 1:] - tr[k, 1:])


def error_summary(err) -> dict:
    """(n, 3) NED errors: their count, and median / p95 / p99 / max horizontally, vertically and in 3-D."""
    import numpy as np

    def q(x) -> dict:
        return {k: round(float(np.percentile(x, p)), 3) for k, p in (("median", 50), ("p95", 95), ("p99", 99),
                                                                       ("max", 100))}

    return {"samples": len(err), "horizontal_m": q(np.hypot(err[:, 0], err[:, 1])), "vertical_m": q(np.abs(err[:, 2])),
            "3d_m": q(np.linalg.norm(err, axis=1))}


def ulog_error_track(log: Path):
    """PX4's estimate error against SIH's truth through one ``.ulg``: ``vehicle_local_position`` minus
    ``vehicle_local_position_groundtruth`` (interpolated), on PX4's clock. Returns (t_s, err_ned_m (n, 3),
    i_arm: the first sample at or after arming, in_air: a mask from 2 s after the land detector's first
    "not landed" to its last); raises ValueError saying what the log lacks. Needs numpy and pyulog."""
    import numpy as np
    from pyulog import ULog

    topics = ["vehicle_local_position", "vehicle_local_position_groundtruth", "vehicle_land_detected",
              "vehicle_status"]
    try:
        d = {x.name: x.data for x in ULog(str(log), topics).data_list}
    except Exception as e:  # noqa: BLE001 - a truncated log (PX4 killed) is reported, not raised
        raise ValueError(f"{log.name}: {e}"[:200]) from None
    if not all(t in d for t in topics):
        raise ValueError(f"{log.name} lacks {[t for t in topics if t not in d]}")
    e, g, ld, vs = (d[t] for t in topics)
    te, tg, tl = e["timestamp"] / 1e6, g["timestamp"] / 1e6, ld["timestamp"] / 1e6
    air = tl[ld["landed"] == 0]
    armed = vs["timestamp"][vs["arming_state"] == 2] / 1e6
    if len(air) == 0 or len(armed) == 0:
        raise ValueError("never in the air")
    err = np.stack([e[k] - np.interp(te, tg, g[k]) for k in "xyz"], axis=1)
    i_arm = min(int(np.searchsorted(te, armed[0])), len(te) - 1)
    return te, err, i_arm, (te >= air[0] + 2.0) & (te <= air[-1])


def ulog_estimate_error(instance_dir: Path) -> dict:
    """PX4's estimate against SIH's truth from PX4's own log (the newest ``.ulg`` under ``instance_dir/log``,
    :func:`ulog_error_track`), in the air. As the daemon flies it: the height is re-referenced to the ground at
    arming (flight.vehicle's ``zero_height_on_ground``: what the estimate read on the pad is taken out, nothing
    else), since both frames start at the spawn point and a beacon is that estimate plus the true spawn point.
    ``raw`` is the same with nothing taken out. Unlike :func:`estimate_error` (both streams stamped on receipt
    here, where a host stall skews the pairing by the stall times the speed), nothing in it depends on this
    host's timing. Needs pyulog."""
    try:
        import pyulog  # noqa: F401
    except ImportError:
        return {"skipped": "pip install pyulog for the error on PX4's own clock"}
    logs = sorted(instance_dir.glob("log/*/*.ulg"), key=lambda f: f.stat().st_mtime)
    if not logs:
        return {"skipped": f"no PX4 log under {instance_dir}/log"}
    try:
        _, err, i_arm, in_air = ulog_error_track(logs[-1])
    except ValueError as e:
        return {"skipped": str(e)}
    if in_air.sum() < 10:
        return {"skipped": "too few samples in the air"}
    at_arming = [round(float(x), 3) for x in err[i_arm]]
    flown = err[in_air].copy()
    flown[:, 2] -= err[i_arm, 2]  # the height the daemon zeroed on the pad
    return {"log": str(logs[-1]), "error_at_arming_m": at_arming, **error_summary(flown),
            "raw": error_summary(err[in_air])}


class Truth:
    """SIH's ground truth (HIL_STATE_QUATERNION, NED relative to home, mm and cm/s)."""

    def __init__(self, instance: int = 0, ref_ll: tuple[float, float] | None = None) -> None:
        """``ref_ll``: the swarm frame's origin (lat, lon in degrees) for ``ned``; None: this vehicle's first fix."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", TRUTH_PORT + instance))
        self.sock.setblocking(False)
        self.mav = mavutil.mavlink.MAVLink(None)
        self.samples: list[tuple[float, float, float]] = []  # (t, alt_m, v_down_mps)
        self.ned: list[tuple[float, float, float, float]] = []  # (t, north_m, east_m, down_m) from ref_ll / first fix
        self.alt0: float | None = None
        self._ll0: tuple[float, float] | None = ref_ll

    def poll(self) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a bad datagram is skipped
                continue
            for m in msgs:
                if m.get_type() == "HIL_STATE_QUATERNION":
                    t = time.monotonic()
                    alt = m.alt / 1000.0
                    lat, lon = m.lat * 1e-7, m.lon * 1e-7
                    if self.alt0 is None:
                        self.alt0, self._ll0 = alt, self._ll0 or (lat, lon)
                    self.samples.append((t, alt - self.alt0, m.vz / 100.0))
                    r = math.radians
                    self.ned.append((t, r(lat - self._ll0[0]) * EARTH_R_M,
                                     r(lon - self._ll0[1]) * EARTH_R_M * math.cos(r(self._ll0[0])), self.alt0 - alt))

    def close(self) -> None:
        self.sock.close()


def start_px4(build: Path, workdir: Path, instance: int = 0, home_ll: tuple[float, float] | None = None
              ) -> subprocess.Popen:
    """PX4 SIH instance ``instance`` (sysid instance + 1) with PX4's default parameters; ``home_ll``: its home
    (PX4_HOME_LAT/LON; SIH keeps it as float32, so it lands within about 0.4 m of what is asked)."""
    inst = workdir / f"instance_{instance}"
    shutil.rmtree(inst, ignore_errors=True)
    inst.mkdir(parents=True)
    env = dict(os.environ, PX4_SYS_AUTOSTART="10040", PX4_SIM_MODEL="sihsim_quadx")
    if home_ll is not None:
        env.update(PX4_HOME_LAT=f"{home_ll[0]:.9f}", PX4_HOME_LON=f"{home_ll[1]:.9f}")
    log = open(workdir / ("px4.log" if instance == 0 else f"px4-{instance}.log"), "w")  # noqa: SIM115 - closed with it
    return subprocess.Popen([str(build / "bin" / "px4"), "-i", str(instance), "-d", str(build / "etc")], cwd=inst,
                            env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def px4_armed(seconds: float = 3.0, sysid: int = 1) -> bool | None:
    """PX4's HEARTBEAT on its GCS link (14550): armed?"""
    c = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=250)
    try:
        m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=seconds)
        while m is not None and m.get_srcSystem() != sysid:
            m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=seconds)
        return None if m is None else bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    finally:
        c.close()


def one_path(build: Path, out: Path, path: str, swarmd: str) -> dict:
    work = out / path
    work.mkdir(parents=True, exist_ok=True)
    truth = Truth()
    px4 = start_px4(build, work)
    est = Estimate()
    res: dict = {"path": path}
    try:
        time.sleep(8.0)  # PX4 boots, the EKF converges
        cmd = [swarmd, "fly", "--connect", "udpin://127.0.0.1:14540", "--goto", "2,0,2", "--set-px4-params", "swarm",
               "--quiet", "--summary", str(work / "fly.json")]
        if path == "land-after":
            cmd += ["--land-after", "3"]
        fly_log = open(work / "fly.log", "w")  # noqa: SIM115
        fly = subprocess.Popen(cmd, stdout=fly_log, stderr=subprocess.STDOUT)
        t0 = time.monotonic()
        deadline = t0 + 120.0
        sent = False
        while fly.poll() is None and time.monotonic() < deadline:
            truth.poll()
            est.poll()
            if path != "land-after" and not sent and time.monotonic() - t0 > 25.0:
                fly.send_signal(signal.SIGINT if path == "ctrl-c" else signal.SIGTERM)
                sent = True
            time.sleep(0.05)
        if fly.poll() is None:
            fly.kill()
            res["error"] = "swarmd fly did not exit within 120 s"
        res["exit_code"] = fly.wait()
        t_exit = time.monotonic()
        while time.monotonic() - t_exit < 30.0:  # no re-take-off after the exit
            truth.poll()
            time.sleep(0.05)
        est.close()
        res["estimate_error"] = estimate_error(truth, est, t0 + 8.0, t_exit - 8.0)  # in the air
        res["estimate_error_px4_clock"] = ulog_estimate_error(work / "instance_0")
        res["px4_armed_after"] = px4_armed()
        summary = json.loads((work / "fly.json").read_text()) if (work / "fly.json").exists() else {}
        res["phase"] = summary.get("phase")
        res["armed_at_exit"] = summary.get("armed_at_exit")
        res["events"] = [e["text"] for e in summary.get("events", []) if e["kind"] in ("landing", "lifecycle")]
        with open(work / "truth.csv", "w") as f:  # SIH ground truth, for a look at the landing
            f.write("t_s,alt_m,v_down_mps\n")
            f.writelines(f"{t - t0:.3f},{a:.3f},{v:.3f}\n" for t, a, v in truth.samples)
        flight = [s for s in truth.samples if s[0] <= t_exit]
        after = [s for s in truth.samples if s[0] > t_exit]
        res["max_alt_m"] = round(max((s[1] for s in flight), default=float("nan")), 3)
        res["max_alt_after_exit_m"] = round(max((s[1] for s in after), default=float("nan")), 3)
        # touchdown: the downward speed when the truth first comes within 5 cm of the ground after the peak
        peak_i = max(range(len(flight)), key=lambda k: flight[k][1], default=0)
        td = next((s for s in flight[peak_i:] if s[1] <= 0.05), None)
        res["touchdown_mps"] = round(td[2], 3) if td else None
        t_phase = {e["text"].split(" (")[0]: e["t_s"] for e in summary.get("events", []) if e["kind"] == "phase"}
        t_land = next((t for k, t in t_phase.items() if k.endswith("-> landing")), None)
        t_done = t_phase.get("landing -> landed")
        res["landing_s"] = round(t_done - t_land, 2) if t_land is not None and t_done is not None else None
        res["pass"] = (res.get("exit_code") == 0 and res["armed_at_exit"] is False and res["px4_armed_after"] is False
                       and res["phase"] == "landed" and res["max_alt_after_exit_m"] < 0.2 and res["max_alt_m"] > 1.5
                       and res["touchdown_mps"] is not None and res["touchdown_mps"] <= TOUCHDOWN_MAX_MPS
                       and "error" not in res)
    finally:
        stop(px4)
        truth.close()
        est.close()
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--px4-build", required=True, help="PX4's build/px4_sitl_default folder")
    p.add_argument("--out", default="runs/px4-conformance")
    p.add_argument("--paths", default="land-after,ctrl-c,sigterm")
    p.add_argument("--swarmd", default=shutil.which("swarmd") or "swarmd")
    args = p.parse_args(argv)
    build = Path(args.px4_build).expanduser().resolve()
    if not (build / "bin" / "px4").exists():
        print(f"px4_conformance: no PX4 binary under {build}/bin (build PX4 first: docs/px4.md)", file=sys.stderr)
        return 2
    paths = [p.strip() for p in args.paths.split(",")]
    return run_all(Path(args.out), [functools.partial(one_path, build, path=p, swarmd=args.swarmd) for p in paths],
                   "landing paths")


def run_all(out: Path, runs: list, unit: str) -> int:
    """Each run (called with ``out``) in turn, its result printed as a JSON line (events left out) and all of
    them written to ``out/results.json``; exit 0 when every one passed."""
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for run in runs:
        r = run(out)
        print(json.dumps({k: v for k, v in r.items() if k != "events"}), flush=True)
        results.append(r)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    ok = all(r["pass"] for r in results)
    print("PASS" if ok else "FAIL", f"({sum(r['pass'] for r in results)}/{len(results)} {unit})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
