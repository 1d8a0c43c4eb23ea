"""Histograms a daemon keeps for days: constant memory, quantiles within half a bin."""

import numpy as np
import pytest

from agent.planner import PlanStats
from agent.rounds import LayerStats, RoundResult
from agent.telemetry import Histogram


def test_quantiles_are_within_half_a_bin_of_numpys():
    rng = np.random.default_rng(0)
    xs = rng.lognormal(np.log(20.0), 0.8, 20000)  # ms, a long right tail like layer delays
    h = Histogram()
    for x in xs:
        h.add(x)
    tol = 10 ** (0.5 / 50) - 1  # the docstring's bound
    for q in (0.01, 0.5, 0.9, 0.99):
        assert h.quantile(q) == pytest.approx(np.quantile(xs, q), rel=tol + 1e-3)
    assert len(h) == 20000 and h.min == xs.min() and h.max == xs.max()
    assert h.counts.nbytes < 4096  # the same after a week


def test_edge_cases():
    h = Histogram()
    assert h.quantile(0.5) is None
    for v in (float("nan"), float("inf")):
        h.add(v)
    assert len(h) == 0  # non-finite samples are not counted
    h.add(0.0)
    h.add(-1.0)  # below the range: the first bin, the exact minimum still reported
    assert h.quantile(0.0) == -1.0 and h.quantile(1.0) == 0.0
    h.add(1e9)  # above the range: the last bin, clamped to the exact maximum
    assert h.quantile(1.0) <= 1e9
    with pytest.raises(ValueError):
        Histogram(lo=0.0)


def test_plan_stats_status_info_and_log_line():
    st = PlanStats()
    assert st.status_info()["round_ms_p50"] == -1.0  # nothing measured yet
    for k in range(100):
        layers = [LayerStats(k, 0, 2, 2, 0.010, 1e-4, False), LayerStats(k, 1, 2, 2, 0.010, 1e-4, False),
                  LayerStats(k, 2, 1, 2, 0.100, 1e-4, True)]
        st.add(RoundResult(k, np.zeros(2), 0.0, 0.115, layers, 1e-4, 1e-4))
    info = st.status_info()
    assert info["layers_full"] == pytest.approx(2 / 3, abs=1e-4)
    assert info["round_ms_p50"] == pytest.approx(115.0, rel=0.03)
    assert info["comm_ms_p50"] == pytest.approx(10.0, rel=0.03)
    assert info["comm_ms_p99"] == pytest.approx(100.0, rel=0.03)
    assert all(isinstance(v, float) for v in info.values())
    assert "100 rounds, layers with every neighbour 66.7 %" in st.log_line()
