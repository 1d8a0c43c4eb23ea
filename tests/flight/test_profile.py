"""flight/profile.py: a tick's CPU charged stage by stage, on injected clocks."""

import pytest

from flight.profile import NO_PROFILE, STAGES, TickProfile


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_marks_charge_each_stage_and_the_rest_goes_to_loop_and_other_threads():
    th, pr = Clock(), Clock()
    p = TickProfile(th, pr)
    p.mark("link")  # before the first tick: nothing to charge
    p.start()
    th.t += 10e-6
    p.mark("link")
    th.t += 300e-6
    p.mark("nmpc")
    th.t += 50e-6
    p.add("mavlink_in", 40e-6)  # datagrams parsed inside the span the next mark closes
    p.mark("between_ticks")
    th.t += 5e-6  # no mark names this: loop
    p.flying()
    pr.t = th.t + 100e-6  # the process's other threads spent 100 us meanwhile
    p.start()
    assert len(p.rows) == 1
    row = dict(zip(STAGES, p.rows[0] * 1e6))
    assert row["link"] == pytest.approx(10) and row["nmpc"] == pytest.approx(300)
    assert row["mavlink_in"] == pytest.approx(40) and row["between_ticks"] == pytest.approx(10)
    assert row["loop"] == pytest.approx(5) and row["other_threads"] == pytest.approx(100)
    assert sum(row.values()) == pytest.approx(pr.t * 1e6)  # the row is everything the process spent


def test_only_flying_ticks_are_kept_and_the_summary_has_every_stage():
    th, pr = Clock(), Clock()
    p = TickProfile(th, pr)
    assert p.as_dict() == {"ticks": 0}
    for k in range(10):
        p.start()
        th.t += 1e-3
        pr.t = th.t
        p.mark("nmpc")
        if k % 2:
            p.flying()
    p.start(slots_spanned=2)  # the last row covers a skipped slot too
    d = p.as_dict()
    assert d["ticks"] == 5 and set(d["stages"]) == set(STAGES)
    assert d["all_in"]["median_us"] == pytest.approx(1000.0) and d["stages"]["nmpc"]["p99_us"] == pytest.approx(1e3)
    assert d["slots"] == 6 and d["ticks_with_skipped_slots"] == 1
    assert d["all_in_per_slot"]["mean_us"] == pytest.approx((4 * 1000.0 + 500.0) / 5)


def test_the_default_profile_does_nothing():
    NO_PROFILE.mark("nmpc")
    NO_PROFILE.add("mavlink_in", 1.0)
    assert not NO_PROFILE.enabled
