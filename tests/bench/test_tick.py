"""bench/tick.py: the launch's per-vehicle tick profiles summed up, and a launch nobody profiled refused."""

import pytest

from bench.tick import summarize, table
from flight.profile import STAGES


def profile(scale: float, ticks: int = 100, skipped: int = 0) -> dict:
    q = {"median_us": 100.0 * scale, "p99_us": 300.0 * scale, "mean_us": 120.0 * scale}
    return {"ticks": ticks, "ticks_with_skipped_slots": skipped, "slots": ticks + skipped,
            "all_in": {k: v * len(STAGES) for k, v in q.items()}, "all_in_per_slot": q,
            "stages": {s: dict(q) for s in STAGES}}


def test_the_summary_is_the_median_over_vehicles_and_the_worst_vehicles_p99():
    s = summarize({1: {"tick_profile": profile(1.0)}, 2: {"tick_profile": profile(2.0, skipped=10)},
                   3: {"tick_profile": profile(4.0)}, 4: {"tick_profile": {"ticks": 0}}})
    assert s["vehicles"] == 3  # the one that never flew is not a vehicle among ten
    nmpc = s["stages"]["nmpc"]
    assert nmpc["median_us"] == {"median": 200.0, "max": 400.0} and nmpc["p99_us"]["max"] == 1200.0
    assert s["ticks_with_skipped_slots_pct"] == pytest.approx(100 * 10 / 300, abs=0.05)
    md = table({"agents": 3, "rate_hz": 100.0, "nodes": 15, "task": "circle", "seed": 1, "missed_ticks_pct_max": 1.0,
                "agents_cpu_pct_of_machine": 50.0, "violation_steps": 0, "summary": s})
    assert "| nmpc | 200.0 | 600.0 | 1200.0 |" in md and "not met" in md  # all in: 14 stages x 200 us


def test_a_launch_without_profiles_is_a_clear_error():
    with pytest.raises(ValueError, match="no daemon reported a tick profile"):
        summarize({1: {"phase": "landed"}})


def test_bad_arguments_are_one_line_errors(capsys):
    from bench.tick import main

    assert main(["--rate-hz", "5"]) == 2
    assert "--rate-hz must be in [20, 250]" in capsys.readouterr().err
