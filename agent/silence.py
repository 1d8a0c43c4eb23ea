"""When silent neighbours make a vehicle stop, sans-I/O (docs/design.md §9).

A neighbour whose beacons stop is predicted as PX4 flies a vehicle whose companion is gone: its last
setpoint for the offboard-loss failover, then Hold braking it to a stop, with a radius capped at its
wander (flight.controller.neighbour_slots). That prediction is right for a dead or frozen daemon. It is
wrong for a live one that only the network hides: a partition, or a link between two vehicles that
loses bursts. That vehicle flies on, and predicts *us* stopped.

The contract that makes the prediction true for live vehicles too: a flying vehicle stops, and holds
until it hears them again, when

- more than half of the neighbours it knows (not down) went silent at once: it may be the one cut
  off. Across any cut of n vehicles into sides of a and b, a vehicle on the side of a loses b of
  n - 1; with a <= b, b >= n / 2 > (n - 1) / 2, so the smaller side (both, for equal halves) stops,
  and the larger side's prediction of it, stopped, is right;
- a neighbour is silent here but a neighbour it does hear says, in its beacon, that it hears that one
  (``heard``): the silent one is alive and connected, so the link between us is what failed, and it
  follows the same rule about us. The rule waits ``GOSSIP_MARGIN_S`` beyond the silence threshold so
  that a dead vehicle has dropped out of every fresh beacon's ``heard`` first.

A single dead, frozen or isolated vehicle stops nobody: the others fly around it and cover what they
can (the isolated one stops itself by the first rule). What it costs: every vehicle on the smaller
side of a partition, and both ends of a broken link, hover until the network heals.
"""

from __future__ import annotations

from flight.neighbours import NeighbourMode, NeighbourState

GOSSIP_MARGIN_S = 0.2  # beyond the silence threshold before a hearer's word counts (a dead one has left 'heard')


def fresh_ids(received_s: dict[int, float], now_sw_s: float, stale_s: float) -> set[int]:
    """The neighbours whose newest beacon arrived within ``stale_s`` (what this vehicle's beacon says it hears).
    Arrival, not the beacon's stamp: a neighbour behind a slow link is late (its margins grow with the age),
    not silent."""
    return {v for v, t in received_s.items() if now_sw_s - t <= stale_s}


def silence_hold(latest: dict[int, NeighbourState], received_s: dict[int, float], heard_by, now_sw_s: float,
                 stale_s: float) -> str | None:
    """Why this vehicle must stop and hold now, or None. ``received_s``: when each neighbour's newest beacon
    arrived; ``heard_by(vid)``: the ids that neighbour's newest beacon says it hears."""
    known = {v for v, s in latest.items() if s.mode is not NeighbourMode.DOWN}
    rx = {v: received_s.get(v, latest[v].stamp_s) for v in known}
    fresh = fresh_ids(rx, now_sw_s, stale_s)
    silent = sorted(known - fresh)
    if not silent:
        return None
    if 2 * len(silent) > len(known):
        return (f"{len(silent)} of {len(known)} neighbours silent ({', '.join(map(str, silent))}): this vehicle "
                "may be the one cut off")
    for j in silent:
        if now_sw_s - rx[j] <= stale_s + GOSSIP_MARGIN_S:
            continue
        hearers = sorted(c for c in fresh if j in heard_by(c))
        if hearers:
            return (f"vehicle {j} silent here but heard by {', '.join(map(str, hearers))}: the link between us is "
                    "down, not its daemon")
    return None
