"""The network model's newer parts (transport.impair): bursty loss, duplication, links cut by a gate."""

import itertools
import os

import numpy as np
import pytest

from transport.backend import SessionConfig, open_backend
from transport.impair import Impaired, LinkImpairment

_HUBS = itertools.count(os.getpid() * 100)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _pair(rules=None, gate=None, lease_s=1.0, seed=3):
    hub = f"imp-{next(_HUBS)}"
    a = open_backend(SessionConfig(backend="memory", hub=hub))
    clock = Clock()
    b = Impaired(open_backend(SessionConfig(backend="memory", hub=hub)), 2, rules or {}, clock, seed=seed,
                 gate=gate, lease_s=lease_s)
    return a, b, clock


def _loss_runs(kept: np.ndarray) -> list[int]:
    """Lengths of the runs of lost messages in a kept/lost sequence."""
    runs, n = [], 0
    for k in kept:
        if not k:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    return runs + ([n] if n else [])


def _sequence(rule: LinkImpairment, n: int = 20000) -> np.ndarray:
    a, b, _ = _pair({"beacon": rule})
    sub = b.subscribe("swarmd/t/beacon/*", capacity=n + 10)
    for i in range(n):
        a.publish("swarmd/t/beacon/1", b"%d" % i)
    got = {int(p) for _, p in sub.drain()}
    return np.array([i in got for i in range(n)])


def test_bursty_loss_has_the_long_run_rate_and_the_mean_burst_length():
    kept = _sequence(LinkImpairment(loss=0.3, burst_len=8.0))
    assert abs(1.0 - kept.mean() - 0.3) < 0.03
    assert abs(np.mean(_loss_runs(kept)) - 8.0) < 1.0
    # i.i.d. loss at the same rate: runs of 1 / (1 - loss) = 1.43 messages on average
    iid = _sequence(LinkImpairment(loss=0.3))
    assert abs(1.0 - iid.mean() - 0.3) < 0.03
    assert abs(np.mean(_loss_runs(iid)) - 1.0 / 0.7) < 0.1


def test_bursty_loss_is_seeded_per_link():
    assert (_sequence(LinkImpairment(loss=0.2, burst_len=5.0), 2000)
            == _sequence(LinkImpairment(loss=0.2, burst_len=5.0), 2000)).all()


@pytest.mark.parametrize("kwargs, message", [
    ({"burst_len": 0.5}, "burst_len must be 0"),
    ({"loss": 0.8, "burst_len": 2.0}, "burst_len must be >= 4.00"),
    ({"duplicate": 1.5}, "duplicate must be in"),
    ({"duplicate": 0.1, "duplicate_delay_s": -1.0}, "duplicate_delay_s"),
])
def test_impossible_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LinkImpairment(**kwargs)


def test_duplicates_arrive_again_after_their_lag():
    a, b, clock = _pair({"cmd": LinkImpairment(duplicate=1.0, duplicate_delay_s=1.5)})
    sub = b.subscribe("swarmd/t/cmd/*")
    a.publish("swarmd/t/cmd/1", b"land")
    assert sub.drain() == [("swarmd/t/cmd/1", b"land")]
    clock.t = 1.49
    assert sub.drain() == []
    clock.t = 1.5
    assert sub.drain() == [("swarmd/t/cmd/1", b"land")]
    assert b.duplicated == 1


def test_a_cut_link_carries_nothing_on_any_stream_and_heals():
    up = {"v": True}
    a, b, clock = _pair(gate=lambda sender, receiver: up["v"] or sender == 3)
    sub = b.subscribe("swarmd/t/**")
    up["v"] = False
    a.publish("swarmd/t/beacon/1", b"cut")
    a.publish("swarmd/t/emb/1", b"cut")
    a.publish("swarmd/t/beacon/3", b"other side")  # vehicle 3's link is up
    a.publish("swarmd/t/mission/x", b"no vehicle")  # not a vehicle's key: nothing to cut
    assert [p for _, p in sub.drain()] == [b"other side", b"no vehicle"]
    assert b.cut == 2
    up["v"] = True
    a.publish("swarmd/t/beacon/1", b"healed")
    assert sub.drain() == [("swarmd/t/beacon/1", b"healed")]


def test_a_cut_link_shows_its_tokens_gone_after_the_lease_and_back_on_heal():
    up = {"v": True}
    a, b, clock = _pair(gate=lambda sender, receiver: up["v"], lease_s=1.0)
    live = b.liveliness("swarmd/t/alive/*")
    token = a.declare_token("swarmd/t/alive/1")
    own = b.declare_token("swarmd/t/alive/2")  # the receiver's own token is never behind a cut
    assert sorted(live.drain()) == [("swarmd/t/alive/1", b"put"), ("swarmd/t/alive/2", b"put")]
    up["v"] = False
    clock.t = 0.5
    assert live.drain() == []  # within the lease: still there
    clock.t = 1.6
    assert live.drain() == [("swarmd/t/alive/1", b"delete")]
    clock.t = 3.0
    assert live.drain() == []  # reported once
    up["v"] = True
    assert live.drain() == [("swarmd/t/alive/1", b"put")]
    # a token undeclared while its link is cut is reported gone once, not again at the heal
    up["v"] = False
    clock.t = 5.0
    live.drain()
    clock.t = 6.5
    assert live.drain() == [("swarmd/t/alive/1", b"delete")]
    token.undeclare()
    assert live.drain() == []
    up["v"] = True
    assert live.drain() == []
    own.undeclare()
    assert live.drain() == [("swarmd/t/alive/2", b"delete")]


def test_stream_rules_add_the_delay_studys_d_half_on_embeddings_only():
    from transport.impair import LinkImpairment, stream_rules

    base = LinkImpairment(delay_s=0.1, loss=0.3)
    r = stream_rules(base, ("emb", "beacon"), emb_delay_s=0.2)
    assert r["emb"].delay_s == pytest.approx(0.3) and r["emb"].loss == 0.3
    assert r["beacon"] == base
    # D/2 on embeddings even when the network rule is on other streams only; unimpaired streams are left out
    r = stream_rules(LinkImpairment(loss=0.1), ("beacon",), emb_delay_s=0.2)
    assert r["emb"] == LinkImpairment(delay_s=0.2) and set(r) == {"emb", "beacon"}
    assert stream_rules(LinkImpairment(), ("emb", "status")) == {}


def test_the_daemon_config_builds_its_rules_from_the_same_function():
    from agent.config import ImpairSection

    imp = ImpairSection(loss=0.2, streams=("beacon",), emb_delay_s=0.1)
    assert imp.active and set(imp.rules()) == {"emb", "beacon"} and imp.rules()["emb"].delay_s == 0.1
    assert not ImpairSection().active
    with pytest.raises(ValueError, match="emb_delay_s"):
        ImpairSection(emb_delay_s=-1.0)
