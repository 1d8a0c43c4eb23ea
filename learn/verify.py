"""``swarmd train --verify BUNDLE``: does this machine reproduce a bundle's training run?

A full rerun of a shipped configuration takes 10-25 minutes here (hours for the paper-scale
one); the first epochs of it take a minute and already exercise everything that decides the
weights: the scenario seeds, the expert, the rollouts, the dropout draws and the optimiser.
Training is deterministic (seeded numpy and torch generators, per-epoch streams, RNG state in
the checkpoint), so a rerun that matches the bundle's recorded per-epoch losses over those
epochs is on the same trajectory; one that does not has diverged (other code, config or
library versions) and will not land within a coverage point of the bundle except by luck.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from agent.gatp import BundleError, read_manifest

# Same code and torch build on another CPU can round differently (vector width), so a few
# ulps of drift is not divergence; a real divergence shows at the first epoch's third digit.
LOSS_REL_TOL = 1e-4


@dataclass(frozen=True)
class EpochCheck:
    epoch: int
    bundle_loss: float
    rerun_loss: float

    @property
    def rel_diff(self) -> float:
        return abs(self.rerun_loss - self.bundle_loss) / max(abs(self.bundle_loss), 1e-12)

    @property
    def ok(self) -> bool:
        return self.rel_diff <= LOSS_REL_TOL


def recorded_training(bundle_dir: str | Path) -> dict:
    """The bundle's training record (config and per-epoch history), checksums verified."""
    training = read_manifest(bundle_dir).manifest.get("training") or {}
    if not training.get("history") or "config" not in training:
        raise BundleError(f"{bundle_dir}: the manifest has no training config and history to verify against")
    return training


def config_differences(recorded: dict, ours: dict) -> list[str]:
    """Keys where this config's record differs from the one the bundle was trained with."""
    keys = sorted(set(ours) | set(recorded))
    return [f"{k}: bundle {recorded.get(k)!r}, this config {ours.get(k)!r}" for k in keys
            if recorded.get(k) != ours.get(k)]


def compare_history(recorded: list[dict], rerun: list[dict]) -> list[EpochCheck]:
    by_epoch = {h["epoch"]: h["loss"] for h in recorded}
    return [EpochCheck(h["epoch"], float(by_epoch[h["epoch"]]), float(h["loss"]))
            for h in rerun if h["epoch"] in by_epoch]


def format_checks(checks: list[EpochCheck]) -> str:
    lines = ["| epoch | bundle loss | rerun loss | relative difference | |", "|---|---|---|---|---|"]
    for c in checks:
        lines.append(f"| {c.epoch} | {c.bundle_loss:.10f} | {c.rerun_loss:.10f} | {c.rel_diff:.2e} | "
                     f"{'same' if c.ok else 'DIVERGED'} |")
    return "\n".join(lines)


__all__ = ["EpochCheck", "LOSS_REL_TOL", "compare_history", "config_differences", "format_checks",
           "recorded_training"]
