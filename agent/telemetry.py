"""Counters and histograms a daemon keeps for days: constant memory, quantiles on demand.

``Histogram`` counts samples in fixed log-spaced bins (``per_decade`` per factor of ten from
``lo`` to ``hi``; values outside land in the end bins), so a daemon's round times, layer
delays and inference times cost the same memory after a week as after a minute. A quantile
is reported as its bin's geometric centre, clamped to the exact minimum and maximum seen:
within half a bin, 10^(0.5 / per_decade) - 1 relative (2.3 % at the default 50 per decade).
"""

from __future__ import annotations

import math

import numpy as np


class Histogram:
    def __init__(self, lo: float = 1e-3, hi: float = 1e5, per_decade: int = 50) -> None:
        if not 0 < lo < hi or per_decade < 1:
            raise ValueError("histogram: need 0 < lo < hi and per_decade >= 1")
        self._log_lo = math.log10(lo)
        self._per = per_decade
        self._n_bins = int(math.ceil((math.log10(hi) - self._log_lo) * per_decade))
        self.counts = np.zeros(self._n_bins, dtype=np.int64)
        self.count = 0
        self.min = math.inf
        self.max = -math.inf
        self.total = 0.0

    def add(self, value: float) -> None:
        v = float(value)
        if not math.isfinite(v):
            return
        k = int((math.log10(v) - self._log_lo) * self._per) if v > 0 else 0
        self.counts[min(max(k, 0), self._n_bins - 1)] += 1
        self.count += 1
        self.total += v
        self.min = min(self.min, v)
        self.max = max(self.max, v)

    def __len__(self) -> int:
        return self.count

    def quantile(self, q: float) -> float | None:
        """The q-quantile (0..1), or None before the first sample."""
        if self.count == 0:
            return None
        if q <= 0.0 or q >= 1.0:
            return self.min if q <= 0.0 else self.max
        rank = q * (self.count - 1)
        k = int(np.searchsorted(np.cumsum(self.counts), rank + 1 - 1e-9))
        centre = 10 ** (self._log_lo + (k + 0.5) / self._per)
        return min(max(centre, self.min), self.max)
