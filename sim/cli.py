"""``swarmd sim``: run the built-in PX4-like simulator, or its takeoff-hover-land demo."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import signal
import sys
import time
from pathlib import Path

from agent.configtree import ConfigError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarmd sim", description=__doc__)
    sub = p.add_subparsers(dest="action", required=True)
    for name, helptext in (("run", "serve N simulated PX4 vehicles over MAVLink/UDP until Ctrl-C"),
                           ("demo", "fly N vehicles through takeoff, hover and landing over MAVLink")):
        s = sub.add_parser(name, help=helptext)
        s.add_argument("--config", help="TOML file with a [sim] table")
        s.add_argument("--vehicles", "-n", type=int, help="number of vehicles (default 4)")
        s.add_argument("--speed", type=float, help="pacing factor, for demos and viewing only (default 1)")
        s.add_argument("--failsafe", choices=["px4-default", "hold", "land"],
                       help="offboard-loss action at start (COM_OBL_RC_ACT; default PX4's 0, which swarmd refuses)")
        s.add_argument("--realism", action=argparse.BooleanOptionalAction, default=None,
                       help="noise, latency, gusts and battery drain (default on)")
        s.add_argument("--wind", type=float, nargs=3, metavar=("N", "E", "D"), help="mean wind, m/s NED")
        s.add_argument("--bind-base", type=int, help="vehicle i listens on BIND_BASE + i (default 14580)")
        s.add_argument("--send-base", type=int, help="vehicle i sends to SEND_BASE + i (default 14540)")
        s.add_argument("--feed-base", type=int, help="ground-truth feed to FEED_BASE + i (default 14700)")
        s.add_argument("--feed-age", type=float, help="added age of the ground-truth feed, s")
        s.add_argument("--out", help="run folder (default ./runs/<timestamp>-sim)")
        s.add_argument("--duration", type=float, help="stop after this many simulated seconds")
        s.add_argument("--quiet", action="store_true", help="no live status lines")
        s.add_argument("--truth-connect", action="append", metavar="ENDPOINT",
                       help="publish ground truth on Zenoh through this endpoint (repeatable), e.g. tcp/127.0.0.1:7447")
        s.add_argument("--truth-swarm", default="default", help="swarm namespace of the ground-truth key")
        s.add_argument("--truth-hz", type=float, default=20.0)
        s.add_argument("--truth-tls", nargs=3, metavar=("CA", "CERT", "KEY"),
                       help="the swarm's TLS for the ground-truth session: CA certificate, and the simulator's "
                            "certificate and key (swarmd keys issue --sim)")
        s.add_argument("--truth-id", type=int, default=0, help="first vehicle id of this simulator (multi-host)")
        if name == "demo":
            s.add_argument("--alt", type=float, default=2.5, help="hover altitude, m (default 2.5)")
            s.add_argument("--hover", type=float, default=5.0, help="hover time, s (default 5)")
    return p


def _config(args):
    from sim.config import load_sim_config

    return load_sim_config(
        args.config,
        vehicles=args.vehicles, speed=args.speed, failsafe_action=args.failsafe,
        bind_base_port=args.bind_base, send_base_port=args.send_base,
        **{"realism.enabled": args.realism, "feed.base_port": args.feed_base, "feed.added_age_s": args.feed_age,
           "realism.wind_mean_ned_mps": list(args.wind) if args.wind else None},
    )


def _status_printer(quiet: bool):
    def status(srv) -> None:
        if quiet:
            return
        w = srv.world
        armed = sum(c.armed for c in w.commanders)
        air = int((~w.truth.on_ground).sum())
        sep = w.separation.min_distance_m
        print(f"t = {w.now_s:6.1f} s  armed {armed}/{w.n}  airborne {air}  "
              f"min separation {sep:6.2f} m  bad input {sum(w.bad_input_counts().values())}", flush=True)
    return status


async def _serve(args, cfg, out: Path) -> tuple[int, dict]:
    from sim.server import SimServer

    server = SimServer(cfg, log_dir=out)
    await server.open()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    truth_task = None
    if getattr(args, "truth_connect", None):
        truth_task = asyncio.create_task(_publish_truth(server, args))
    print(f"swarmd sim: {cfg.vehicles} vehicle(s); vehicle i listens on udp://{cfg.host}:{cfg.bind_base_port}+i, "
          f"sends to {cfg.send_base_port}+i; sysid i+1; run folder {out}", flush=True)
    rc = 0
    try:
        if args.action == "demo":
            from sim.demo import run_demo

            ok, report = await run_demo(server, alt_m=args.alt, hover_s=args.hover,
                                        print_fn=(lambda *a: None) if args.quiet else print)
            rc = 0 if ok else 1
            print("demo: " + ("all vehicles took off, hovered, landed and disarmed" if ok else
                              "FAILED: " + json.dumps(report["vehicles"])))
        else:
            await server.run(duration_s=args.duration, stop=stop, on_status=_status_printer(args.quiet))
    finally:
        if truth_task is not None:
            truth_task.cancel()
        summary = server.finish()
    return rc, summary


async def _publish_truth(server, args) -> None:
    """Ground truth (all vehicles, swarm frame) on ``swarmd/<swarm>/truth/<first id>``, so a launcher
    or another host can follow the swarm and measure separation across simulators."""
    import numpy as np

    from flight.neighbours import encode_truth_feed
    from transport import keys
    from transport.backend import SessionConfig, open_backend
    from transport.pki import TlsFiles, session_security

    tls, acl = session_security(TlsFiles(*args.truth_tls) if args.truth_tls else None, args.truth_swarm, "sim")
    bus = open_backend(SessionConfig(connect=tuple(args.truth_connect), lease_ms=1000, tls=tls, acl_json=acl))
    key = keys.key(args.truth_swarm, "truth", args.truth_id)
    period = 1.0 / max(1.0, min(args.truth_hz, 200.0))
    try:
        while True:
            w = server.world
            t = w.truth
            bus.publish(key, encode_truth_feed(w.now_s, args.truth_id + np.arange(w.n), t.pos_ned_m, t.vel_ned_mps))
            await asyncio.sleep(period)
    finally:
        bus.close()


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        cfg = _config(args)
    except ConfigError as e:
        print(f"swarmd sim: config error: {e}", file=sys.stderr)
        return 2
    if getattr(args, "truth_tls", None):
        from transport.pki import PkiError, TlsFiles, session_security

        try:
            session_security(TlsFiles(*args.truth_tls), args.truth_swarm, "sim")
        except PkiError as e:
            print(f"swarmd sim: --truth-tls: {e}", file=sys.stderr)
            return 2
    out = Path(args.out) if args.out else Path("runs") / (time.strftime("%Y%m%d-%H%M%S") + "-sim")
    try:
        rc, summary = asyncio.run(_serve(args, cfg, out))
    except OSError as e:
        print(f"swarmd sim: {e}", file=sys.stderr)
        return 1
    sep = summary["separation"]
    print(f"summary: {summary['sim_time_s']:.1f} s simulated, min separation "
          f"{sep['min_distance_m'] if sep['min_distance_m'] is not None else float('nan'):.2f} m, "
          f"{sep['violation_steps']} violation step(s) below {sep['threshold_m']} m, "
          f"bad input {summary['bad_input'] or 'none'}; written to {out}/summary.json")
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
