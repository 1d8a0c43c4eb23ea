"""The direct QP driver (flight/hpipm_qp.c) against CasADi's conic('hpipm') on the same QPs."""

import logging

import casadi as ca
import numpy as np
import pytest

import flight.hpipm_direct as hd
from flight.nmpc import EcbfNmpc, NmpcConfig

from .qp_helpers import D, fly_both, hover, past_neighbours, step


@pytest.fixture(scope="module")
def pair():
    return EcbfNmpc(cfg=NmpcConfig(qp_interface="casadi")), EcbfNmpc(cfg=NmpcConfig(qp_interface="direct"))


def test_the_direct_path_builds_its_driver(pair):
    conic, direct = pair
    assert direct.how.startswith("direct-") and conic.how in ("compiled", "cached")


def test_same_qp_same_solution_past_neighbours(pair):
    conic, direct = pair
    steps = fly_both(conic, direct, past_neighbours(), 90)
    for a, b in steps:
        assert a.ok and b.ok and b.status == "SUCCESS"
        assert a.qp_iterations == b.qp_iterations
        np.testing.assert_allclose(b.x_traj, a.x_traj, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.u_traj, a.u_traj, rtol=0, atol=1e-9)
        assert a.ecbf_rows_active == b.ecbf_rows_active
        assert b.qp_res_eq <= 1e-9 and b.qp_res_ineq <= 1e-9  # the rows the plan must meet, met
    assert max(a.ecbf_rows_active for a, _ in steps) == 6


def test_same_solution_when_the_exact_penalty_slack_is_needed(pair):
    conic, direct = pair
    # a neighbour already inside d_eff and closing: no safe plan exists, the slack must carry it
    inside = [(np.array([0.3, 0.0, -2.0]), np.array([-1.0, 0.0, 0.0]), 0.0, 1.0, D.d_eff_m)]
    steps = fly_both(conic, direct, lambda k, x: inside, 10)
    a, b = steps[-1]
    assert a.ok and b.ok and a.slack_max > 1e-3
    assert b.slack_max == pytest.approx(a.slack_max, abs=1e-9)
    np.testing.assert_allclose(b.u_traj, a.u_traj, rtol=0, atol=1e-9)


def test_an_iteration_limit_is_a_failed_solve_on_both_paths():
    cfg = dict(hpipm_iter_max=1)
    for kind in ("casadi", "direct"):
        m = EcbfNmpc(cfg=NmpcConfig(qp_interface=kind, **cfg))
        r = step(m, 3.0)
        assert not r.ok, kind
        assert m.w_bar is not None and np.all(np.isfinite(m.w_bar))  # a failed solve leaves the warm start alone
    assert r.status == "MAX_ITER"


def test_a_solution_that_misses_its_rows_is_not_flown(monkeypatch):
    m = EcbfNmpc(cfg=NmpcConfig(qp_interface="direct"))
    good = step(m, 3.0)
    assert good.ok and good.qp_res_ineq <= m.cfg.qp_residual_max
    for p in m._problems:
        real = p.direct.solve

        def off_by(*a, real=real):  # what hpipm would report for a plan 1 mm/s^2 short of an ECBF row
            code, dw, info = real(*a)
            info[3] = 1e-3
            return code, dw, info

        monkeypatch.setattr(p.direct, "solve", off_by)
    shifted = m.clone()
    shifted.w_bar = m.w_bar.copy()
    shifted._shift(0.01)
    r = step(m, 3.0)
    assert not r.ok and r.status == "RESIDUAL"
    np.testing.assert_array_equal(m.w_bar, shifted.w_bar)  # moved along for the elapsed time; the QP step not taken


def test_nan_in_the_data_is_a_failed_solve_not_a_crash(pair):
    _, direct = pair
    direct.w_bar = None
    step(direct)
    r = step(direct, d=np.full(3, np.nan))  # a NaN disturbance estimate reaches the dynamics rows
    assert not r.ok and r.status != "SUCCESS"
    assert np.all(np.isfinite(direct.w_bar))  # the NaN step was not taken


def test_without_hpipm_it_falls_back_to_casadis_conic(monkeypatch, tmp_path, caplog):
    monkeypatch.setattr(hd, "casadi_dir", lambda: tmp_path)
    with caplog.at_level(logging.WARNING, logger="swarmd.nmpc"):
        m = EcbfNmpc(cfg=NmpcConfig(qp_interface="direct"))
    assert not m.how.startswith("direct") and "conic" in caplog.text


def test_a_driver_that_will_not_load_falls_back_too(monkeypatch, caplog):
    def refuse(path):
        raise OSError(f"{path}: cannot open shared object file")

    monkeypatch.setattr(hd.ctypes, "CDLL", refuse)
    with caplog.at_level(logging.WARNING, logger="swarmd.nmpc"):
        m = EcbfNmpc(cfg=NmpcConfig(qp_interface="direct"))
    assert not m.how.startswith("direct") and "loading" in caplog.text


def _maps_problem():
    m = EcbfNmpc(cfg=NmpcConfig(nodes=4, max_neighbours=1), compile=False)
    from flight.nmpc import _build
    fn, kinds, sp = _build(m.af, m.cfg, m.lay, 1)
    ng = [0] + [3] * 3 + [1]
    return fn, np.array(kinds) == "eq", ng, sp


def test_index_maps_place_every_nonzero():
    fn, is_eq, ng, sp = _maps_problem()
    maps = hd.index_maps(sp, is_eq, ng, 13, 5)
    # every nonzero has a block slot except the dynamics' -I, one per state of stages 1..N
    assert np.count_nonzero(maps.jac_dst < 0) == 4 * 13
    placed = maps.jac_dst[maps.jac_dst >= 0]
    assert len(np.unique(placed)) == len(placed) and placed.max() < maps.blk_size
    assert np.all((maps.g_b >= 0) == is_eq) and np.all((maps.g_gen >= 0) == ~is_eq)
    assert sorted(maps.g_gen[maps.g_gen >= 0]) == list(range(sum(ng)))


def test_index_maps_refuse_a_problem_not_of_ocp_form():
    fn, is_eq, ng, sp = _maps_problem()
    with pytest.raises(ValueError, match="order"):
        hd.index_maps(sp, is_eq[::-1], ng, 13, 5)
    coupled = ca.Sparsity(sp)
    coupled.enlarge(sp.size1(), sp.size2(), list(range(sp.size1())), list(range(sp.size2())))
    extra = ca.Sparsity.triplet(sp.size1(), sp.size2(), [13], [sp.size2() - 1])  # a stage-0 row on x_N
    with pytest.raises(ValueError, match="depends on variable"):
        hd.index_maps(coupled + extra, is_eq, ng, 13, 5)


def test_qp_interface_is_validated():
    with pytest.raises(ValueError, match="qp_interface"):
        NmpcConfig(qp_interface="fast")
    with pytest.raises(ValueError, match="qp_residual_max"):
        NmpcConfig(qp_residual_max=-1.0)


def test_clones_share_the_driver_safely_across_threads(pair):
    import threading

    _, direct = pair
    slot = (np.array([1.5, 0.3, -2.0]), np.zeros(3), 0.0, 0.5, D.d_eff_m)

    def run(m, target, out):
        m.w_bar = None
        for _ in range(25):
            out.append(step(m, target, [slot]).u_traj.copy())

    alone = {t: [] for t in (1.0, 3.0)}
    for t, out in alone.items():
        run(direct.clone(), t, out)
    together = {t: [] for t in (1.0, 3.0)}
    threads = [threading.Thread(target=run, args=(direct.clone(), t, out)) for t, out in together.items()]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for t in alone:
        np.testing.assert_array_equal(np.array(together[t]), np.array(alone[t]))


def test_the_controller_counts_failed_solves_by_reason():
    from flight.controller import ControllerConfig, FlightController

    ctrl = FlightController(ControllerConfig(nmpc=NmpcConfig(hpipm_iter_max=1)))
    x = hover()
    assert ctrl.set_subgoal(np.array([3.0, 0.0, -2.0]), 0.0, x)
    for k in range(5):
        sp = ctrl.tick(k * 0.01, x, k * 0.01, {}, k * 0.01)
        assert not sp.solved
    assert ctrl.stats["failed"] == 5 and ctrl.failed_by_status == {"MAX_ITER": 5}
