"""``swarmd mission`` and ``swarmd command``: talk to a running swarm over Zenoh.

``swarmd mission --task circle --agents 10 --peer tcp/127.0.0.1:7447`` publishes the
mission once a second until every expected daemon's status shows it (the daemons re-publish
it, so one that joins later gets it too). ``swarmd command land [--target ID]`` sends
``hold``, ``land`` or ``estop`` (to every vehicle by default) and waits for the
acknowledgements in the daemons' status. ``swarmd status`` listens for a few seconds and prints one line
per daemon heard (phase, neighbours, clock bound, mission, the mission's vehicles it has not heard), then
the vehicles of ``--expect`` that nobody heard: the check that a multi-host swarm has joined.
"""

from __future__ import annotations

import argparse
import sys
import time


def _session(args):
    from transport.backend import SessionConfig, open_backend
    from transport.pki import TlsFiles, session_security

    if not (args.peer or args.listen or args.scout):
        raise ValueError("give --peer ENDPOINT (a daemon's or a router's), --listen, or --scout")
    tls, acl = None, ""
    given = [args.tls_ca, args.tls_cert, args.tls_key]
    if any(given):
        if not all(given):
            raise ValueError("--tls-ca, --tls-cert and --tls-key: give all three (the swarm's TLS) or none")
        # PkiError (a ValueError): one line naming the file; this process accepts the vehicles' own streams
        tls, acl = session_security(TlsFiles(*given), args.swarm, "operator")
    return open_backend(SessionConfig(listen=tuple(args.listen), connect=tuple(args.peer),
                                      multicast_scouting=args.scout, lease_ms=1000, tls=tls, acl_json=acl))


def _signer(args):
    """The operator's signer from ``--key`` (None: unsigned, for a swarm without [security] operator_keys)."""
    if not getattr(args, "key", ""):
        return None
    from transport.signing import Signer

    return Signer.from_file(args.key)


def _common(p: argparse.ArgumentParser, *, signs: bool = True) -> None:
    p.add_argument("--swarm", default="default")
    if signs:
        p.add_argument("--key", default="", help="the operator's private key (swarmd keys operator): signs what "
                                                 "is sent")
    p.add_argument("--peer", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--scout", action="store_true", help="find the swarm by multicast scouting")
    p.add_argument("--tls-ca", default="", help="the swarm's CA certificate (swarmd keys init), for a swarm on TLS")
    p.add_argument("--tls-cert", default="", help="this operator's certificate (swarmd keys issue --operator)")
    p.add_argument("--tls-key", default="", help="this operator's TLS private key")
    p.add_argument("--wait", type=float, default=10.0, help="seconds to wait for acknowledgements")


def _statuses(sub) -> dict[int, dict]:
    from transport import keys
    from transport.wire import Status, WireError, decode

    out = {}
    for key, payload in sub.drain():
        try:
            st = decode(payload, expected=Status, key_id=keys.parse(key)[2])
        except (WireError, ValueError):
            continue
        out[st.vehicle_id] = st.info
    return out


def _publish_until_acked(bus, args, key: str, payload, acked_by, done) -> set[int]:
    """Publish ``payload()`` on ``key`` every 0.5 s for up to ``--wait`` s and collect the daemons whose status
    ``acked_by`` accepts, until ``done(acked, quiet_s)`` (quiet_s: seconds since the last new daemon answered,
    infinite before the first). Closes ``bus``. Returns the daemons that answered."""
    from transport import keys

    sub = bus.subscribe(keys.all_of(args.swarm, "status"), capacity=4096)
    acked: set[int] = set()
    last_new = None
    end = time.monotonic() + args.wait
    try:
        while time.monotonic() < end:
            bus.publish(key, payload(), realtime=True)
            t_next = time.monotonic() + 0.5
            while time.monotonic() < t_next:
                for i, s in _statuses(sub).items():
                    if i not in acked and acked_by(s):
                        acked.add(i)
                        last_new = time.monotonic()
                time.sleep(0.05)
            quiet_s = time.monotonic() - last_new if last_new is not None else float("inf")
            if acked and done(acked, quiet_s):
                break
    finally:
        sub.close()
        bus.close()
    return acked


def mission_main(argv: list[str]) -> int:
    from agent.mission import TASKS, MissionError, parse_task_params, parse_vehicles, plan_from_task, task_help
    from transport import keys
    from transport.wire import encode

    p = argparse.ArgumentParser(prog="swarmd mission", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True, choices=list(TASKS), help=task_help())
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="a task parameter, VALUE as JSON (e.g. radius_m=6, 'center_ne_m=[0, 0]'); repeatable")
    p.add_argument("--agents", type=int, required=True, help="swarm size (goals for circle and zone)")
    p.add_argument("--goals-file", default="")
    p.add_argument("--time-limit", type=float, default=60.0)
    p.add_argument("--altitude", type=float, default=2.0)
    p.add_argument("--id", default="", help="mission id (default: m-<unix time>)")
    p.add_argument("--vehicles", default="", metavar="IDS",
                   help="the vehicle ids that fly it, e.g. 1-10 or 1,2,5: a daemon airborne that never hears one "
                        "of them lands after its join timeout (default: membership not checked)")
    _common(p)
    args = p.parse_args(argv)
    try:
        kw = parse_task_params(args.param, args.task)
        if args.task == "file" and args.goals_file:
            kw["path"] = args.goals_file
        plan = plan_from_task(args.task, args.agents, altitude_m=args.altitude, time_limit_s=args.time_limit,
                              mission_id=args.id or f"m-{int(time.time())}",
                              vehicles=parse_vehicles(args.vehicles, "--vehicles"), **kw)
        signer = _signer(args)
        bus = _session(args)
    except (MissionError, ValueError, OSError) as e:
        print(f"swarmd mission: {e}", file=sys.stderr)
        return 2
    sub = bus.subscribe(keys.all_of(args.swarm, "status"), capacity=4096)
    # sequence numbers must grow across invocations (a signed swarm refuses one not above the last it took)
    rec = plan.to_wire(int(time.time() * 1000), time.time())
    if signer is not None:
        rec = signer.sign(rec)
    seen: dict[int, dict] = {}
    end = time.monotonic() + args.wait
    try:
        while time.monotonic() < end:
            bus.publish(keys.key(args.swarm, "mission", 0), encode(rec))
            t_next = time.monotonic() + 1.0
            while time.monotonic() < t_next:
                seen.update(_statuses(sub))
                time.sleep(0.05)
            have = sorted(i for i, s in seen.items() if s.get("mission") == plan.mission_id)
            print(f"swarmd mission: {plan.mission_id}: {len(have)}/{args.agents} daemons have it {have}", flush=True)
            if len(have) >= args.agents:
                return 0
    finally:
        sub.close()
        bus.close()
    print(f"swarmd mission: only {len(have)} of {args.agents} daemons acknowledged within {args.wait:g} s",
          file=sys.stderr)
    return 1


def command_main(argv: list[str]) -> int:
    from transport import keys
    from transport.wire import COMMANDS, Command, encode

    p = argparse.ArgumentParser(
        prog="swarmd command", description="send hold, land or estop to a running swarm; or clear a vehicle that is "
        "known to be down (on the ground, or out of the area), so that the others stop avoiding it; or push a deny "
        "list (deny-list --list revoked.json) to every daemon")
    p.add_argument("command", choices=(*COMMANDS, DENY_LIST))
    p.add_argument("--target", type=int, default=-1,
                   help="vehicle id (default: every vehicle); for clear, the vehicle that is down (required)")
    p.add_argument("--list", default="", metavar="FILE",
                   help="for deny-list: the signed list to push (swarmd keys revoke writes it: PKI/revoked.json)")
    _common(p)
    args = p.parse_args(argv)
    if args.command == DENY_LIST:
        return _push_deny_list(args)
    if args.command == "clear" and args.target < 1:
        print("swarmd command: clear needs --target, the id of the vehicle that is down", file=sys.stderr)
        return 2
    try:
        signer = _signer(args)
        bus = _session(args)
    except (ValueError, OSError) as e:
        print(f"swarmd command: {e}", file=sys.stderr)
        return 2
    seq = int(time.time() * 1000)  # daemons ignore repeats of a sequence number they have seen
    who = signer.name if signer else "cli"
    addressed_all = args.target == -1 or args.command == "clear"  # a clear is heard by every daemon

    def payload() -> bytes:  # stamped afresh at every send
        cmd = Command(args.target, seq, time.time(), args.command, "cli")
        return encode(signer.sign(cmd) if signer else cmd)

    acked = _publish_until_acked(
        bus, args, keys.key(args.swarm, "cmd", 0), payload,
        lambda s: s.get("last_command", "").startswith(f"{args.command} from {who}"),
        lambda acked, quiet_s: quiet_s > 1.5 if addressed_all else args.target in acked)
    print(f"swarmd command: {args.command} acknowledged by {sorted(acked) or 'nobody'}")
    return 0 if acked else 1


DENY_LIST = "deny-list"


def _push_deny_list(args) -> int:
    """Publish a signed deny list (the file's bytes: it carries its operator's signature) until every daemon
    that answers shows it taken, then report them. Daemons check it as they check their file, write it over their
    ``[security] revoked`` file and restart their session with it (docs/security.md#pushed)."""
    from pathlib import Path

    from transport import keys, revocation

    try:
        if not args.list:
            raise ValueError("deny-list needs --list FILE (the signed list: swarmd keys revoke writes it)")
        try:
            text = Path(args.list).read_text()
        except OSError as e:
            raise ValueError(f"{args.list}: {e.strerror or e}") from None
        dl = revocation.parse(text, args.list)  # its signature is each daemon's to check, against its own keys
        if dl.swarm != args.swarm:
            raise ValueError(f"{args.list}: a deny list of swarm {dl.swarm!r}, not --swarm {args.swarm!r}")
        bus = _session(args)
    except ValueError as e:
        print(f"swarmd command: {e}", file=sys.stderr)
        return 2
    ack = f"deny-list {dl.seq} from {dl.operator}"
    acked = _publish_until_acked(bus, args, keys.key(args.swarm, "revoked", 0), lambda: text.encode(),
                                 lambda s: s.get("last_command", "") == ack, lambda _acked, quiet_s: quiet_s > 1.5)
    print(f"swarmd command: deny list {dl.seq} (revoking {', '.join(dl.names) or 'nobody'}) taken by "
          f"{sorted(acked) or 'nobody'}")
    return 0 if acked else 1


def status_main(argv: list[str]) -> int:
    from agent.mission import MissionError, parse_vehicles
    from transport import keys

    p = argparse.ArgumentParser(prog="swarmd status", description="the daemons of a running swarm, one line each")
    p.add_argument("--expect", default="", metavar="IDS", help="vehicle ids that should answer, e.g. 1-10")
    _common(p, signs=False)
    p.set_defaults(wait=3.0)  # statuses come at 2 Hz: a few seconds hears every daemon
    args = p.parse_args(argv)
    try:
        expect = parse_vehicles(args.expect, "--expect")
        bus = _session(args)
    except (MissionError, ValueError, OSError) as e:
        print(f"swarmd status: {e}", file=sys.stderr)
        return 2
    sub = bus.subscribe(keys.all_of(args.swarm, "status"), capacity=4096)
    seen: dict[int, dict] = {}
    end = time.monotonic() + args.wait
    try:
        while time.monotonic() < end:
            seen.update(_statuses(sub))
            time.sleep(0.05)
    finally:
        sub.close()
        bus.close()
    for vid in sorted(seen):
        s = seen[vid]
        print(f"vehicle {vid}: {s.get('phase', '?')}, {s.get('neighbours', '?')} neighbours, clock bound "
              f"{s.get('clock_bound_ms', '?')} ms, mission {s.get('mission') or '-'}"
              + (f", not heard: {s['missing']}" if s.get("missing") else "")
              + (f", refused: {s['refusal']}" if s.get("refusal") else ""))
    silent = [v for v in expect if v not in seen]
    if silent:
        print(f"swarmd status: no status from vehicles {','.join(map(str, silent))} in {args.wait:g} s")
    if not seen:
        print(f"swarmd status: no daemon of swarm {args.swarm!r} answered in {args.wait:g} s", file=sys.stderr)
    return 0 if seen and not silent else 1
