"""One contract, every backend: real Zenoh sessions on 127.0.0.1 and the in-memory bus."""

import itertools
import os
import time

import pytest

from transport.backend import SessionConfig, key_matches, open_backend
from transport.impair import Impaired, LinkImpairment

_PORTS = itertools.count(27447 + (os.getpid() % 500) * 10)


@pytest.fixture(params=["memory", "zenoh"])
def pair(request):
    if request.param == "memory":
        hub = f"hub-{next(_PORTS)}"
        a = open_backend(SessionConfig(backend="memory", hub=hub))
        b = open_backend(SessionConfig(backend="memory", hub=hub))
    else:
        port = next(_PORTS)
        a = open_backend(SessionConfig(listen=(f"tcp/127.0.0.1:{port}",), lease_ms=1000))
        b = open_backend(SessionConfig(connect=(f"tcp/127.0.0.1:{port}",), lease_ms=1000))
    yield request.param, a, b
    b.close()
    a.close()


def wait_drain(sub, n, timeout=3.0):
    got = []
    end = time.monotonic() + timeout
    while time.monotonic() < end and len(got) < n:
        got += sub.drain()
        time.sleep(0.01)
    return got


def ready(a, sub, key, timeout=5.0):
    """Publish probes until the subscriber sees one: declarations have propagated."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        a.publish(key, b"probe")
        time.sleep(0.05)
        if sub.drain():
            time.sleep(0.05)
            sub.drain()
            return
    raise AssertionError("subscriber never became ready")


def settle(kind):
    if kind == "zenoh":
        time.sleep(0.5)  # let the peers connect and propagate declarations


def test_publish_subscribe_with_wildcards(pair):
    kind, a, b = pair
    sub = b.subscribe("swarmd/t/beacon/*")
    other = b.subscribe("swarmd/t/emb/**")
    ready(a, sub, "swarmd/t/beacon/9")
    # real-time (blocking) publishes: a droppable one may be dropped by Zenoh under congestion, by design (a
    # loaded CI host lost one of five), and this test is about which keys match, not about loss
    for i in range(5):
        a.publish("swarmd/t/beacon/1", b"m%d" % i, realtime=True)
    a.publish("swarmd/t/status/1", b"not for sub", realtime=True)
    got = wait_drain(sub, 5)
    assert [p for _, p in got] == [b"m%d" % i for i in range(5)]
    assert all(k == "swarmd/t/beacon/1" for k, _ in got)
    assert other.drain() == []


def test_liveliness_put_and_delete(pair):
    kind, a, b = pair
    tok = a.declare_token("swarmd/t/alive/3")
    settle(kind)
    live = b.liveliness("swarmd/t/alive/*")
    assert ("swarmd/t/alive/3", b"put") in wait_drain(live, 1)
    tok.undeclare()
    assert ("swarmd/t/alive/3", b"delete") in wait_drain(live, 1)


def test_peer_loss_reported_within_lease():
    """Zenoh only: the memory bus has no leases (a closed session undeclares its tokens)."""
    port = next(_PORTS)
    a = open_backend(SessionConfig(listen=(f"tcp/127.0.0.1:{port}",), lease_ms=1000))
    b = open_backend(SessionConfig(connect=(f"tcp/127.0.0.1:{port}",), lease_ms=1000))
    token = a.declare_token("swarmd/t/alive/5")  # zenoh undeclares a token when it is dropped: keep it
    settle("zenoh")
    live = b.liveliness("swarmd/t/alive/*")
    assert wait_drain(live, 1)
    t0 = time.monotonic()
    a.close()
    got = wait_drain(live, 1, timeout=3.0)
    b.close()
    del token
    assert ("swarmd/t/alive/5", b"delete") in got and time.monotonic() - t0 < 2.0


def test_slow_consumer_drops_oldest(pair):
    kind, a, b = pair
    sub = b.subscribe("swarmd/t/beacon/*", capacity=4)
    ready(a, sub, "swarmd/t/beacon/9")
    # the subscriber's ring is under test, so the publisher must not drop: a droppable (DROP) publish is
    # dropped by Zenoh's own queue under congestion, the burst's tail first (CI once received 0-3 only)
    for i in range(50):
        a.publish("swarmd/t/beacon/1", b"%d" % i, realtime=True)
    time.sleep(0.3)
    got = sub.drain()
    assert 1 <= len(got) <= 4 and got[-1][1] == b"49"


def test_key_matching():
    assert key_matches("swarmd/a/*/3", "swarmd/a/beacon/3")
    assert key_matches("swarmd/**", "swarmd/a/beacon/3")
    assert not key_matches("swarmd/a/*", "swarmd/a/beacon/3")
    assert not key_matches("swarmd/b/**", "swarmd/a/beacon/3")


def test_bad_session_config():
    with pytest.raises(ValueError, match="backend"):
        SessionConfig(backend="carrier-pigeon")
    with pytest.raises(ValueError, match="lease_ms"):
        SessionConfig(lease_ms=5)


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_impairment_delay_loss_and_order():
    hub = f"hub-imp-{next(_PORTS)}"
    a = open_backend(SessionConfig(backend="memory", hub=hub))
    clock = FakeClock()
    b = Impaired(open_backend(SessionConfig(backend="memory", hub=hub)), 2,
                 {"emb": LinkImpairment(delay_s=0.1, jitter_s=0.0)}, clock, seed=1)
    sub = b.subscribe("swarmd/t/**")
    a.publish("swarmd/t/emb/1", b"late")
    a.publish("swarmd/t/beacon/1", b"now")
    assert sub.drain() == [("swarmd/t/beacon/1", b"now")]  # beacons undelayed
    clock.t = 0.099
    assert sub.drain() == []
    clock.t = 0.1
    assert sub.drain() == [("swarmd/t/emb/1", b"late")]
    lossy = Impaired(open_backend(SessionConfig(backend="memory", hub=hub)), 3,
                     {"emb": LinkImpairment(loss=0.3)}, clock, seed=4)
    s2 = lossy.subscribe("swarmd/t/emb/*", capacity=5000)
    for _ in range(2000):
        a.publish("swarmd/t/emb/1", b"x")
    n = len(s2.drain())
    assert abs(n / 2000 - 0.7) < 0.04
    ordered = Impaired(open_backend(SessionConfig(backend="memory", hub=hub)), 4,
                       {"emb": LinkImpairment(delay_s=0.05, jitter_s=0.2, reorder=False)}, clock, seed=2)
    s3 = ordered.subscribe("swarmd/t/emb/*", capacity=500)
    got = []
    for i in range(100):
        a.publish("swarmd/t/emb/1", b"%d" % i)
        got += s3.drain()  # arrival is stamped when the loop drains the subscription
        clock.t += 0.01
    clock.t += 1.0
    got += s3.drain()
    assert [int(p) for _, p in got] == list(range(100))


def test_loop_inbox_wakes_the_loop_on_arrival_from_a_transport_thread(pair):
    """The callback bridge: a message published on another session wakes an awaiting loop at once
    (not at the timeout); nothing queued -> the wait ends at its timeout and says so."""
    import asyncio

    from transport.backend import LoopInbox

    kind, a, b = pair
    inbox = LoopInbox()
    sub = b.subscribe_callback("t/emb/*", inbox.push)
    settle(kind)

    async def scenario():
        t0 = time.monotonic()
        assert await inbox.wait(0.05) is False
        assert 0.04 <= time.monotonic() - t0 < 1.0
        got = []
        loop = asyncio.get_running_loop()
        for _ in range(20):  # until the declaration has propagated
            loop.call_later(0.05, lambda: loop.run_in_executor(None, a.publish, "t/emb/1", b"h"))
            t0 = time.monotonic()
            if await inbox.wait(10.0):
                got.append(time.monotonic() - t0)
                break
        assert got and got[0] < 5.0, got  # woken by the message, long before the 10 s timeout
        assert inbox.drain()[0] == ("t/emb/1", b"h") and len(inbox) == 0

    asyncio.run(scenario())
    sub.close()


def test_loop_inbox_drops_the_oldest_beyond_capacity():
    from transport.backend import LoopInbox

    inbox = LoopInbox(capacity=3)
    for i in range(5):
        inbox.push("k", bytes([i]))  # no loop waiting: queued without a wake-up
    assert [p for _, p in inbox.drain()] == [b"\x02", b"\x03", b"\x04"]


def test_an_inbox_subscription_over_an_impaired_backend_is_delayed_like_a_ring():
    """The callback bridge must not bypass the delay study's impairment: the loop is woken on the
    raw arrival, the message is released at arrival + delay, next_release_s says when."""
    import asyncio

    from transport.backend import InboxSubscription

    hub = f"hub-{next(_PORTS)}"
    pub = open_backend(SessionConfig(backend="memory", hub=hub))
    rx = Impaired(open_backend(SessionConfig(backend="memory", hub=hub)), 2,
                  {"emb": LinkImpairment(delay_s=0.2)}, time.monotonic)
    sub = InboxSubscription(rx, "swarmd/t/**")

    async def scenario():
        loop = asyncio.get_running_loop()
        loop.call_later(0.02, pub.publish, "swarmd/t/emb/1", b"h")
        loop.call_later(0.02, pub.publish, "swarmd/t/beacon/1", b"b")  # no rule for beacons: straight through
        assert await sub.wait(5.0)
        t_arrival = time.monotonic()
        assert sub.drain() == [("swarmd/t/beacon/1", b"b")]
        due = sub.next_release_s()
        assert due is not None and 0.15 <= due - t_arrival <= 0.25
        await asyncio.sleep(due - time.monotonic() + 0.01)
        assert sub.drain() == [("swarmd/t/emb/1", b"h")] and sub.next_release_s() is None

    asyncio.run(scenario())
    sub.close()
    rx.close()
    pub.close()


@pytest.mark.parametrize("down_s", [1.0, 8.0])
def test_a_restarted_peer_session_gets_data_again_within_5_s(down_s):
    """docs/faults.md scenario 13: a peer's Zenoh session closes (its daemon restarts) and opens again on the
    same endpoint after ``down_s``. The other session, which connects to it, retries at most
    CONNECT_RETRY_MAX_MS apart, so data flows again well within 5 s of the restart (Zenoh's default backoff,
    4 s, took 3.1 s after an 8 s outage)."""
    p_a, p_b = next(_PORTS), next(_PORTS)
    a = open_backend(SessionConfig(listen=(f"tcp/127.0.0.1:{p_a}",), connect=(f"tcp/127.0.0.1:{p_b}",),
                                   lease_ms=1000))

    def open_b():
        b = open_backend(SessionConfig(listen=(f"tcp/127.0.0.1:{p_b}",), lease_ms=1000))
        return b, b.subscribe("swarmd/t/beacon/*", capacity=1024)

    b, sub = open_b()
    try:
        ready(a, sub, "swarmd/t/beacon/1")
        sub.close()
        b.close()
        time.sleep(down_s)
        b, sub = open_b()
        t0 = time.monotonic()
        first = None
        while first is None and time.monotonic() - t0 < 10.0:
            a.publish("swarmd/t/beacon/1", b"x")
            if sub.drain():
                first = time.monotonic() - t0
            time.sleep(0.05)
        print(f"down {down_s:g} s: data again {first} s after the restart")
        assert first is not None and first < 5.0
    finally:
        sub.close()
        b.close()
        a.close()


def test_a_resumable_session_restarts_in_flight_and_keeps_every_subscription_callback_and_token():
    """The daemon's session (transport.backend.Resumable, SIGHUP): closed and opened again with its subscriptions,
    callbacks and liveliness token declared again on the new one, the objects the daemon holds unchanged; data
    flows again within 5 s. A restart whose new settings cannot open brings the old ones back (OSError)."""
    from transport.backend import Resumable

    port = next(_PORTS)
    ep = f"tcp/127.0.0.1:{port}"
    a = Resumable(SessionConfig(listen=(ep,), lease_ms=1000), remote=lambda k: not k.endswith("/a"))
    b = open_backend(SessionConfig(connect=(ep,), lease_ms=1000))
    try:
        sub = a.subscribe("swarmd/t/beacon/*")
        calls = []
        cb = a.subscribe_callback("swarmd/t/ping/*", lambda k, p: calls.append(p))
        a.declare_token("swarmd/t/alive/a")
        live = b.liveliness("swarmd/t/alive/*")

        def flows(timeout_s=5.0):
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                b.publish("swarmd/t/beacon/b", b"x")
                b.publish("swarmd/t/ping/a", b"p")
                time.sleep(0.1)
                if sub.drain() and calls:
                    return True
            return False

        assert flows()
        assert ("swarmd/t/alive/a", b"put") in live.drain()
        calls.clear()
        t0 = time.monotonic()
        a.restart()
        assert flows() and time.monotonic() - t0 < 5.0
        assert a.restarts == 1 and a.resumed_after_s is not None and a.resumed_after_s < 5.0
        time.sleep(0.5)
        kinds = [kind for k, kind in live.drain() if k == "swarmd/t/alive/a"]
        assert kinds[-1] == b"put", kinds  # its token went with the old session and came back with the new
        with pytest.raises(OSError):
            a.restart(SessionConfig(listen=("tcp/256.0.0.1:1",), lease_ms=1000))
        calls.clear()
        assert flows() and a.cfg.listen == (ep,)  # the old settings, opened again
        # a restart on another thread while this one goes on publishing and draining, as the daemon's reload
        # runs beside its control loop: nothing raises, what could not go out is counted, data flows again
        import threading

        worker = threading.Thread(target=a.restart)
        worker.start()
        while worker.is_alive():
            a.publish("swarmd/t/beacon/a", b"a")
            sub.drain()
            time.sleep(0.001)
        worker.join()
        assert a.restarts == 3 and a.dropped_while_down >= 1
        calls.clear()
        assert flows()
        cb.close()
        sub.close()
    finally:
        b.close()
        a.close()
