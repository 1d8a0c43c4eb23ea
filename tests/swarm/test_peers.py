"""The launcher's peer probe (swarm/peers.py) against real sockets on loopback."""

import socket

from swarm.peers import PeerProbe, parse_tcp


def test_parse_tcp_endpoints():
    assert parse_tcp("tcp/10.0.0.1:7447") == ("10.0.0.1", 7447)
    assert parse_tcp("tcp/[::1]:7447") == ("::1", 7447)
    assert parse_tcp("tls/10.0.0.1:7447") == ("10.0.0.1", 7447)  # TLS runs over TCP
    assert parse_tcp("udp/10.0.0.1:7447") is None and parse_tcp("tcp/host") is None


def test_a_listening_peer_is_reachable_and_a_closed_port_is_named_unreachable_once():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    closed = socket.socket()
    closed.bind(("127.0.0.1", 0))  # bound, not listening: connections are refused
    up, down = f"tcp/127.0.0.1:{srv.getsockname()[1]}", f"tcp/127.0.0.1:{closed.getsockname()[1]}"
    p = PeerProbe([up, down, "quic/10.0.0.1:7447"])
    try:
        p.probe_once()
        news = p.news()
        assert f"peer {up}: reachable" in news and f"peer {down}: unreachable (Connection refused)" in news
        assert any(line.startswith("peer quic/10.0.0.1:7447: not probed") for line in news)
        p.probe_once()
        assert p.news() == []  # said once, until it changes
        assert p.why_missing() == f"; peer {down} unreachable (Connection refused)"
        assert p.report()[up] == "reachable"
        closed.listen()  # the peer comes up
        p.probe_once()
        assert p.news() == [f"peer {down}: reachable"] and p.why_missing() == ""
    finally:
        p.close()
        srv.close()
        closed.close()


def test_no_peers_no_thread():
    p = PeerProbe([])
    assert p.news() == [] and p.report() == {} and p.why_missing() == ""
    p.close()
