"""Is each ``--peer`` reachable? A TCP probe of every peer endpoint, on a thread, so a launcher that waits for
another host can say in one line which peer it cannot reach and why, instead of hovering blind.

Only ``tcp/HOST:PORT`` and ``tls/HOST:PORT`` endpoints are probed (Zenoh's other links have no cheap connect
test); the probe opens and closes a TCP connection, which the peer's Zenoh listener drops as an incomplete
handshake.
"""

from __future__ import annotations

import socket
import threading
import time

PROBE_PERIOD_S = 2.0
PROBE_TIMEOUT_S = 1.0


def parse_tcp(ep: str) -> tuple[str, int] | None:
    """``tcp/10.0.0.1:7447``, ``tls/10.0.0.1:7447`` or ``tcp/[::1]:7447`` to (host, port); None for anything
    else (TLS runs over TCP: the same connect test)."""
    if not ep.startswith(("tcp/", "tls/")):
        return None
    host, _, port = ep[4:].rpartition(":")
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        return None


class PeerProbe:
    """Probes each peer every PROBE_PERIOD_S until it answers once; ``news()`` gives the lines worth printing."""

    def __init__(self, endpoints, *, connect=socket.create_connection, clock=time.monotonic) -> None:
        self._eps = list(endpoints)
        self._connect, self._clock = connect, clock
        self._state: dict[str, str] = {ep: "not probed yet" for ep in self._eps}  # "reachable" or why not
        self._said: dict[str, str] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, name="peer-probe", daemon=True) if self._eps else None
        if self._t:
            self._t.start()

    def probe_once(self) -> None:
        for ep in self._eps:
            if self._state[ep] == "reachable":
                continue
            hp = parse_tcp(ep)
            if hp is None:
                why = "not probed (only tcp/ and tls/ endpoints are)"
            else:
                try:
                    self._connect(hp, timeout=PROBE_TIMEOUT_S).close()
                    why = "reachable"
                except OSError as e:
                    why = f"unreachable ({e.strerror or e.__class__.__name__})"
            with self._lock:
                self._state[ep] = why

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.probe_once()
            if all(v == "reachable" or v.startswith("not probed (") for v in self._state.values()):
                return
            self._stop.wait(PROBE_PERIOD_S)

    def news(self) -> list[str]:
        """One line per peer whose state changed since the last call (first unreachable, then reachable)."""
        out = []
        with self._lock:
            for ep, st in self._state.items():
                if st != self._said.get(ep) and st != "not probed yet":
                    self._said[ep] = st
                    out.append(f"peer {ep}: {st}")
        return out

    def why_missing(self) -> str:
        """What to add to an end reason naming missing vehicles: the peers that were never reached."""
        with self._lock:
            bad = [f"peer {ep} {st}" for ep, st in self._state.items() if st.startswith("unreachable")]
        return ("; " + "; ".join(bad)) if bad else ""

    def report(self) -> dict[str, str]:
        with self._lock:
            return dict(self._state)

    def close(self) -> None:
        self._stop.set()
        if self._t:
            self._t.join(timeout=PROBE_TIMEOUT_S + 1.0)
