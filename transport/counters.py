"""Counting rejected input per kind, with a log line at most once per second per kind."""

from __future__ import annotations

import logging
import math


class RejectCounter:
    def __init__(self, label: str, logger: logging.Logger | None = None) -> None:
        self.label = label
        self.counts: dict[str, int] = {}
        self._last_log_s: dict[str, float] = {}
        self._log = logger or logging.getLogger("swarmd")

    def add(self, kind: str, now_s: float, detail: str = "") -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if now_s - self._last_log_s.get(kind, -math.inf) >= 1.0:
            self._last_log_s[kind] = now_s
            self._log.warning("%s: %s%s (%d so far)", self.label, kind, f": {detail}" if detail else "",
                              self.counts[kind])
