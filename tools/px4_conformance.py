"""PX4 conformance check: fly ``swarmd fly`` against a real PX4 v1.16 SITL (SIH quadx) and check the landing.

Not part of CI (PX4's source is not on the package registries); docs/px4.md says how to build PX4.

    python tools/px4_conformance.py --px4-build ~/PX4-Autopilot/build/px4_sitl_default --out runs/px4-check

For each landing path (``--land-after``, Ctrl-C = SIGINT, SIGTERM) it starts a fresh PX4 instance 0 with
PX4's default parameters, runs ``swarmd fly --set-px4-params swarm --goto 2,0,2``, and asserts:
the command exits 0 with the vehicle disarmed in its summary; PX4's HEARTBEAT says disarmed; the SIH
ground truth (HIL_STATE_QUATERNION on UDP 19410) never rises above 0.2 m in the 30 s after the exit
(no failsafe re-take-off); the true touchdown speed. Results go to ``--out/results.json``.
"""

from __future__ import annotations

import argparse
import json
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


class Truth:
    """SIH's ground truth (HIL_STATE_QUATERNION, NED relative to home, mm and cm/s)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", TRUTH_PORT))
        self.sock.setblocking(False)
        self.mav = mavutil.mavlink.MAVLink(None)
        self.samples: list[tuple[float, float, float]] = []  # (t, alt_m, v_down_mps)
        self.alt0: float | None = None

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
                    alt = m.alt / 1000.0
                    if self.alt0 is None:
                        self.alt0 = alt
                    self.samples.append((time.monotonic(), alt - self.alt0, m.vz / 100.0))

    def close(self) -> None:
        self.sock.close()


def start_px4(build: Path, workdir: Path) -> subprocess.Popen:
    inst = workdir / "instance_0"
    shutil.rmtree(inst, ignore_errors=True)
    inst.mkdir(parents=True)
    env = dict(os.environ, PX4_SYS_AUTOSTART="10040", PX4_SIM_MODEL="sihsim_quadx")
    log = open(workdir / "px4.log", "w")  # noqa: SIM115 - closed with the process
    return subprocess.Popen([str(build / "bin" / "px4"), "-i", "0", "-d", str(build / "etc")], cwd=inst, env=env,
                            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def px4_armed(seconds: float = 3.0) -> bool | None:
    """PX4's HEARTBEAT on its GCS link (14550): armed?"""
    c = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=250)
    try:
        m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=seconds)
        while m is not None and m.get_srcSystem() != 1:
            m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=seconds)
        return None if m is None else bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    finally:
        c.close()


def one_path(build: Path, out: Path, path: str, swarmd: str) -> dict:
    work = out / path
    work.mkdir(parents=True, exist_ok=True)
    truth = Truth()
    px4 = start_px4(build, work)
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
                       and "error" not in res)
    finally:
        stop(px4)
        truth.close()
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
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for path in args.paths.split(","):
        r = one_path(build, out, path.strip(), args.swarmd)
        print(json.dumps({k: v for k, v in r.items() if k != "events"}), flush=True)
        results.append(r)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    ok = all(r["pass"] for r in results)
    print("PASS" if ok else "FAIL", f"({sum(r['pass'] for r in results)}/{len(results)} landing paths)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
