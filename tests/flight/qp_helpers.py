"""Shared by the QP-path tests: one hover step, and a closed loop that gives two solvers the same QPs."""

import numpy as np

from flight.reference import MinJerk
from flight.safety import design

D = design()
FENCE = (np.array([-50.0, -50.0, -30.0]), np.array([50.0, 50.0, 1.0]))


def hover() -> np.ndarray:
    """Level at 2 m altitude, at rest."""
    x = np.zeros(13)
    x[6], x[2] = 1.0, -2.0
    return x


def step(m, target_n: float = 0.0, slots=(), d=None):
    """One step from hover toward a reference standing target_n metres north."""
    x, n = hover(), m.cfg.nodes
    xr = np.tile(x, (n + 1, 1))
    xr[:, 0] = target_n
    d = np.zeros(3) if d is None else d
    return m.step(x, xr, np.full((n, 4), m.hover_u_n), m.neighbour_rows(list(slots)), d, *FENCE,
                  (D.k0, D.k1, D.p1), 0.01)


def fly_both(conic, direct, slots_at, steps, goal=(8.0, 0.0, -2.0)):
    """Closed loop on the conic solution; the direct solver gets the same linearization point each
    step, so every QP is the same for both. Returns the per-step (conic, direct) results."""
    return fly(conic, slots_at, steps, goal, followers=(direct,))


def fly(lead, slots_at, steps, goal=(8.0, 0.0, -2.0), followers=()):
    """Closed loop on ``lead``'s solution from hover toward ``goal``; each follower is stepped from the
    lead's linearization point. Returns the per-step tuples (lead, *followers) of results."""
    n = lead.cfg.nodes
    x = hover()
    ref = MinJerk.plan(0.0, x[:3], x[3:6], np.zeros(3), np.asarray(goal), v_max_mps=2.0, a_ref_mps2=3.0)
    for m in (lead, *followers):
        m.w_bar = None
    out = []
    for k in range(steps):
        p_ref, v_ref, _ = ref.sample(k * 0.01 + lead.stage_times_s())
        xr = np.zeros((n + 1, 13))
        xr[:, :3], xr[:, 3:6], xr[:, 6] = p_ref, v_ref, 1.0
        nb = lead.neighbour_rows(slots_at(k, x))
        results = tuple(m.step(x, xr, np.full((n, 4), m.hover_u_n), nb, np.zeros(3), *FENCE, (D.k0, D.k1, D.p1), 0.01)
                        for m in (lead, *followers))
        out.append(results)
        for m in followers:
            m.w_bar = None if lead.w_bar is None else lead.w_bar.copy()
        x = results[0].state_at(0.01, lead.cfg.dt_s)
    return out


def past_neighbours(seed: int = 4):
    """slots_at for fly_both: six neighbours beside the path, the nearest 0, 2 and 6 in turn (every built
    problem variant)."""
    rng = np.random.default_rng(seed)
    nb_pos = np.column_stack([rng.uniform(1.0, 7.0, 6), rng.choice([-1.2, 1.2], 6), np.full(6, -2.0)])

    def slots(k, x):
        count = (0, 2, 6)[k % 3]
        near = np.argsort(np.linalg.norm(nb_pos - x[:3], axis=1))[:count]
        return [(nb_pos[j], np.zeros(3), 0.02, 0.5, D.d_eff_m) for j in near]

    return slots
