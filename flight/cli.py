"""``swarmd fly``: fly one vehicle to a point and hold, showing live state.

    swarmd fly --connect udpin://127.0.0.1:14540 --goto 4,0,2

Takes off to ``--alt`` (or the goto's ALT), flies to (N, E) in the swarm frame, holds.
Ctrl-C (or SIGTERM) lands under control and exits once HEARTBEAT shows the vehicle
disarmed (never before: flight/lifecycle.py). ``--land-after S`` lands S seconds after
reaching the goal, with the same guarantees; ``--summary FILE`` writes a JSON report at exit.
Neighbours for the ECBF come from the simulator's ground-truth feed (``--feed-port``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from flight import DEFAULT_QP_INTERFACE, QP_INTERFACES, check_rate_hz
from flight.safety import ESTIMATE_P99_M

log = logging.getLogger("swarmd.fly")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarmd fly", description=__doc__.split("\n\n")[0])
    p.add_argument("--connect", default="udpin://127.0.0.1:14540", help="udpin://H:P, udpout://H:P or serial://DEV?baud=")
    p.add_argument("--sysid", type=int, default=1, help="the vehicle's MAVLink system id")
    p.add_argument("--origin", default="0,0,0", help="the vehicle's EKF origin N,E[,D] in the swarm frame (m)")
    p.add_argument("--goto", default=None, help="N,E[,ALT] in the swarm frame; ALT above the takeoff point")
    p.add_argument("--alt", type=float, default=2.0, help="takeoff altitude above the takeoff point (m)")
    p.add_argument("--yaw-deg", type=float, default=0.0)
    p.add_argument("--output", choices=("attitude", "rates"), default=None, help="setpoint type (default: attitude)")
    p.add_argument("--rate-hz", type=float, default=100.0, help="control rate")
    p.add_argument("--nodes", type=int, default=None, help="NMPC shooting nodes over the 1.5 s horizon (default 15)")
    p.add_argument("--qp-interface", choices=QP_INTERFACES, default=DEFAULT_QP_INTERFACE,
                   help="riccati: QP data + swarmd's own Riccati IPM in one C call (default); direct: QP data + "
                        "hpipm in one C call; casadi: CasADi's conic('hpipm')")
    p.add_argument("--feed-port", type=int, default=0, help="UDP port of the simulator's ground-truth feed")
    p.add_argument("--land-after", type=float, default=None, help="land this many seconds after reaching the goal")
    p.add_argument("--timeout", type=float, default=600.0, help="land after this many seconds in the air")
    p.add_argument("--fence", default=None, help="geofence N0,E0,N1,E1 (m, swarm frame); default none")
    p.add_argument("--set-px4-params", default=None, metavar="swarm|NAME=VALUE,...",
                   help="PARAM_SET these on the vehicle and read them back before arming; 'swarm' = "
                        "COM_OBL_RC_ACT=5,COM_OF_LOSS_T=0.5, what a swarm without RC needs (docs/px4.md)")
    p.add_argument("--estimator", default="mocap", choices=sorted(ESTIMATE_P99_M),
                   help="the position estimate's error the barrier budgets (docs/flight.md#estimation): mocap "
                        "(a few cm) or px4-sih (PX4 EKF2 on GPS, 1.0 m p99)")
    p.add_argument("--mavlink-key", default=None, metavar="FILE",
                   help="sign the link with the vehicle's MAVLink 2 key in FILE, and take only signed frames from it")
    p.add_argument("--summary", default=None, help="write a JSON report here at exit")
    p.add_argument("--profile-ticks", action="store_true",
                   help="time every tick's stages on the CPU clock; the summary's tick_profile (flight/profile.py)")
    p.add_argument("--quiet", action="store_true", help="no live display")
    return p


def _fail(msg: str) -> int:
    print(f"swarmd fly: error: {msg}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from flight.io import LinkUrl, LinkUrlError
    from flight.link import parse_px4_params
    from flight.mavlink_io import read_signing_key
    from flight.runner import parse_point

    try:
        url = LinkUrl.parse(args.connect)
        args.px4_params = parse_px4_params(args.set_px4_params) if args.set_px4_params else ()
        args.signing_key = read_signing_key("", args.mavlink_key) if args.mavlink_key else ""
        origin = parse_point(args.origin, name="--origin")
        origin = origin + (0.0,) * (3 - len(origin))
        goto = parse_point(args.goto, name="--goto") if args.goto else None
        fence = None
        if args.fence:
            f = [float(v) for v in args.fence.split(",")]
            if len(f) != 4 or f[0] >= f[2] or f[1] >= f[3]:
                raise ValueError("--fence expects N0,E0,N1,E1 with N0 < N1 and E0 < E1")
            fence = f
        if not 1 <= args.sysid <= 250:
            raise ValueError("--sysid must be in [1, 250]")
        if not 0.5 <= args.alt <= 120:
            raise ValueError("--alt must be in [0.5, 120] m")
        check_rate_hz(args.rate_hz, "--rate-hz")
        if args.nodes is not None:
            from flight.nmpc import NmpcConfig  # its range, the one place it is written

            try:
                NmpcConfig(nodes=args.nodes)
            except ValueError as e:
                raise ValueError(f"--{str(e).removeprefix('nmpc.')}") from None
    except (LinkUrlError, ValueError) as e:
        return _fail(str(e))
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return asyncio.run(_fly(args, url, origin, goto, fence))
    except KeyboardInterrupt:
        return 130


async def _fly(args, url, origin, goto, fence) -> int:
    from flight.controller import ControllerConfig, FlightController
    from flight.lifecycle import FlightLifecycle, flight_report, run_lifecycle
    from flight.link import LinkConfig, Px4Link
    from flight.neighbours import TruthFeedReceiver
    from flight.nmpc import NmpcConfig
    from flight.runner import VehicleRunner
    from flight.safety import SafetyConfig
    from flight.vehicle import FlightSession, Phase

    kw = {"yaw_rad": math.radians(args.yaw_deg), "rate_hz": args.rate_hz,
          "safety": SafetyConfig.for_estimator(args.estimator)}
    kw["nmpc"] = NmpcConfig(nodes=args.nodes or NmpcConfig.nodes, qp_interface=args.qp_interface)
    if args.output:
        kw["output"] = args.output
    if fence:
        kw["fence_lo_ned_m"] = (fence[0], fence[1], -120.0)
        kw["fence_hi_ned_m"] = (fence[2], fence[3], 1e3)
    ctrl = FlightController(ControllerConfig(**kw))
    # state at the control rate: a faster stream only costs parsing here and sending in PX4
    link = Px4Link(LinkConfig(sysid=args.sysid, origin_ned_m=tuple(origin), odometry_hz=args.rate_hz,
                              set_params=args.px4_params, signing_key_hex=args.signing_key))
    session = FlightSession(link, ctrl)
    feed = None
    if args.feed_port:
        feed_transport, feed = await TruthFeedReceiver.open(args.sysid - 1, "127.0.0.1", args.feed_port)
    runner = VehicleRunner(url, session, neighbours=feed, rate_hz=args.rate_hz, profile=args.profile_ticks)
    life = FlightLifecycle(session, exit_when_landed=True)

    report = {"events": [], "reached_s": None, "takeoff_s": None, "goal_ned_m": None}
    t_start = time.monotonic()
    state = {"goto_sent_s": None, "reached_at": None, "last_print": 0.0, "airborne_at": None}
    goal = None

    def on_stop(reason: str) -> None:
        print(f"swarmd fly: landing ({reason}); exiting once the vehicle is disarmed", file=sys.stderr, flush=True)

    def land(now: float, why: str) -> None:
        if session.flying:
            log.info("landing: %s", why)
            runner.send(session.land(now))

    def on_tick(now: float) -> None:
        nonlocal goal
        for e in session.take_events():
            report["events"].append({"t_s": round(now - t_start, 3), "kind": e.kind, "text": e.text})
            if not args.quiet or e.kind not in ("phase",):
                log.info("%s: %s", e.kind, e.text)
        for t, text in life.events:
            report["events"].append({"t_s": round(t - t_start, 3), "kind": "lifecycle", "text": text})
        life.events.clear()
        ph = session.phase
        if ph is Phase.READY and state["airborne_at"] is None and not life.stopping:
            alt = goto[2] if goto and len(goto) == 3 else args.alt
            session.takeoff(now, alt)
            state["airborne_at"] = now
            state["cpu_airborne"] = (now, time.process_time())
        if ph is Phase.FLYING and goto is not None and state["goto_sent_s"] is None:
            ground = session.ground_z_ned_m or 0.0
            alt = goto[2] if len(goto) == 3 else args.alt
            goal = np.array([goto[0], goto[1], ground - alt])
            session.goto(now, goal)
            state["goto_sent_s"] = now
            report["goal_ned_m"] = goal.round(3).tolist()
            report["takeoff_s"] = round(now - t_start, 3)
        if goal is not None and state["reached_at"] is None and np.linalg.norm(link.state.pos_ned_m - goal) <= 0.2:
            state["reached_at"] = now
            report["reached_s"] = round(now - state["goto_sent_s"], 3)
        if args.land_after is not None and state["reached_at"] is not None and \
                now - state["reached_at"] >= args.land_after:
            land(now, f"--land-after {args.land_after:g} s")
        if state["airborne_at"] is not None and now - state["airborne_at"] > args.timeout:
            land(now, f"--timeout {args.timeout:g} s")
        if ph in (Phase.LANDED, Phase.PREFLIGHT_FAILED, Phase.ESTOP) and "cpu_airborne" in state \
                and "cpu_flying" not in state:
            t0, c0 = state["cpu_airborne"]
            state["cpu_flying"] = (now - t0, time.process_time() - c0)
        if not args.quiet and now - state["last_print"] >= 0.5:
            state["last_print"] = now
            st = link.state
            sp = session.last_setpoint
            err = session.position_error_m()
            stage = session.landing_stage
            print(f"[{now - t_start:7.2f}s] {(stage.value if stage else ph.value):<12} pos N {st.pos_ned_m[0]:7.2f} "
                  f"E {st.pos_ned_m[1]:7.2f} alt {-st.pos_ned_m[2]:6.2f}  err {err:5.2f} m  "
                  f"{(sp.rung.value if sp else '-'):<8} solve {(sp.solve_s * 1e3 if sp else 0):5.2f} ms "
                  f"missed {runner.stats.missed}{'  ARMED' if st.armed else ''}", flush=True)

    # SIGHUP too: a terminal that goes (an SSH session dropped) lands the vehicle rather than killing the process
    # mid-flight, which would leave the vehicle to PX4's offboard-loss failsafe
    await run_lifecycle(runner, life, on_tick=on_tick, on_stop=on_stop,
                        stop_signals=(signal.SIGINT, signal.SIGTERM, signal.SIGHUP))
    if feed is not None:
        feed_transport.close()
    report.update(flight_report(runner, life))
    report["final_pos_ned_m"] = link.state.pos_ned_m.round(3).tolist()
    report["d_hat_mps2"] = ctrl.observer.d_hat.round(3).tolist()
    report["ecbf"] = ctrl.ecbf.as_dict()
    wall = time.monotonic() - t_start
    report["cpu"] = {"process_s": round(time.process_time(), 3), "wall_s": round(wall, 3),
                     "core_pct": round(100.0 * time.process_time() / max(wall, 1e-9), 2)}
    if "cpu_flying" in state:  # takeoff to touchdown: the control loop's own cost, start-up excluded
        fw, fc = state["cpu_flying"]
        report["cpu"]["flying_core_pct"] = round(100.0 * fc / max(fw, 1e-9), 2)
    if args.summary:
        Path(args.summary).write_text(json.dumps(report, indent=2))
    if session.phase is Phase.PREFLIGHT_FAILED:
        print("swarmd fly: refusing to fly: " + "; ".join(session.preflight_problems), file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
