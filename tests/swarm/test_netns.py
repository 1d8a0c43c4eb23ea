"""swarmd launch --netns's namespaces (swarm/netns.py): the layout, and building and removing it for real."""

import socket
import subprocess
import sys

import pytest

from swarm import netns
from swarm.netns import NetnsError, NetnsLayout, pick_subnet, stale_namespaces


def test_layout_names_fit_linux_limits_and_addresses_are_on_one_subnet():
    lay = NetnsLayout(4194303, 17, tuple(range(1, 51)))  # the largest pid Linux hands out, 50 vehicles
    assert len(lay.bridge) <= 15 and all(len(lay.veth(v)) <= 15 for v in lay.vehicles)
    assert lay.bridge_addr == "10.231.17.1" and lay.addr(1) == "10.231.17.101" and lay.addr(50) == "10.231.17.150"
    assert len({lay.namespace(v) for v in lay.vehicles}) == 50
    assert lay.exec_prefix(3) == ["ip", "netns", "exec", "swarmd-4194303-3"]
    with pytest.raises(ValueError):
        NetnsLayout(1, 17, (200,))


def test_stale_namespaces_are_those_whose_launcher_is_gone_and_subnets_in_use_are_skipped():
    names = ["swarmd-100-1", "swarmd-100-2", "swarmd-200-1", "other-100-1", "swarmd-x-1"]
    assert stale_namespaces(names, alive=lambda pid: pid == 200) == ["swarmd-100-1", "swarmd-100-2"]
    assert pick_subnet(9, ["10.231.10.1/24", "192.168.1.2/24"]) == 11  # (9 + 0) % 254 + 1 = 10 is taken
    assert pick_subnet(9, ["not-an-address"]) == 10


def test_without_root_it_says_so_in_one_line(monkeypatch):
    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    with pytest.raises(NetnsError, match="needs root"):
        netns.create([1])


def test_build_cross_the_bridge_partition_and_remove():
    """Real namespaces: a daemon's namespace reaches the bridge (the simulator and launcher) and another
    vehicle's namespace over TCP; its link taken down cuts it off; after destroy nothing is left."""
    lay = netns.create([1, 2])
    try:
        assert netns.exists(lay) == [lay.namespace(1), lay.namespace(2)]
        srv = subprocess.Popen([*lay.exec_prefix(2), sys.executable, "-c",
                                "import socket,sys; s=socket.socket(); s.bind((sys.argv[1], 5599)); s.listen(); "
                                "print('up', flush=True); c, a = s.accept(); print(a[0], flush=True)", lay.addr(2)],
                               stdout=subprocess.PIPE, text=True)
        assert srv.stdout.readline().strip() == "up"
        probe = "import socket,sys; socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=2); print('ok')"
        r = subprocess.run([*lay.exec_prefix(1), sys.executable, "-c", probe, lay.addr(2), "5599"],
                           capture_output=True, text=True, timeout=20)
        assert r.stdout.strip() == "ok", r.stderr
        assert srv.communicate(timeout=10)[0].strip() == lay.addr(1)  # the peer saw vehicle 1's own address
        root = socket.socket()  # the root namespace's side (where the simulator and the launcher listen)
        root.bind((lay.bridge_addr, 0))
        root.listen(8)
        port = str(root.getsockname()[1])

        def reach_root() -> bool:
            r = subprocess.run([*lay.exec_prefix(1), sys.executable, "-c", probe, lay.bridge_addr, port],
                               capture_output=True, text=True, timeout=20)
            return r.stdout.strip() == "ok"

        assert reach_root()
        netns.set_link(lay, 1, False)
        assert not reach_root()  # partitioned
        netns.set_link(lay, 1, True)
        assert reach_root()
        root.close()
    finally:
        netns.destroy(lay)
    assert netns.exists(lay) == []
    links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    assert lay.bridge not in links and lay.veth(1) not in links
