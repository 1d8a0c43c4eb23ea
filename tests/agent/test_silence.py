"""The silence contract (agent.silence): who stops when neighbours go silent."""

from agent.silence import GOSSIP_MARGIN_S, fresh_ids, silence_hold
from flight.neighbours import NeighbourMode, NeighbourState

STALE = 0.3


def _nb(vid, age, now=100.0, mode=NeighbourMode.MISSION):
    return NeighbourState(vid, (float(vid), 0.0, -2.0), (0.0, 0.0, 0.0), now - age, mode)


def _view(ages, now=100.0, down=()):
    return {v: _nb(v, a, now, NeighbourMode.DOWN if v in down else NeighbourMode.MISSION) for v, a in ages.items()}


def _rx(ages, now=100.0):
    return {v: now - a for v, a in ages.items()}


def hold(ages, heard_by, down=(), rx=None):
    return silence_hold(_view(ages, down=down), _rx(ages) if rx is None else rx, heard_by, 100.0, STALE)


def test_all_heard_or_one_dead_stops_nobody():
    assert hold({2: 0.05, 3: 0.1}, lambda c: frozenset()) is None
    # one of nine silent (a killed daemon), and nobody hears it: fly around it
    ages = {v: 0.05 for v in range(2, 11)} | {3: 5.0}
    assert hold(ages, lambda c: frozenset(set(range(1, 11)) - {3})) is None


def test_more_than_half_silent_at_once_stops_the_vehicle_that_may_be_cut_off():
    # the smaller side of a 4/6 cut of ten: 6 of 9 silent
    ages = {v: 0.05 for v in (2, 3, 4)} | {v: 1.0 for v in range(5, 11)}
    why = hold(ages, lambda c: frozenset())
    assert why and "6 of 9" in why
    # the larger side: 4 of 9 silent, nobody it hears hears them: it flies on (they hold)
    ages = {v: 1.0 for v in (1, 2, 3)} | {v: 0.05 for v in range(5, 11)}
    assert hold(ages, lambda c: frozenset(range(4, 11))) is None
    # equal halves: 5 of 9 on both sides
    ages = {v: 0.05 for v in (2, 3, 4, 5)} | {v: 1.0 for v in range(6, 11)}
    assert hold(ages, lambda c: frozenset())


def test_a_silent_neighbour_another_one_hears_is_a_broken_link_and_stops_us():
    ages = {2: 0.05, 3: 0.05, 4: STALE + GOSSIP_MARGIN_S + 0.1}
    heard = {2: frozenset({1, 3, 4}), 3: frozenset({1, 2})}
    why = hold(ages, lambda c: heard.get(c, frozenset()))
    assert why and "vehicle 4 silent here but heard by 2" in why
    # just past the silence threshold the hearer's word does not count yet (a dead one is still in 'heard')
    ages[4] = STALE + 0.05
    assert hold(ages, lambda c: heard.get(c, frozenset())) is None


def test_down_neighbours_do_not_count_and_fresh_ids_is_what_a_beacon_says():
    ages = {2: 5.0, 3: 5.0, 4: 0.05}
    assert hold(ages, lambda c: frozenset(), down=(2, 3)) is None
    assert fresh_ids(_rx(ages), 100.0, STALE) == {4}


def test_a_late_neighbour_is_not_a_silent_one():
    """Beacons 0.6 s late but arriving: the state is old (the barrier's margins grow with it), the neighbour is
    heard; nobody holds."""
    ages = {v: 0.65 for v in range(2, 11)}
    assert hold(ages, lambda c: frozenset(), rx={v: 100.0 - 0.04 for v in ages}) is None
    assert hold(ages, lambda c: frozenset()) is not None  # the same ages with nothing arriving: silent
