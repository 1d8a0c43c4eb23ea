"""The run folder's trajectory plot. The MCAP log is recorded while the run goes (agent/view.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_trajectories(path: Path, truth_pos: np.ndarray, plan, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(7, 7))
    if truth_pos.size:
        for i in range(truth_pos.shape[1]):
            ax.plot(truth_pos[:, i, 1], truth_pos[:, i, 0], lw=1)
            ax.plot(truth_pos[0, i, 1], truth_pos[0, i, 0], "k.", ms=4)
            ax.add_patch(Circle((truth_pos[-1, i, 1], truth_pos[-1, i, 0]), 0.25, fill=False, ls=":", lw=0.8))
    for k, st in enumerate(plan.stages):
        ax.plot(st.goals_ne_m[:, 1], st.goals_ne_m[:, 0], "x", ms=7, label=f"goals, stage {k + 1} ({st.task})")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ct = summary.get("coverage_time_s")
    md = summary.get("min_separation_m")
    ax.set_title(f"{', '.join(summary['mission']['stages'])} · coverage time "
                 f"{f'{ct:.1f} s' if ct is not None else 'incomplete'} · min separation "
                 f"{f'{md:.2f} m' if md is not None else '-'} (dotted: d_safe/2 around the final positions)",
                 fontsize=9)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
