import numpy as np
import pytest

from flight.reference import MinJerk, peak

Z = np.zeros(3)


def test_rest_to_rest_without_acceleration_limit_is_1875_d_over_vmax():
    t = MinJerk.plan(0.0, Z, Z, Z, np.array([4.0, 0.0, 0.0]), v_max_mps=2.0, a_ref_mps2=100.0)
    assert t.duration_s == pytest.approx(1.875 * 4.0 / 2.0, rel=1e-4)
    v_pk, _ = peak(t)
    assert v_pk == pytest.approx(2.0, rel=1e-3)


def test_boundary_conditions_and_hold_after_the_end():
    v0, a0 = np.array([0.5, -0.3, 0.1]), np.array([0.2, 0.0, -0.1])
    goal = np.array([3.0, 2.0, -2.0])
    t = MinJerk.plan(10.0, Z, v0, a0, goal, v_max_mps=2.0, a_ref_mps2=3.0)
    p, v, a = t.sample([10.0, t.end_s, t.end_s + 5.0])
    np.testing.assert_allclose(p[0], Z, atol=1e-12)
    np.testing.assert_allclose(v[0], v0, atol=1e-12)
    np.testing.assert_allclose(a[0], a0, atol=1e-12)
    for k in (1, 2):
        np.testing.assert_allclose(p[k], goal, atol=1e-9)
        np.testing.assert_allclose(v[k], Z, atol=1e-9)


@pytest.mark.parametrize("d", [0.3, 2.0, 8.0])
def test_limits_hold_and_duration_is_the_smallest(d):
    goal = np.array([d, 0.0, 0.0])
    t = MinJerk.plan(0.0, Z, Z, Z, goal, v_max_mps=2.0, a_ref_mps2=3.0, t_min_s=0.5)
    v_pk, a_pk = peak(t, 400)
    assert v_pk <= 2.0 * 1.01 and a_pk <= 3.0 * 1.01
    if t.duration_s > 0.5 + 1e-6:  # a shorter plan must break a limit
        from flight.reference import _coefficients
        shorter = MinJerk(0.0, t.duration_s * 0.97, _coefficients(Z, Z, Z, goal, t.duration_s * 0.97), goal)
        v2, a2 = peak(shorter, 400)
        assert v2 > 2.0 or a2 > 3.0


def test_fast_start_keeps_its_speed_as_the_limit():
    v0 = np.array([3.0, 0.0, 0.0])
    t = MinJerk.plan(0.0, Z, v0, Z, np.array([0.0, 4.0, 0.0]), v_max_mps=2.0, a_ref_mps2=3.0)
    v_pk, _ = peak(t, 400)
    assert v_pk <= 3.0 * 1.01


def test_initial_acceleration_that_breaks_every_limit_still_plans():
    t = MinJerk.plan(0.0, Z, np.array([2.0, 0, 0]), np.array([6.0, 0, 0]), np.array([1.0, 0, 0]),
                     v_max_mps=2.0, a_ref_mps2=3.0)
    p, v, _ = t.sample(t.end_s)
    np.testing.assert_allclose(p[0], [1.0, 0, 0], atol=1e-9)


def test_non_finite_input_is_rejected():
    with pytest.raises(ValueError):
        MinJerk.plan(0.0, Z, Z, Z, np.array([np.nan, 0, 0]), v_max_mps=2.0, a_ref_mps2=3.0)
    with pytest.raises(ValueError):
        MinJerk.plan(0.0, Z, Z, Z, np.array([1.0, 0, 0]), v_max_mps=0.0, a_ref_mps2=3.0)
