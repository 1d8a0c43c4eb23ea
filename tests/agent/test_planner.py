"""The planner behind the live daemon's worker thread (agent.planner.OffLoopPlanner)."""

import time

import numpy as np
import pytest

from agent.gatp import GatpRuntime, shipped_bundle
from agent.planner import GatpPlanner, OffLoopPlanner, SlowedInference
from agent.rounds import RoundConfig
from transport.backend import SessionConfig, open_backend


@pytest.fixture
def backend():
    b = open_backend(SessionConfig(backend="memory", hub="offloop"))
    yield b
    b.close()


def _gatp(backend, delay_s: float = 0.0) -> GatpPlanner:
    rt = GatpRuntime.load(shipped_bundle())
    rt.warm_up()
    return GatpPlanner(backend, "offloop", 1, SlowedInference(rt, delay_s) if delay_s else rt,
                       RoundConfig(period_s=0.5), 4.0, wake="tick")


def _fly(planner, seconds: float, period_s: float = 0.04):
    """Tick like a 25 Hz control loop; (the longest tick call, the subgoals with their times)."""
    t0, worst, subs = time.monotonic(), 0.0, []
    while time.monotonic() - t0 < seconds:
        now = time.monotonic()
        a = time.perf_counter()
        s = planner.tick(now, now, np.array([5.0, 5.0]), {}, np.array([[7.0, 5.0]]))
        worst = max(worst, time.perf_counter() - a)
        if s is not None:
            subs.append((now - t0, s))
        time.sleep(period_s)
    return worst, subs


def test_a_300_ms_inference_never_holds_the_loop_and_its_subgoal_still_arrives(backend):
    """docs/faults.md scenario 15: GATP slowed to 300 ms an inference. Inline, one planner tick held the loop
    for a round's three inferences (0.9 s); off the loop every tick call returns at once, the subgoal of each
    round arrives, and it is the subgoal the planner computes inline."""
    slow = OffLoopPlanner(_gatp(backend, 0.3))
    try:
        worst, subs = _fly(slow, 3.0)
    finally:
        slow.close()
    assert worst < 0.02, worst
    assert len(subs) >= 2 and slow.busy_ticks > 20 and slow.errors == 0
    assert slow.as_dict()["tick_ms_max"] >= 900.0  # encode, two layers and decode: the worker did wait
    inline = _gatp(backend)
    now = time.monotonic()
    ref = inline.tick(now, now, np.array([5.0, 5.0]), {}, np.array([[7.0, 5.0]]))
    inline.close()
    np.testing.assert_allclose(subs[0][1], ref, atol=1e-5)


def test_a_planner_that_raises_is_counted_and_the_loop_goes_on():
    class Flaky:
        kind, inbox = "flaky", None
        stats = None

        def __init__(self):
            self.calls = 0

        def tick(self, *a):
            self.calls += 1
            if self.calls == 2:
                raise RuntimeError("onnxruntime: bad input")
            return np.array([1.0, 2.0])

        def next_event_s(self, now_s, t_swarm_s):
            return now_s + 1.0

        def close(self):
            pass

    p = OffLoopPlanner(Flaky())
    try:
        got = []
        for _ in range(6):
            got.append(p.tick(0.0, 0.0, np.zeros(2), {}, np.zeros((1, 2))))
            time.sleep(0.02)
        assert p.errors == 1 and sum(g is not None for g in got) >= 3
        assert p.next_event_s(5.0, 0.0) in (5.0, 6.0)  # a result waiting: now; none: the planner's own
    finally:
        p.close()
