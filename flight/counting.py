"""How often a repeating fault is worth a log line: its 1st, 10th, 100th and every 1000th occurrence, so a
fault that persists at 100 Hz is still seen without flooding the log (the counters carry the totals)."""


def worth_logging(count: int) -> bool:
    return count in (1, 10, 100) or count % 1000 == 0
