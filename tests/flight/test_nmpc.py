import math

import numpy as np
import pytest

from flight.nmpc import LANDING_RAMP_MPS2, EcbfNmpc, NmpcConfig
from flight.safety import design

D = design()
FENCE = (np.array([-50.0, -50.0, -30.0]), np.array([50.0, 50.0, 1.0]))


@pytest.fixture(scope="module")
def nmpc():
    return EcbfNmpc()


def problem(m, target_n=1.0):
    n = m.cfg.nodes
    x = np.zeros(13)
    x[6] = 1.0
    x[2] = -2.0
    xr = np.tile(x, (n + 1, 1))
    xr[:, 0] = target_n
    return x, xr, np.full((n, 4), m.hover_u_n)


def solve(m, x, xr, ur, slots, steps=40):
    m.w_bar = None
    nb = m.neighbour_rows(slots)
    for _ in range(steps):
        r = m.step(x, xr, ur, nb, np.zeros(3), *FENCE, (D.k0, D.k1, D.p1), 0.01)
    return r


def test_hover_is_an_equilibrium(nmpc):
    x, xr, ur = problem(nmpc, target_n=0.0)
    r = solve(nmpc, x, xr, ur, [])
    assert r.ok and r.slack_max < 1e-6
    np.testing.assert_allclose(r.u_traj, nmpc.hover_u_n, atol=1e-3)
    np.testing.assert_allclose(r.x_traj[:, :3], np.tile(x[:3], (nmpc.cfg.nodes + 1, 1)), atol=1e-4)


def test_plan_moves_toward_the_reference_within_the_bounds(nmpc):
    x, xr, ur = problem(nmpc, target_n=3.0)
    r = solve(nmpc, x, xr, ur, [], steps=1)
    assert r.ok
    assert r.x_traj[-1, 0] > 0.3
    assert np.all(r.u_traj >= -1e-6) and np.all(r.u_traj <= 5.0 + 1e-6)
    assert np.all(np.abs(r.x_traj[1:, 10:13]) <= np.asarray(nmpc.cfg.rate_max_radps) + 1e-4)
    tilt_ub = (1 - np.cos(np.radians(45.0))) / 2
    assert np.all(r.x_traj[1:, 7] ** 2 + r.x_traj[1:, 8] ** 2 <= tilt_ub + 1e-4)
    assert abs(r.x_traj[-1, 3]) <= nmpc.cfg.terminal_speed_mps + 1e-4  # terminal braking


def test_a_neighbour_on_the_path_stops_the_plan_at_the_barrier(nmpc):
    x, xr, ur = problem(nmpc, target_n=3.0)
    slot = (np.array([1.5, 0.0, -2.0]), np.zeros(3), 0.0, 1.0, D.d_eff_m)
    r = solve(nmpc, x, xr, ur, [slot], steps=60)
    assert r.ok
    gap = np.linalg.norm(r.x_traj[:, :3] - slot[0], axis=1)
    assert gap.min() >= D.d_eff_m - 0.02
    free = solve(nmpc, x, xr, ur, [])
    # without it the plan flies through the barrier: well inside d_eff of where the neighbour is
    assert free.x_traj[:, 0].max() > slot[0][0] + 0.5 and np.abs(free.x_traj[:, 1]).max() < 0.05
    assert np.linalg.norm(free.x_traj[:, :3] - slot[0], axis=1).min() < D.d_eff_m - 0.2


def test_interpreted_fallback_gives_the_same_step(nmpc, monkeypatch):
    monkeypatch.setenv("SWARMD_NO_COMPILE", "1")
    slow = EcbfNmpc(cfg=NmpcConfig())
    assert slow.how == "interpreted"
    x, xr, ur = problem(nmpc, target_n=2.0)
    a = solve(nmpc, x, xr, ur, [], steps=3)
    b = solve(slow, x, xr, ur, [], steps=3)
    # the default path (riccati) and the fallback (hpipm through CasADi) exit at the same complementarity,
    # but hpipm's speed_abs exit leaves stationarity errors: their plans agree to ~1e-5 here
    np.testing.assert_allclose(a.x_traj, b.x_traj, atol=5e-5)


@pytest.mark.parametrize("bad", [dict(nodes=2), dict(horizon_s=10.0), dict(hpipm_mode="fast"),
                                 dict(ecbf_first_stage=0), dict(motor_headroom=0.5), dict(motor_headroom=-0.1),
                                 dict(motor_headroom_stages=0), dict(motor_headroom_stages=99)])
def test_config_is_validated(bad):
    with pytest.raises(ValueError):
        NmpcConfig(**bad)


def test_the_applied_input_leaves_motor_headroom_for_px4_and_later_stages_use_the_full_range(nmpc):
    """An aggressive reference (8 m away, up 4 m) drives the thrusts to their bounds: the first stage
    stays within [h, 1 - h] T_max, the rest of the horizon may use [0, T_max] (braking unchanged)."""
    h, t_max = nmpc.cfg.motor_headroom, nmpc.af.motor_thrust_max_n
    assert h == 0.2 and nmpc.cfg.motor_headroom_stages == 1
    x, xr, ur = problem(nmpc, target_n=8.0)
    xr[:, 2] = -6.0
    r = solve(nmpc, x, xr, ur, [], steps=1)
    assert r.ok
    assert np.all(r.u_traj[0] >= h * t_max - 1e-6) and np.all(r.u_traj[0] <= (1 - h) * t_max + 1e-6)
    assert np.max(r.u_traj[1:]) > (1 - h) * t_max + 0.05  # the later stages did want more
    assert np.all(r.u_traj >= -1e-6) and np.all(r.u_traj <= t_max + 1e-6)


def test_headroom_that_leaves_too_little_thrust_for_the_tilt_bound_is_refused():
    from dataclasses import replace

    from flight.airframe import SIH_QUADX

    weak = replace(SIH_QUADX, motor_thrust_max_n=3.6)  # 4 x 0.8 x 3.6 = 11.5 N < 13.9 N at 45 deg
    with pytest.raises(ValueError, match="level flight at the 45 deg tilt bound"):
        EcbfNmpc(weak, NmpcConfig(), compile=False)


@pytest.mark.parametrize("first", [1, 2])
def test_the_staged_qp_data_jacobian_is_the_exact_derivative_of_its_rows(first):
    """The QP-data function is assembled from per-stage functions (flight.nmpc._build); its Jacobian
    output must equal CasADi's own derivative of its row output over all of w, pattern included."""
    import casadi as ca

    from flight.nmpc import NB_FIELDS, _build, _Layout

    cfg = NmpcConfig(nodes=6, ecbf_first_stage=first)
    lay = _Layout(cfg.nodes)
    m = EcbfNmpc(cfg=cfg, compile=False)
    fn, kinds, jac_sp = _build(m.af, cfg, lay, 2)
    w, nb = ca.MX.sym("w", lay.n_w), ca.MX.sym("nb", 2 * NB_FIELDS)
    d, gains = ca.MX.sym("d", 3), ca.MX.sym("gains", 6)
    g, jac = fn(w, nb, d, gains)
    check = ca.Function("check", [w, nb, d, gains], [jac, ca.jacobian(g, w)])
    rng = np.random.default_rng(3)
    for _ in range(3):
        args = [rng.normal(size=lay.n_w), rng.normal(size=2 * NB_FIELDS), rng.normal(size=3), rng.normal(size=6)]
        ours, ad = (x.full() for x in check(*args))
        assert np.allclose(ours, ad, rtol=1e-12, atol=1e-12)
        assert np.all((ad != 0) <= (np.array(ca.DM(jac_sp, 1).full()) != 0))  # no value outside the pattern
    assert len(kinds) == jac_sp.size1() == fn.size1_out(0)
    assert kinds[:13] == ["eq"] * 13 and kinds[-1] == "tilt"


def test_a_landing_bounds_the_plans_down_speed_and_tilt(nmpc):
    """docs/flight.md#landing-neighbours: a reference that dives (3 m below, 4 m aside) is flown at no more than
    the step's down speed from stage 1, and within its tilt bound from stage 1; without them the plan is faster."""
    x, xr, ur = problem(nmpc, target_n=4.0)
    xr[:, 2] = 1.0  # 3 m down, into the fence's floor
    free = solve(nmpc, x, xr, ur, [], steps=1)
    nmpc.w_bar = None
    nb = nmpc.neighbour_rows([])
    r = nmpc.step(x, xr, ur, nb, np.zeros(3), *FENCE, (D.k0, D.k1, D.p1), 0.01, v_down_max_mps=0.2,
                  tilt_max_deg=15.0)
    assert free.ok and r.ok
    assert free.x_traj[2:, 5].max() > 0.5 and r.x_traj[1:, 5].max() <= 0.2 + 1e-4
    qb = np.sin(np.radians(15.0) / 2)
    assert np.abs(free.x_traj[1:, 7:9]).max() > qb and np.abs(r.x_traj[1:, 7:9]).max() <= qb + 1e-4


def test_a_crawl_bounds_the_plans_planar_speed_from_the_present_one(nmpc):
    """A reference 4 m aside is flown at no more than the crawl's north/east speed from stage 1; a vehicle
    already faster is slowed along a ramp from its present speed, not asked to stop in two stages."""
    x, xr, ur = problem(nmpc, target_n=4.0)
    free = solve(nmpc, x, xr, ur, [], steps=1)
    nmpc.w_bar = None
    nb = nmpc.neighbour_rows([])
    r = nmpc.step(x, xr, ur, nb, np.zeros(3), *FENCE, (D.k0, D.k1, D.p1), 0.01, v_planar_max_mps=0.25)
    assert free.ok and r.ok
    assert np.abs(free.x_traj[2:, 3:5]).max() > 0.5 and np.abs(r.x_traj[1:, 3:5]).max() <= 0.25 + 1e-4
    fast = x.copy()
    fast[3] = 1.0  # 1 m/s north now
    nmpc.w_bar = None
    r = nmpc.step(fast, xr, ur, nb, np.zeros(3), *FENCE, (D.k0, D.k1, D.p1), 0.01, v_planar_max_mps=0.25)
    t = nmpc.stage_times_s()[1:]
    assert r.ok and np.all(r.x_traj[1:, 3] <= np.maximum(0.25, 1.0 - LANDING_RAMP_MPS2 * (t - t[0])) + 1e-4)
    assert r.x_traj[2, 3] > 0.5  # not braked to 0.25 m/s within two stages


def _descending(nmpc, alt_m: float, v_down_mps: float):
    """A level vehicle at ``alt_m`` sinking at ``v_down_mps``, its reference descending at that speed, hover
    inputs: (x0, x_ref, u_ref)."""
    n = nmpc.cfg.nodes
    x = np.zeros(13)
    x[6] = 1.0
    x[2], x[5] = -alt_m, v_down_mps
    xr = np.tile(x, (n + 1, 1))
    xr[:, 2] = -alt_m + v_down_mps * nmpc.stage_times_s()
    return x, xr, np.full((n, 4), nmpc.hover_u_n)


def test_a_crawl_bounds_the_plans_up_speed_so_a_barrier_cannot_buy_sideways_room_with_thrust(nmpc):
    """A crawling vehicle 0.3 m up (tilt and sideways speed bounded as a crawl's) with a planar neighbour 1.1 m
    east closing at 0.5 m/s, which it cannot outrun sideways. Unbounded, the plan climbs (the beacon-delay
    stress scenario's crawls bobbed +-0.7 m/s this way and touched down at 0.6-0.7 m/s); with the crawl's up-speed
    bound it climbs no faster than the bound from stage 1, and a vehicle climbing now is slowed along a ramp."""
    t = nmpc.stage_times_s()
    x, xr, ur = _descending(nmpc, 0.3, 0.2)
    closing = (np.array([0.0, 1.1, -0.3]), np.array([0.0, -0.5, 0.0]), 0.0, 1.0, 1.0)
    nb = nmpc.neighbour_rows([closing], planar=True)
    crawl = dict(v_down_max_mps=0.35, tilt_max_deg=15.0, v_planar_max_mps=0.25)

    def plan(x0, **bounds):
        nmpc.w_bar = None
        for _ in range(30):
            r = nmpc.step(x0, xr, ur, nb, np.zeros(3), *FENCE, (D.k0, D.k1, D.p1), 0.01, **crawl, **bounds)
        assert r.ok
        return r.x_traj

    assert plan(x)[1:, 5].min() < -0.5  # free: up at more than 0.5 m/s
    assert plan(x, v_up_max_mps=0.1)[1:, 5].min() >= -0.1 - 1e-4
    climbing = x.copy()
    climbing[5] = -0.8
    up = -plan(climbing, v_up_max_mps=0.1)[1:, 5]
    # from stage 2: the applied stage keeps its motor headroom, so stage 1 cannot always brake at the ramp
    assert np.all(up <= np.maximum(0.1, 0.8 - LANDING_RAMP_MPS2 * (t[1:] - t[1])) + 1e-4)


def test_a_crawl_on_the_ground_with_the_estimate_saying_it_climbs_stays_solvable(nmpc):
    """On the ground the observer reads the ground's push as an upward disturbance at its 5 m/s^2 limit, and
    PX4's speed estimate can say the vehicle climbs at 0.4 m/s, or slides at the crawl's sideways bound while
    tilted: with the crawl's up-speed bound tightening from stage 1, or its sideways bound ignoring what the
    present tilt adds over the applied stage, no plan met them (MIN_STEP on every tick, the ladder braking
    at hover thrust on the ground, on PX4 SIH and on the simulator's px4-sih profile)."""
    n = nmpc.cfg.nodes
    t = nmpc.stage_times_s()
    x = np.zeros(13)
    x[6] = 1.0
    x[5] = -0.4  # "climbing" at 0.4 m/s, sitting on the ground
    xr = np.tile(x, (n + 1, 1))
    xr[:, 5] = 0.2
    xr[:, 2] = 0.2 * t  # the crawl's reference goes on down
    ur = np.full((n, 4), nmpc.hover_u_n)
    tilted = x.copy()  # and tilted 4 deg east with the estimate saying it slides east at the crawl's bound
    tilted[6:10] = [math.cos(math.radians(2.0)), math.sin(math.radians(2.0)), 0.0, 0.0]
    tilted[4] = 0.25
    for x0 in (x, tilted):
        nmpc.w_bar = None
        for _ in range(10):
            r = nmpc.step(x0, xr, ur, nmpc.neighbour_rows([]), np.array([0.0, 0.0, -5.0]), *FENCE,
                          (D.k0, D.k1, D.p1), 0.01, v_down_max_mps=0.35, tilt_max_deg=15.0, v_planar_max_mps=0.25,
                          v_up_max_mps=0.1)
            assert r.ok, r.status


def test_a_planar_barrier_makes_way_sideways_and_a_3d_one_may_pass_under(nmpc):
    """docs/flight.md#landing-neighbours: a crawling vehicle (0.2 m/s down) whose reference runs east under a
    neighbour 0.6 m above it. In 3-D the barrier lets it pass under; planar (a landing's), the neighbour is a
    vertical cylinder of radius d_eff: the plan stops short of it horizontally, at the crawl's down speed."""
    n = nmpc.cfg.nodes
    t = nmpc.stage_times_s()
    x = np.zeros(13)
    x[6] = 1.0
    x[2], x[4], x[5] = -1.0, 0.5, 0.2
    xr = np.tile(x, (n + 1, 1))
    xr[:, 1], xr[:, 2] = 0.5 * t, -1.0 + 0.2 * t
    ur = np.full((n, 4), nmpc.hover_u_n)
    above = (np.array([0.0, 1.3, -1.6]), np.zeros(3), 0.0, 1.0, 1.0)  # d_eff 1.0 m, 1.3 m east, 0.6 m up
    plans = {}
    for planar in (False, True):
        nmpc.w_bar = None
        nb = nmpc.neighbour_rows([above], planar=planar)
        for _ in range(30):
            r = nmpc.step(x, xr, ur, nb, np.zeros(3), *FENCE, (D.k0, D.k1, D.p1), 0.01)
        assert r.ok and r.slack_max < 1e-6
        plans[planar] = r.x_traj
    # 3-D: at the reference's pace, horizontally inside the neighbour's radius, below it
    assert plans[False][:, 4].min() > 0.4 and (1.3 - plans[False][:, 1]).min() < 0.7
    flat = plans[True]
    assert flat[-1, 4] < 0.15 and (1.3 - flat[:, 1]).min() >= 1.0 - 1e-3  # stopped outside the cylinder
    assert np.abs(flat[2:, 5] - 0.2).max() < 0.15  # and still crawling down


def test_a_landing_vehicle_is_not_pushed_sideways_by_a_neighbour_metres_below_it(nmpc):
    """A landing cluster (beacon-delay, circle, px4-sih, validation seed 10): a vehicle descending at 0.5 m/s with
    a neighbour 3 m below it and 1.5 m east, inside its radius horizontally (2.64 m with the px4-sih budget), 3-D
    outside it (3.35 m). As a vertical cylinder (planar rows) the neighbour pushes it sideways out of the cylinder
    at once, and in the lockstep runs that push, late and at full responsibility, swung landings at 2-5 m/s and
    climbed one 8 m. With the 3-D rows a landing now flies, the plan keeps its way down and does not move."""
    x, xr, ur = _descending(nmpc, 5.0, 0.5)
    below = (np.array([0.0, 1.5, -2.0]), np.array([0.0, 0.0, 0.15]), 0.0, 1.0, 2.64)  # crawling, 3 m down
    sideways = {}
    for planar in (False, True):
        nmpc.w_bar = None
        nb = nmpc.neighbour_rows([below], planar=planar)
        for _ in range(30):
            r = nmpc.step(x, xr, ur, nb, np.zeros(3), *FENCE, (D.k0, D.k1, D.p1), 0.01, v_down_max_mps=0.65)
        assert r.ok
        sideways[planar] = float(np.abs(r.x_traj[:, 4]).max())
    assert sideways[False] < 0.05, sideways
    assert sideways[True] > 0.5, sideways


def test_planar_neighbours_keep_their_place_and_are_chosen_by_horizontal_distance():
    from flight.controller import ControllerConfig, FlightController
    from flight.neighbours import NeighbourMode, NeighbourState

    c = FlightController(ControllerConfig(), nmpc=object())
    own = np.zeros(13)
    own[6] = 1.0
    own[2], own[5] = -1.0, 0.3  # 1 m up, descending
    nbs = {2: NeighbourState(2, (2.0, 0.0, -1.8), (0.0, 0.0, 0.5), 100.0, NeighbourMode.MISSION, received_s=100.0),
           3: NeighbourState(3, (0.0, 1.0, -4.0), (0.0, 0.0, 0.0), 100.0, NeighbourMode.MISSION, received_s=100.0)}
    slots3d = c.neighbour_slots(own, nbs, 100.0, 0.0)[0]
    assert len(slots3d) == 2
    c.planar_neighbours = True
    slots, pred, _ = c.neighbour_slots(own, nbs, 100.0, 0.0)
    # the states are not moved (the NMPC's planar rows ignore the vertical), and the nearest first is by
    # horizontal distance: vehicle 3 (1 m aside, 3 m up) before vehicle 2 (2 m aside, 0.8 m up)
    assert slots3d[0][0] == pytest.approx([2.0, 0.0, -1.8])
    assert slots[0][0] == pytest.approx([0.0, 1.0, -4.0]) and slots[1][0] == pytest.approx([2.0, 0.0, -1.8])
    assert pred[1][2] == pytest.approx(-1.8)
