"""``swarmd launch --netns``: every vehicle's daemon in its own Linux network namespace on one bridge.

The layout (names, addresses) is computed here without touching the system (:class:`NetnsLayout`); the
thin adapter below it runs ``ip`` to build and remove it. The simulator and the launcher stay in the root
namespace on the bridge's address, so one simulator still checks ground-truth separation for the whole
swarm at every physics step, while MAVLink (UDP) and Zenoh (TCP) between the simulator, the launcher and
each daemon cross the bridge like a field network. Taking a vehicle's link down is a real partition.

Names carry the launcher's pid, so a later ``--netns`` run removes what a killed launcher left behind.
"""

from __future__ import annotations

import ipaddress
import os
import re
import subprocess
from dataclasses import dataclass

PREFIX = "swarmd"  # namespaces: swarmd-<pid>-<vehicle id>
SUBNET_BASE = "10.231"  # 10.231.<k>.0/24: the bridge is .1, vehicle v is .(100 + v)
HOST_OFFSET = 100


class NetnsError(RuntimeError):
    """A namespace layout that cannot be built here; the message says why in one line."""


@dataclass(frozen=True)
class NetnsLayout:
    pid: int
    subnet: int  # the third octet
    vehicles: tuple[int, ...]

    def __post_init__(self) -> None:
        if not 0 <= self.subnet <= 255:
            raise ValueError("netns subnet octet must be in [0, 255]")
        if not self.vehicles or not all(1 <= v <= 255 - HOST_OFFSET - 1 for v in self.vehicles):
            raise ValueError(f"netns: vehicle ids must be in 1..{255 - HOST_OFFSET - 1}")

    @property
    def bridge(self) -> str:
        return f"swbr{self.pid}"  # interface names: at most 15 characters

    @property
    def bridge_addr(self) -> str:
        return f"{SUBNET_BASE}.{self.subnet}.1"

    def namespace(self, vid: int) -> str:
        return f"{PREFIX}-{self.pid}-{vid}"

    def veth(self, vid: int) -> str:
        """The root namespace's end of vehicle ``vid``'s link (its other end is ``eth0`` inside)."""
        return f"swv{self.pid}-{vid}"

    def addr(self, vid: int) -> str:
        return f"{SUBNET_BASE}.{self.subnet}.{HOST_OFFSET + vid}"

    def exec_prefix(self, vid: int) -> list[str]:
        return ["ip", "netns", "exec", self.namespace(vid)]

    def create_commands(self) -> list[list[str]]:
        b = self.bridge
        cmds = [["ip", "link", "add", b, "type", "bridge"], ["ip", "addr", "add", f"{self.bridge_addr}/24", "dev", b],
                ["ip", "link", "set", b, "up"]]
        for v in self.vehicles:
            ns, veth = self.namespace(v), self.veth(v)
            cmds += [["ip", "netns", "add", ns],
                     ["ip", "link", "add", veth, "type", "veth", "peer", "name", "eth0", "netns", ns],
                     ["ip", "link", "set", veth, "master", b], ["ip", "link", "set", veth, "up"],
                     ["ip", "-n", ns, "addr", "add", f"{self.addr(v)}/24", "dev", "eth0"],
                     ["ip", "-n", ns, "link", "set", "eth0", "up"], ["ip", "-n", ns, "link", "set", "lo", "up"],
                     # a route for everything else (multicast scouting included) through the bridge
                     ["ip", "-n", ns, "route", "add", "default", "via", self.bridge_addr]]
        return cmds

    def delete_commands(self) -> list[list[str]]:
        return [["ip", "netns", "del", self.namespace(v)] for v in self.vehicles] + [["ip", "link", "del", self.bridge]]


def stale_namespaces(names: list[str], alive) -> list[str]:
    """swarmd namespaces whose launcher (the pid in the name) is gone."""
    out = []
    for name in names:
        m = re.fullmatch(rf"{PREFIX}-(\d+)-\d+", name)
        if m and not alive(int(m.group(1))):
            out.append(name)
    return out


def pick_subnet(pid: int, used_addrs: list[str]) -> int:
    """A 10.231.k.0/24 no interface here has an address in, starting from the pid's."""
    used = set()
    for a in used_addrs:
        try:
            ip = ipaddress.ip_interface(a).ip
        except ValueError:
            continue
        parts = str(ip).split(".")
        if len(parts) == 4 and ".".join(parts[:2]) == SUBNET_BASE:
            used.add(int(parts[2]))
    for k in range(256):
        cand = (pid + k) % 254 + 1
        if cand not in used:
            return cand
    raise NetnsError(f"netns: every {SUBNET_BASE}.k.0/24 subnet is in use")


# --- the adapter: ip(8) -------------------------------------------------------------------------
def _run(cmd: list[str], check: bool = True) -> subprocess.CompletedProcess:
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=20)
    except FileNotFoundError:
        raise NetnsError("--netns needs the ip command (iproute2)") from None
    if check and r.returncode != 0:
        raise NetnsError(f"{' '.join(cmd)}: {r.stderr.strip() or 'failed'}")
    return r


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale() -> list[str]:
    """Remove the namespaces (and bridges) that killed launchers left; returns the namespaces removed."""
    r = _run(["ip", "netns", "list"], check=False)
    names = [line.split()[0] for line in r.stdout.splitlines() if line.strip()]
    gone = stale_namespaces(names, _alive)
    pids = set()
    for ns in gone:
        _run(["ip", "netns", "del", ns], check=False)
        pids.add(ns.split("-")[1])
    for pid in pids:
        _run(["ip", "link", "del", f"swbr{pid}"], check=False)
    return gone


def create(vehicles: list[int]) -> NetnsLayout:
    """Build the layout for this launcher; on any failure remove what was built and raise NetnsError."""
    if os.geteuid() != 0:
        raise NetnsError("--netns needs root (it creates network namespaces): run swarmd launch --netns as root")
    remove_stale()
    addrs = _run(["ip", "-o", "-4", "addr", "show"], check=False).stdout.split()
    layout = NetnsLayout(os.getpid(), pick_subnet(os.getpid(), [a for a in addrs if "/" in a]), tuple(vehicles))
    try:
        for cmd in layout.create_commands():
            _run(cmd)
    except NetnsError:
        destroy(layout)
        raise
    return layout


def destroy(layout: NetnsLayout) -> None:
    for cmd in layout.delete_commands():
        _run(cmd, check=False)


def set_link(layout: NetnsLayout, vid: int, up: bool) -> None:
    """Take vehicle ``vid``'s link down (a partition: MAVLink and Zenoh both lost) or bring it back.

    On the way back the namespace's neighbour (ARP) table is flushed: address resolutions that failed
    during the partition otherwise stay FAILED for a while, and the kernel answers a fresh connect with
    "no route to host" for up to a second after the link is up (seen in CI)."""
    _run(["ip", "link", "set", layout.veth(vid), "up" if up else "down"])
    if up:
        _run(["ip", "-n", layout.namespace(vid), "neigh", "flush", "dev", "eth0"], check=False)


def cut_route(layout: NetnsLayout, vid: int | None, to_addr: str, cut: bool) -> None:
    """Blackhole (or restore) ``to_addr`` as seen from vehicle ``vid``'s namespace (None: the root namespace,
    where the simulator and the launcher are). Packets to it vanish, as beyond radio range; the links to
    everyone else stay up. A cut both ways, in both namespaces, is a partition between two hosts of one
    bridge (Zenoh peers do not relay for others, so a third peer does not bridge it)."""
    where = ["ip"] if vid is None else ["ip", "-n", layout.namespace(vid)]
    if cut:
        _run([*where, "route", "replace", "blackhole", f"{to_addr}/32"])
    else:
        _run([*where, "route", "del", "blackhole", f"{to_addr}/32"], check=False)
        _run([*where, "neigh", "flush", "dev", layout.bridge if vid is None else "eth0"], check=False)


def exists(layout: NetnsLayout) -> list[str]:
    """The namespaces of ``layout`` that exist now (tests: nothing is left after a run)."""
    r = _run(["ip", "netns", "list"], check=False)
    names = {line.split()[0] for line in r.stdout.splitlines() if line.strip()}
    return [layout.namespace(v) for v in layout.vehicles if layout.namespace(v) in names]
