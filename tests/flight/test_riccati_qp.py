"""swarmd's own Riccati IPM (flight/riccati_qp.c) against hpipm through CasADi's conic on the same QPs.

It is a different interior-point method from hpipm (its own start, step rule and exit test), so the
iterates are not the same; what must be the same is the optimum: the plan, to the accuracy both
exits give, and the rows the plan has to meet.
"""

import logging

import casadi as ca
import numpy as np
import pytest

import flight.hpipm_direct as hd
from flight.nmpc import EcbfNmpc, NmpcConfig

from .qp_helpers import D, fly_both, past_neighbours, step


@pytest.fixture(scope="module")
def pair():
    return EcbfNmpc(cfg=NmpcConfig(qp_interface="casadi")), EcbfNmpc(cfg=NmpcConfig(qp_interface="riccati"))


def test_it_is_the_default_and_builds_as_its_own_compiled_path(pair):
    _, ric = pair
    assert NmpcConfig().qp_interface == "riccati"
    assert ric.how.startswith("riccati-")
    assert all(p.direct is not None and p.direct.how in ("compiled", "cached") for p in ric._problems)


def test_if_it_will_not_build_hpipm_takes_over(monkeypatch, caplog):
    real = hd.shared_library

    def no_riccati(name, source, flags, directory=None):
        if name.endswith("_riccati"):
            return None, "interpreted"  # as a failed compile reports
        return real(name, source, flags, directory=directory)

    monkeypatch.setattr(hd, "shared_library", no_riccati)
    with caplog.at_level(logging.WARNING, logger="swarmd.nmpc"):
        m = EcbfNmpc(cfg=NmpcConfig(qp_interface="riccati"))
    assert m.how.startswith("direct-") and "trying hpipm" in caplog.text
    assert step(m, 1.0).ok


def test_same_optimum_as_hpipm_past_neighbours(pair):
    conic, ric = pair
    steps = fly_both(conic, ric, past_neighbours(), 90)
    worst_x = worst_u = 0.0
    for a, b in steps:
        assert a.ok and b.ok and b.status == "SUCCESS"
        assert b.qp_res_eq <= 1e-9 and b.qp_res_ineq <= 1e-9  # the rows the plan must meet, met
        assert a.ecbf_rows_active == b.ecbf_rows_active
        worst_x = max(worst_x, float(np.max(np.abs(b.x_traj - a.x_traj))))
        worst_u = max(worst_u, float(np.max(np.abs(b.u_traj - a.u_traj))))
    # the two exits leave different small errors in directions the cost barely sees (hpipm's speed_abs
    # exit has stationarity residuals up to ~1e-3 here); the optimum itself is compared below
    assert worst_x <= 5e-3 and worst_u <= 2e-2
    assert max(a.ecbf_rows_active for a, _ in steps) == 6


def test_same_cost_as_hpipm_on_the_same_qps(pair):
    """Both solvers on each QP of a closed loop past six neighbours: the same optimal cost, both feasible."""
    conic, ric = pair
    hp = EcbfNmpc(cfg=NmpcConfig(qp_interface="direct"))
    h_diag = np.asarray(ca.diag(conic._H)).ravel()
    nb = [(np.array([2.0 + j, (-1.0) ** j * 1.1, -2.0]), np.zeros(3), 0.02, 0.5, D.d_eff_m) for j in range(6)]
    qps = []
    for p in ric._problems:
        real = p.direct.solve

        def spy(*a, real=real, slots=p.slots):
            qps.append((slots, [np.array(x, copy=True) for x in a]))
            return real(*a)

        p.direct.solve = spy
    try:
        fly_both(conic, ric, lambda k, x: nb[: (0, 2, 6)[k % 3]], 60)
    finally:
        for p in ric._problems:
            del p.direct.solve
    solvers = [{p.slots: p.direct for p in m._problems} for m in (hp, ric)]
    worst = 0.0
    for slots, args in qps:
        grad = args[6]
        (ch, dh, ih), (cr, dr, ir) = (s[slots].solve(*args) for s in solvers)
        assert ch == 0 and cr == 0 and ir[2] <= 1e-9 and ir[3] <= 1e-9
        fh, fr = (0.5 * dw @ (h_diag * dw) + grad @ dw for dw in (dh, dr))
        worst = max(worst, abs(fr - fh) / (1.0 + abs(fh)))
    assert len(qps) == 60 and worst <= 5e-5


def test_same_slack_when_no_safe_plan_exists(pair):
    conic, ric = pair
    inside = [(np.array([0.3, 0.0, -2.0]), np.array([-1.0, 0.0, 0.0]), 0.0, 1.0, D.d_eff_m)]
    a, b = fly_both(conic, ric, lambda k, x: inside, 10)[-1]
    assert a.ok and b.ok and a.slack_max > 1e-3
    assert b.slack_max == pytest.approx(a.slack_max, rel=1e-4)
    np.testing.assert_allclose(b.u_traj, a.u_traj, rtol=0, atol=1e-3)


def _qp(m, slots=()):
    """The arguments of one direct solve at hover (after one step, so the warm start is set)."""
    step(m, 2.0, slots)
    seen = {}
    for p in m._problems:
        real = p.direct.solve

        def spy(*a, real=real, p=p):
            seen["args"], seen["direct"] = [np.array(x, copy=True) for x in a], p.direct
            return real(*a)

        p.direct.solve = spy
    try:
        step(m, 2.0, slots)
    finally:
        for p in m._problems:
            del p.direct.solve
    return seen["direct"], seen["args"]


def test_an_input_with_equal_bounds_is_held_exactly(pair):
    _, ric = pair
    direct, (w, nb, d, gains, lbx, ubx, grad) = _qp(ric)
    j = 3 * 18 + 13 + 1  # motor 2 of stage 3, held 0.4 N above its linearization point
    lbx, ubx = lbx.copy(), ubx.copy()
    lbx[j] = ubx[j] = 0.4
    code, dw, info = direct.solve(w, nb, d, gains, lbx, ubx, grad)
    assert code == 0 and dw[j] == 0.4
    assert info[2] <= 1e-9 and info[3] <= 1e-9


def test_a_free_initial_state_is_refused_not_solved(pair):
    _, ric = pair
    direct, (w, nb, d, gains, lbx, ubx, grad) = _qp(ric)
    lbx = lbx.copy()
    lbx[0] -= 0.1  # x_0 is the measured state: this solver substitutes it and refuses anything else
    code, dw, info = direct.solve(w, nb, d, gains, lbx, ubx, grad)
    assert hd.STATUS[code] == "X0_NOT_FIXED"


def test_an_iteration_limit_is_a_failed_solve():
    m = EcbfNmpc(cfg=NmpcConfig(qp_interface="riccati", hpipm_iter_max=1))
    r = step(m, 3.0)
    assert not r.ok and r.status == "MAX_ITER"
    assert m.w_bar is not None and np.all(np.isfinite(m.w_bar))


def test_nan_in_the_data_is_a_failed_solve_not_a_crash(pair):
    _, ric = pair
    ric.w_bar = None
    step(ric)
    r = step(ric, d=np.full(3, np.nan))
    assert not r.ok and r.status == "NAN_SOL"
    assert np.all(np.isfinite(ric.w_bar))


def test_without_a_compiler_it_falls_back_to_casadis_conic(monkeypatch):
    monkeypatch.setenv("SWARMD_NO_COMPILE", "1")
    m = EcbfNmpc(cfg=NmpcConfig(qp_interface="riccati"))
    assert m.how == "interpreted" and all(p.direct is None for p in m._problems)
    assert step(m, 1.0).ok


def test_the_build_is_keyed_on_the_cpu(monkeypatch, tmp_path):
    """-march=native code must not be loaded on another CPU from a copied cache."""
    keys = []
    real = hd.shared_library

    def spy(name, source, flags, directory=None):
        if name.endswith("_riccati"):
            keys.append(source)
        return None, "interpreted"

    monkeypatch.setattr(hd, "shared_library", spy)
    for cpu in ("cpu-a", "cpu-b"):
        monkeypatch.setattr(hd, "cpu_fingerprint", lambda cpu=cpu: cpu)
        EcbfNmpc(cfg=NmpcConfig(qp_interface="riccati", max_neighbours=1), cache_dir=tmp_path)
    assert real is not spy and len(keys) == 4 and keys[0] != keys[2] and keys[1] != keys[3]
