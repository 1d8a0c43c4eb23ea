"""Imitation learning of GATP from the Hungarian expert (paper §V-A, docs/design.md §5).

Rollouts with scheduled sampling: at each step every robot moves to its own predicted
subgoal with probability beta, else to the expert's; beta steps 0.5 -> 0.667 -> 0.833 ->
1.0 at each quarter of training. Loss: mean over robots of sum over steps of
w ||s~ - s~*||^2, w = 1 + a1 exp(-a2 ||s~ - s~*||) (detached). Positions are detached
between steps. Adam, lr then lr_final for the last quarter. Neighbour and goal dropout and
small teams keep masked inputs in-distribution. Checkpoints every epoch (atomic), resumable,
deterministic for a given seed and thread count.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from learn.graph import flatten_graphs, graph_inputs
from learn.models import ModelSpec, Planner


@dataclass(frozen=True)
class TrainConfig:
    architecture: str = "gatp-f1"
    graphs: int = 10000
    robots: int = 10
    steps: int = 70  # N_t
    epochs: int = 80
    batch: int = 200
    lr: float = 6e-4
    lr_final: float = 1e-4
    alpha1: float = 5.0
    alpha2: float = 4.0
    betas: tuple[float, float, float, float] = (0.5, 0.667, 0.833, 1.0)
    small_team_fraction: float = 0.1  # graphs with 2..robots-1 robots
    drop_neighbour_p: float = 0.1
    drop_goal_p: float = 0.05
    world_m: float = 20.0
    d_safe_m: float = 0.5
    spatial_horizon_m: float = 4.0
    n_goals: int = 5
    n_robots_obs: int = 3
    seed: int = 1
    threads: int = 2
    # One Adam step per rollout step instead of one per batch. Positions are detached between
    # steps, so each step is already an independent supervised batch; the CPU-sized runs need the
    # updates (the paper scale makes 4000, a reduced run per batch only 400). docs/planner.md.
    step_every_rollout_step: bool = False
    model: ModelSpec = field(default_factory=ModelSpec)

    def __post_init__(self) -> None:
        if self.graphs < self.batch or self.epochs < 1 or self.steps < 1 or self.robots < 2:
            raise ValueError("need graphs >= batch, epochs >= 1, steps >= 1, robots >= 2")
        if self.model.architecture != self.architecture:
            object.__setattr__(self, "model", ModelSpec(**{**self.model.as_dict(), "architecture": self.architecture}))

    def beta(self, epoch: int) -> float:
        return self.betas[min(3, epoch * 4 // self.epochs)]

    def lr_at(self, epoch: int) -> float:
        return self.lr_final if epoch >= self.epochs - max(1, self.epochs // 4) else self.lr


def _scenarios(cfg: TrainConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    from sim.planning import PlanningParams, random_scenario

    rng = np.random.default_rng(cfg.seed)
    params = PlanningParams(world_m=cfg.world_m, d_safe_m=cfg.d_safe_m)
    out = []
    for _ in range(cfg.graphs):
        n = cfg.robots
        if rng.random() < cfg.small_team_fraction:
            n = int(rng.integers(2, cfg.robots))
        out.append(random_scenario(n, rng, params))
    return out


def _expert_tilde(pos: np.ndarray, goals: np.ndarray, valid: np.ndarray, s_p: float) -> np.ndarray:
    """Expert targets s~* = clamp_norm(g* - p, S_p) / S_p per graph (padding robots: 0)."""
    from sim.planning import clamp_norm, hungarian_targets

    out = np.zeros_like(pos)
    for b in range(pos.shape[0]):
        k = int(valid[b].sum())
        tgt = hungarian_targets(pos[b, :k], goals[b, :k])
        out[b, :k] = clamp_norm(tgt - pos[b, :k], s_p) / s_p
    return out


def _pad_batch(scen: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Graphs of different sizes padded to the largest: padding robots are parked far away."""
    n = max(len(s) for s, _ in scen)
    b = len(scen)
    pos = np.zeros((b, n, 2))
    goals = np.zeros((b, n, 2))
    valid = np.zeros((b, n), dtype=bool)
    for i, (s, g) in enumerate(scen):
        k = len(s)
        pos[i, :k], goals[i, :k], valid[i, :k] = s, g, True
        pos[i, k:] = 1e4 + 100.0 * np.arange(n - k)[:, None]  # never anyone's nearest
        goals[i, k:] = -1e4 - 100.0 * np.arange(n - k)[:, None]
    return pos, goals, valid


class Trainer:
    def __init__(self, cfg: TrainConfig, out_dir: str | Path) -> None:
        self.cfg = cfg
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.model = Planner(cfg.model)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr)
        self.epoch = 0
        self.history: list[dict] = []
        self.scenarios = _scenarios(cfg)
        ckpt = self.out / "checkpoint.pt"
        if ckpt.exists():
            state = torch.load(ckpt, weights_only=False)
            if state["config"] != asdict(cfg):
                raise ValueError(f"{ckpt} was written with another training config; use a fresh --out folder")
            self.model.load_state_dict(state["model"])
            self.opt.load_state_dict(state["optimizer"])
            self.epoch = state["epoch"]
            self.history = state["history"]
            torch.set_rng_state(state["torch_rng"])
            print(f"[train] resuming {cfg.architecture} at epoch {self.epoch}/{cfg.epochs}", flush=True)

    def _save(self) -> None:
        tmp = self.out / "checkpoint.pt.tmp"
        torch.save({"config": asdict(self.cfg), "model": self.model.state_dict(), "optimizer": self.opt.state_dict(),
                    "epoch": self.epoch, "history": self.history, "torch_rng": torch.get_rng_state()}, tmp)
        os.replace(tmp, self.out / "checkpoint.pt")

    def _batch_loss(self, scen: list, beta: float, rng: np.random.Generator) -> float:
        cfg = self.cfg
        pos_np, goals_np, valid = _pad_batch(scen)
        goals = torch.tensor(goals_np, dtype=torch.float32)
        valid_t = torch.tensor(valid)
        n_valid = float(valid.sum())
        total = 0.0
        s_p = cfg.spatial_horizon_m
        for _ in range(cfg.steps):
            pos = torch.tensor(pos_np, dtype=torch.float32)
            # padding goals are nobody's; real ones are hidden from a robot with drop_goal_p
            goal_valid = torch.tensor((rng.random((*valid.shape, valid.shape[1])) >= cfg.drop_goal_p)
                                      & valid[:, None, :])
            obs, idx, mask = graph_inputs(pos, goals, world_m=cfg.world_m, n_goals=cfg.n_goals,
                                          n_robots=cfg.n_robots_obs, neighbours=cfg.model.neighbours,
                                          goal_valid=goal_valid, robot_valid=valid_t)
            mask = mask * torch.tensor(rng.random(mask.shape) >= cfg.drop_neighbour_p, dtype=mask.dtype)
            o, i, m = flatten_graphs(obs, idx, mask)
            pred = self.model.forward_graph(o, i, m).reshape(pos.shape)
            target = torch.tensor(_expert_tilde(pos_np, goals_np, valid, s_p), dtype=torch.float32)
            err = (pred - target).norm(dim=-1)
            w = (1.0 + cfg.alpha1 * torch.exp(-cfg.alpha2 * err)).detach()
            loss = (w * err ** 2 * valid_t).sum() / n_valid
            loss.backward()
            if cfg.step_every_rollout_step:
                self.opt.step()
                self.opt.zero_grad()
            total += float(loss.detach())
            with torch.no_grad():
                p = pred.numpy()
                nrm = np.linalg.norm(p, axis=-1, keepdims=True)
                own = pos_np + s_p * p * np.minimum(1.0, 1.0 / np.maximum(nrm, 1e-12))
                expert = pos_np + s_p * target.numpy()
                use_own = (rng.random(valid.shape) < beta)[..., None]
                pos_np = np.where(valid[..., None], np.where(use_own, own, expert), pos_np)
        return total

    def run(self, progress=sys.stdout, stop_after_epoch: int | None = None) -> dict:
        """Train to the configured epochs (or stop after ``stop_after_epoch``, e.g. to test resuming)."""
        cfg = self.cfg
        n_batches = cfg.graphs // cfg.batch
        t_start = time.monotonic()
        start_epoch = self.epoch
        while self.epoch < cfg.epochs:
            e = self.epoch
            for g in self.opt.param_groups:
                g["lr"] = cfg.lr_at(e)
            rng = np.random.default_rng([cfg.seed, e])
            order = rng.permutation(cfg.graphs)
            beta = cfg.beta(e)
            losses = []
            t_epoch = time.monotonic()
            for k in range(n_batches):
                self.opt.zero_grad()
                batch = [self.scenarios[j] for j in order[k * cfg.batch:(k + 1) * cfg.batch]]
                losses.append(self._batch_loss(batch, beta, rng))
                if not cfg.step_every_rollout_step:
                    self.opt.step()
                done = (e - start_epoch) * n_batches + k + 1
                left = (cfg.epochs - start_epoch) * n_batches - done
                eta = (time.monotonic() - t_start) / done * left
                print(f"\r[train] {cfg.architecture} epoch {e + 1}/{cfg.epochs} batch {k + 1}/{n_batches} "
                      f"beta {beta:.3f} loss {np.mean(losses):.4f}  ETA {eta / 60:5.1f} min", end="",
                      file=progress, flush=True)
            self.history.append({"epoch": e + 1, "loss": float(np.mean(losses)), "beta": beta, "lr": cfg.lr_at(e),
                                 "time_s": round(time.monotonic() - t_epoch, 1)})
            self.epoch += 1
            self._save()
            if stop_after_epoch is not None and self.epoch >= stop_after_epoch:
                break
        print(file=progress)
        # A resumed run's time is the sum over every session's epochs, not this process's alone;
        # checkpoints written before epochs carried their time leave those epochs out (and say so).
        timed = [h["time_s"] for h in self.history if "time_s" in h]
        return {"epochs": cfg.epochs, "final_loss": self.history[-1]["loss"],
                "train_time_s": round(sum(timed), 1), "timed_epochs": len(timed)}


def config_record(cfg: TrainConfig) -> dict:
    """The config as a bundle's manifest records it (JSON types: tuples become lists)."""
    return json.loads(json.dumps(asdict(cfg)))


def load_train_config(path: str | None, base: dict | None = None, **overrides) -> TrainConfig:
    """The [train] table of ``path`` (or ``base``, e.g. a bundle's recorded config), with overrides."""
    from agent.configtree import build, load_toml

    data = dict(load_toml(path).get("train", {})) if path else dict(base or {})
    data.update({k: v for k, v in overrides.items() if v is not None})
    return build(TrainConfig, data, "train")


def main(argv: list[str]) -> int:
    import argparse

    from agent.configtree import ConfigError

    p = argparse.ArgumentParser(prog="swarmd train", description=__doc__)
    p.add_argument("--config", help="TOML file with a [train] table")
    p.add_argument("--out", required=True, help="run folder: checkpoints, then the exported bundle in OUT/bundle")
    p.add_argument("--epochs", type=int)
    p.add_argument("--graphs", type=int)
    p.add_argument("--architecture", choices=["gatp-f1", "gcn-f1", "gatp-f2"])
    p.add_argument("--seed", type=int)
    p.add_argument("--export-only", action="store_true",
                   help="export OUT's last checkpoint to OUT/bundle-epoch<E> without training (to evaluate an "
                        "unfinished run; the run itself resumes later with the same command minus this flag)")
    p.add_argument("--verify", metavar="BUNDLE",
                   help="rerun the first --verify-epochs epochs of BUNDLE's training (its recorded config unless "
                        "--config is given) in a fresh OUT and compare the per-epoch losses with the bundle's; exit 1 "
                        "if they diverge")
    p.add_argument("--verify-epochs", type=int, default=2)
    args = p.parse_args(argv)
    overrides = dict(epochs=args.epochs, graphs=args.graphs, architecture=args.architecture, seed=args.seed)
    if args.verify:
        return _verify(args, overrides)
    try:
        cfg = load_train_config(args.config, **overrides)
    except ConfigError as e:
        print(f"swarmd train: config error: {e}", file=sys.stderr)
        return 2
    try:
        trainer = Trainer(cfg, args.out)
    except ValueError as e:
        print(f"swarmd train: {e}", file=sys.stderr)
        return 2
    from learn.export import export_bundle

    if args.export_only:
        if trainer.epoch == 0:
            print(f"swarmd train: no checkpoint in {args.out} to export", file=sys.stderr)
            return 2
        # a partial run's bundle says so: its manifest carries the epochs done, not the configured ones
        result = {"epochs": trainer.epoch, "epochs_configured": cfg.epochs, "partial": trainer.epoch < cfg.epochs,
                  "final_loss": trainer.history[-1]["loss"]}
        out = Path(args.out) / f"bundle-epoch{trainer.epoch}"
    else:
        result = trainer.run()
        out = Path(args.out) / "bundle"
    training = {"config": config_record(cfg), **result, "history": trainer.history}
    bundle = export_bundle(trainer.model.eval(), out, world_m=cfg.world_m, n_goals=cfg.n_goals,
                           n_robots=cfg.n_robots_obs, spatial_horizon_m=cfg.spatial_horizon_m, training=training)
    print(f"[train] bundle written to {bundle}")
    return 0


def _verify(args, overrides: dict) -> int:
    from agent.configtree import ConfigError
    from agent.gatp import BundleError
    from learn.verify import compare_history, config_differences, format_checks, recorded_training

    try:
        training = recorded_training(args.verify)
        cfg = load_train_config(args.config, base=training["config"], **overrides)
    except BundleError as e:
        print(f"swarmd train: {e}", file=sys.stderr)
        return 2
    except ConfigError as e:
        print(f"swarmd train: config error: {e}", file=sys.stderr)
        return 2
    diffs = config_differences(training["config"], config_record(cfg))
    if diffs:
        print(f"swarmd train: {args.verify} was trained with another config:\n  " + "\n  ".join(diffs),
              file=sys.stderr)
        return 2
    epochs = min(args.verify_epochs, len(training["history"]))
    if epochs < 1:
        print("swarmd train: --verify-epochs must be >= 1", file=sys.stderr)
        return 2
    if (Path(args.out) / "checkpoint.pt").exists():
        print(f"swarmd train: {args.out} already holds a run; --verify needs a fresh --out folder", file=sys.stderr)
        return 2
    trainer = Trainer(cfg, args.out)
    trainer.run(stop_after_epoch=epochs)
    checks = compare_history(training["history"], trainer.history)
    print(format_checks(checks))
    if all(c.ok for c in checks):
        print(f"[train] the first {epochs} epochs reproduce {args.verify}'s recorded losses")
        return 0
    print(f"swarmd train: this run diverges from {args.verify}'s training (see the table)", file=sys.stderr)
    return 1


__all__ = ["TrainConfig", "Trainer", "main"]
