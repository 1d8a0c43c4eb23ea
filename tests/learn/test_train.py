"""Training: learns something, checkpoints every epoch, resumes, is deterministic, exports."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from agent.configtree import ConfigError
from learn.graph import flatten_graphs, graph_inputs
from learn.train import TrainConfig, Trainer, load_train_config

TINY = dict(graphs=8, batch=4, steps=6, epochs=2, robots=4, threads=1)


def test_loss_drops(tmp_path):
    # expert rollouts, no dropout: the states are fixed, so the loss must fall
    cfg = TrainConfig(**{**TINY, "epochs": 8, "betas": (0.0,) * 4, "lr": 3e-3, "lr_final": 3e-3,
                         "drop_neighbour_p": 0.0, "drop_goal_p": 0.0})
    t = Trainer(cfg, tmp_path / "a")
    result = t.run()
    assert t.history[-1]["loss"] < 0.95 * t.history[0]["loss"]
    assert result["epochs"] == 8 and (tmp_path / "a" / "checkpoint.pt").exists()


def test_checkpoint_resume_is_exact(tmp_path):
    straight = Trainer(TrainConfig(**TINY), tmp_path / "s")
    straight.run()
    first = Trainer(TrainConfig(**TINY), tmp_path / "r")
    first.run(stop_after_epoch=1)
    assert first.epoch == 1
    resumed = Trainer(TrainConfig(**TINY), tmp_path / "r")
    assert resumed.epoch == 1
    result = resumed.run()
    # the run's time covers the first process's epoch too, not only the resumed one's
    assert result["timed_epochs"] == 2
    assert result["train_time_s"] >= first.history[0]["time_s"] + resumed.history[1]["time_s"] - 0.1
    for p, q in zip(straight.model.parameters(), resumed.model.parameters()):
        assert torch.allclose(p, q)
    with pytest.raises(ValueError, match="another training config"):
        Trainer(TrainConfig(**{**TINY, "seed": 9}), tmp_path / "r")


def test_graph_inputs_match_numpy_observation():
    from agent.observation import ObservationSpec, build_observations, neighbour_graph

    rng = np.random.default_rng(2)
    robots, goals = rng.uniform(0, 20, (7, 2)), rng.uniform(0, 20, (7, 2))
    obs, idx, mask = graph_inputs(torch.tensor(robots)[None], torch.tensor(goals)[None], world_m=20.0, n_goals=5,
                                  n_robots=3, neighbours=2)
    assert np.allclose(obs[0].numpy(), build_observations(ObservationSpec(), robots, goals), atol=1e-12)
    ref_idx, ref_mask = neighbour_graph(robots, 2)
    assert np.array_equal(idx[0].numpy(), ref_idx) and np.array_equal(mask[0].numpy(), ref_mask)
    o, i, m = flatten_graphs(obs.repeat(2, 1, 1), idx.repeat(2, 1, 1), mask.repeat(2, 1, 1))
    assert o.shape == (14, 26) and int(i[7:].min()) >= 7


def test_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="architecture must be one of"):
        load_train_config(None, architecture="transformer")
    f = tmp_path / "t.toml"
    f.write_text("[train]\nepochs = 0\n")
    with pytest.raises(ConfigError, match="epochs >= 1"):
        load_train_config(str(f))
    r = subprocess.run([sys.executable, "-m", "agent.cli", "train", "--out", str(tmp_path / "x"), "--config", str(f)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "config error" in r.stderr and "Traceback" not in r.stderr


def test_cli_trains_and_exports_a_loadable_bundle(tmp_path):
    from agent.gatp import GatpRuntime

    f = tmp_path / "t.toml"
    f.write_text("[train]\n" + "\n".join(f"{k} = {v}" for k, v in TINY.items()) + '\narchitecture = "gcn-f1"\n')
    r = subprocess.run([sys.executable, "-m", "agent.cli", "train", "--config", str(f), "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rt = GatpRuntime.load(tmp_path / "run" / "bundle")
    assert rt.info.architecture == "gcn-f1"
    assert rt.info.manifest["training"]["epochs"] == 2
    assert rt.swarm(np.zeros((3, 2)) + [[1, 1], [5, 5], [9, 9]], np.ones((3, 2))).shape == (3, 2)


def test_export_only_exports_an_unfinished_run_and_leaves_it_resumable(tmp_path):
    from agent.gatp import GatpRuntime

    f = tmp_path / "t.toml"
    f.write_text("[train]\n" + "\n".join(f"{k} = {v}" for k, v in TINY.items()) + "\n")
    cmd = [sys.executable, "-m", "agent.cli", "train", "--config", str(f), "--out", str(tmp_path / "run")]
    r = subprocess.run(cmd + ["--export-only"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no checkpoint" in r.stderr and "Traceback" not in r.stderr
    t = Trainer(TrainConfig(**TINY), tmp_path / "run")
    t.run(stop_after_epoch=1)
    r = subprocess.run(cmd + ["--export-only"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "run" / "bundle").exists()  # the finished run's bundle name stays free
    rt = GatpRuntime.load(tmp_path / "run" / "bundle-epoch1")
    training = rt.info.manifest["training"]
    assert training["epochs"] == 1 and training["epochs_configured"] == 2 and training["partial"] is True
    # the bundle holds the checkpoint's weights, not a fresh model's
    obs = np.random.default_rng(0).uniform(0, 0.5, rt.info.obs_dim).astype(np.float32)
    with torch.no_grad():
        ref = t.model.encode(torch.tensor(obs)[None]).numpy().ravel()
    assert np.abs(np.asarray(rt.encode(obs)).ravel() - ref).max() <= 1e-5
    # exporting left the checkpoint as it was: the run resumes from epoch 1 and finishes
    t2 = Trainer(TrainConfig(**TINY), tmp_path / "run")
    assert t2.epoch == 1
    t2.run()
    assert t2.epoch == 2


def test_same_config_reproduces_the_same_weights(tmp_path):
    a = Trainer(TrainConfig(**TINY), tmp_path / "a")
    a.run()
    b = Trainer(TrainConfig(**TINY), tmp_path / "b")
    b.run()
    assert all(torch.equal(p, q) for p, q in zip(a.model.parameters(), b.model.parameters()))


def test_padding_robots_and_goals_are_masked_not_huge():
    from learn.train import _pad_batch

    rng = np.random.default_rng(0)
    small = (rng.uniform(0, 20, (3, 2)), rng.uniform(0, 20, (3, 2)))
    full = (rng.uniform(0, 20, (6, 2)), rng.uniform(0, 20, (6, 2)))
    pos, goals, valid = _pad_batch([small, full])
    valid_t = torch.tensor(valid)
    goal_valid = valid_t[:, None, :].expand(2, 6, 6)
    obs, idx, mask = graph_inputs(torch.tensor(pos), torch.tensor(goals), world_m=20.0, n_goals=5, n_robots=3,
                                  neighbours=2, goal_valid=goal_valid, robot_valid=valid_t)
    real = obs[0, :3]
    assert float(real[:, 2:].abs().max()) <= 1.0  # no offset to a padding robot or goal
    assert real[:, 12:17].sum(-1).tolist() == [3.0, 3.0, 3.0]  # 3 real goals seen, 2 masked
    assert real[:, 23:26].sum(-1).tolist() == [2.0, 2.0, 2.0]  # 2 other real robots
    assert set(idx[0, :3][mask[0, :3] > 0.5].tolist()) <= {0, 1, 2}


def test_verify_reruns_the_first_epochs_and_catches_divergence(tmp_path):
    import json

    f = tmp_path / "t.toml"
    f.write_text("[train]\n" + "\n".join(f"{k} = {v}" for k, v in TINY.items()) + "\n")
    train = [sys.executable, "-m", "agent.cli", "train"]
    r = subprocess.run(train + ["--config", str(f), "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    bundle = tmp_path / "run" / "bundle"

    def verify(out, *extra):
        return subprocess.run(train + ["--verify", str(bundle), "--out", str(tmp_path / out), *extra],
                              capture_output=True, text=True, timeout=120)

    # the bundle's recorded config is used when none is given; one epoch is compared
    r = verify("v1", "--verify-epochs", "1")
    assert r.returncode == 0, r.stderr
    assert "| 1 |" in r.stdout and "same" in r.stdout and "DIVERGED" not in r.stdout
    # a fresh folder is required: a second verify into the same one is refused, not resumed
    r = verify("v1")
    assert r.returncode == 2 and "fresh --out" in r.stderr
    # another config is named key by key before anything trains
    r = verify("v2", "--seed", "9")
    assert r.returncode == 2 and "seed: bundle 1, this config 9" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "v2" / "checkpoint.pt").exists()
    # a recorded loss the rerun does not reproduce is a divergence, exit 1
    mf = bundle / "manifest.json"
    m = json.loads(mf.read_text())
    m["training"]["history"][1]["loss"] *= 1.01
    mf.write_text(json.dumps(m))
    r = verify("v3")
    assert r.returncode == 1 and "DIVERGED" in r.stdout and "diverges" in r.stderr
    # not a bundle: a clear error
    r = subprocess.run(train + ["--verify", str(tmp_path), "--out", str(tmp_path / "v4")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "manifest.json" in r.stderr and "Traceback" not in r.stderr
