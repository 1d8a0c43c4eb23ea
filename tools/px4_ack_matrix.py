"""Record real PX4's COMMAND_ACKs for the scripted matrix of sim/conformance.py, as the simulator's fixture.

Not part of CI (PX4's source is not on the package registries); docs/px4.md says how to build PX4.

    python tools/px4_ack_matrix.py --px4-build ~/PX4-Autopilot/build/px4_sitl_default \
        --out tests/sim/fixtures/px4-v1.16-ack-matrix.json

Starts a fresh PX4 instance 0 (SIH quadx, PX4's default parameters), talks to it over its offboard link
(PX4 sends to 127.0.0.1:14540 from 14580) and writes every step's ACK results with PX4's version.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from px4_conformance import start_px4, stop  # noqa: E402 - the same PX4 plumbing

from sim.conformance import SCRIPT, UdpAutopilot, run_script  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--px4-build", required=True, type=Path, help="PX4's build/px4_sitl_default folder")
    p.add_argument("--out", required=True, type=Path, help="the fixture to write (JSON)")
    p.add_argument("--boot-s", type=float, default=10.0, help="wait for PX4 and its EKF before the script")
    a = p.parse_args(argv)
    if not (a.px4_build / "bin" / "px4").exists():
        p.error(f"{a.px4_build}: no bin/px4 (build PX4 SITL first: docs/px4.md)")
    work = Path(tempfile.mkdtemp(prefix="px4-ack-"))
    px4 = start_px4(a.px4_build, work)
    ap = UdpAutopilot("127.0.0.1", 14540, 14580)
    try:
        if not ap.wait_heartbeat(60.0):
            print(f"no PX4 heartbeat on 14540 (log: {work / 'px4.log'})", file=sys.stderr)
            return 1
        time.sleep(a.boot_s)
        acks = run_script(ap)
    finally:
        ap.close()
        stop(px4)
    version = next((ln.strip() for ln in (work / "px4.log").read_text(errors="replace").splitlines()
                    if "ver_str" in ln or "PX4 git-hash" in ln or "v1.16" in ln), "")
    doc = {"autopilot": "PX4 v1.16.0 SITL, SIH quadx, default parameters", "px4_log_line": version,
           "recorded": time.strftime("%Y-%m-%d"), "script": [s.name for s in SCRIPT], "acks": acks}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(doc, indent=1) + "\n")
    for name, got in acks.items():
        print(f"{name:42s} {got['acks']} -> {got['state_after']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
