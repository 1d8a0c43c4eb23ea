"""A frozen companion on a real PX4 v1.16 SITL (SIH): PX4's offboard-loss failover time and the height lost.

Not part of CI (docs/px4.md). For each COM_OF_LOSS_T in ``--loss-t`` it starts a fresh PX4 instance 0,
flies ``swarmd fly --goto 0,0,2 --set-px4-params COM_OBL_RC_ACT=5,COM_OF_LOSS_T=<t>``, freezes the fly
process with SIGSTOP once it hovers (its last setpoint is then the last one PX4 gets), and measures:

- the failover time: from the freeze to the first HEARTBEAT in Hold, with PX4's HEARTBEAT on the GCS link
  raised to 50 Hz (at PX4's 1 Hz the observation alone adds up to a second);
- the height lost meanwhile (SIH ground truth, HIL_STATE_QUATERNION on UDP 19410);
- after SIGCONT: that swarmd does not take the vehicle back, and that Ctrl-C lands it through PX4's Land
  and exits once it is disarmed.

    python tools/px4_freeze.py --px4-build ~/PX4-Autopilot/build/px4_sitl_default --out runs/px4-freeze
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from px4_conformance import Truth, start_px4, stop  # noqa: E402 - the same PX4 and truth plumbing

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink
PX4_MAIN_OFFBOARD, PX4_MAIN_AUTO, PX4_SUB_LOITER = 6, 4, 3


def mode_of(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def one(build: Path, out: Path, loss_t: float, swarmd: str, freeze_s: float) -> dict:
    work = out / f"loss_{loss_t:g}"
    work.mkdir(parents=True, exist_ok=True)
    truth = Truth()
    px4 = start_px4(build, work)
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=250)
    res: dict = {"com_of_loss_t_s": loss_t}
    fly = None
    try:
        time.sleep(8.0)
        gcs.wait_heartbeat(timeout=10)
        gcs.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_HEARTBEAT, 20000,
                                  0, 0, 0, 0, 0)
        cmd = [swarmd, "fly", "--connect", "udpin://127.0.0.1:14540", "--goto", "0,0,2", "--quiet",
               "--set-px4-params", f"COM_OBL_RC_ACT=5,COM_OF_LOSS_T={loss_t:g}", "--summary", str(work / "fly.json")]
        fly = subprocess.Popen(cmd, stdout=open(work / "fly.log", "w"), stderr=subprocess.STDOUT)  # noqa: SIM115
        t0 = time.monotonic()
        while time.monotonic() - t0 < 25.0:  # take-off and settle
            truth.poll()
            gcs.recv_match(blocking=False)
            time.sleep(0.02)
        alt0 = truth.samples[-1][1]
        fly.send_signal(signal.SIGSTOP)
        t_stop = time.monotonic()
        t_hold = None
        while time.monotonic() - t_stop < freeze_s:
            truth.poll()
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
            if m is not None and m.get_srcSystem() == 1 and t_hold is None and \
                    mode_of(m) == (PX4_MAIN_AUTO, PX4_SUB_LOITER):
                t_hold = time.monotonic()
        frozen = [s for s in truth.samples if t_stop <= s[0] <= t_stop + freeze_s]
        res["hover_alt_m"] = round(alt0, 3)
        res["failover_s"] = round(t_hold - t_stop, 3) if t_hold else None
        res["height_lost_m"] = round(alt0 - min(s[1] for s in frozen), 3) if frozen else None
        res["min_alt_frozen_m"] = round(min(s[1] for s in frozen), 3) if frozen else None
        fly.send_signal(signal.SIGCONT)
        time.sleep(3.0)
        fly.send_signal(signal.SIGINT)  # stop: swarmd must hand PX4 its Land (PX4 is in charge) and wait
        t_int = time.monotonic()
        while fly.poll() is None and time.monotonic() - t_int < 90.0:
            truth.poll()
            time.sleep(0.05)
        res["exit_code"] = fly.poll()
        if res["exit_code"] is None:
            fly.kill()
        summary = json.loads((work / "fly.json").read_text()) if (work / "fly.json").exists() else {}
        res["armed_at_exit"] = summary.get("armed_at_exit")
        res["phase_at_exit"] = summary.get("phase")
        res["retook_offboard"] = any("-> takeoff" in e["text"] or "-> flying" in e["text"]
                                     for e in summary.get("events", []) if e["t_s"] > 25.0 and e["kind"] == "phase")
        res["pass"] = (res["failover_s"] is not None and res["height_lost_m"] is not None
                       and res["height_lost_m"] < 0.5 and res["min_alt_frozen_m"] > 0.2 and res["exit_code"] == 0
                       and res["armed_at_exit"] is False and not res["retook_offboard"])
    finally:
        if fly is not None and fly.poll() is None:
            fly.send_signal(signal.SIGCONT)
            fly.kill()
        gcs.close()
        stop(px4)
        truth.close()
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--px4-build", required=True)
    p.add_argument("--out", default="runs/px4-freeze")
    p.add_argument("--loss-t", default="0.2,0.5", help="COM_OF_LOSS_T values (s); swarmd refuses > 0.5")
    p.add_argument("--freeze-s", type=float, default=5.0)
    p.add_argument("--swarmd", default=shutil.which("swarmd") or "swarmd")
    args = p.parse_args(argv)
    build = Path(args.px4_build).expanduser().resolve()
    if not (build / "bin" / "px4").exists():
        print(f"px4_freeze: no PX4 binary under {build}/bin (docs/px4.md)", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for t in args.loss_t.split(","):
        r = one(build, out, float(t), args.swarmd, args.freeze_s)
        print(json.dumps(r), flush=True)
        results.append(r)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    ok = all(r["pass"] for r in results)
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
