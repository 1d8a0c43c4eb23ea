"""Untrained planner bundles for tests that check plumbing, not planning quality."""

import torch

from learn.export import export_bundle
from learn.models import ModelSpec, Planner


def random_bundle(directory, seed: int, architecture: str = "gatp-f1"):
    """(planner in eval mode, bundle dir) with weights scaled 2x so outputs are not trivially near zero."""
    torch.manual_seed(seed)
    planner = Planner(ModelSpec(architecture=architecture))
    with torch.no_grad():
        for p in planner.parameters():
            p.mul_(2.0)
    d = export_bundle(planner, directory, world_m=20.0, n_goals=5, n_robots=3, spatial_horizon_m=4.0)
    return planner.eval(), d
