"""ONNX export: torch vs onnxruntime per stage, and decentralized vs centralized inference."""

import json
import shutil

import numpy as np
import pytest
import torch

from agent.gatp import BundleError, GatpRuntime, PlannerInputError
from agent.observation import ObservationSpec, build_observation, neighbour_graph
from learn.models import ARCHITECTURES
from tests.bundles import random_bundle

SPEC = ObservationSpec()


@pytest.fixture(scope="module", params=ARCHITECTURES)
def bundle(request, tmp_path_factory):
    return random_bundle(tmp_path_factory.mktemp(request.param), seed=7, architecture=request.param)


def _random_observation(rng) -> np.ndarray:
    """Random inputs over the observation's domain: p / D_w in [0, 1], offsets / (2 D_w) in
    [-0.5, 0.5], mask bits 0/1 (N(0, 1) everywhere would be 40 m offsets, scaled 20x inside)."""
    o = rng.uniform(-0.5, 0.5, 26)
    o[0:2] = rng.uniform(0, 1, 2)
    o[12:17] = rng.integers(0, 2, 5)
    o[23:26] = rng.integers(0, 2, 3)
    return o


def test_stages_match_torch(bundle):
    planner, d = bundle
    rt = GatpRuntime.load(d)
    rng = np.random.default_rng(0)
    for trial in range(20):
        obs = _random_observation(rng)
        h0 = rt.encode(obs)
        nb = rng.normal(size=(2, 64))
        mask = np.array([1.0, float(trial % 3 != 0)]) if trial % 5 else np.zeros(2)
        h1 = rt.layer(0, h0, h0, nb, mask)
        s = rt.decode(h1)
        with torch.no_grad():
            t = lambda a: torch.tensor(np.asarray(a), dtype=torch.float32)
            th0 = planner.encode(t(obs)[None])
            th1 = planner.layer(0, th0, th0, t(nb)[None], t(mask)[None])
            ts = planner.decode(th1)
        assert np.max(np.abs(h0 - th0.numpy()[0])) <= 1e-5
        assert np.max(np.abs(h1 - th1.numpy()[0])) <= 1e-5
        assert np.max(np.abs(s - ts.numpy()[0])) <= 1e-5


def decentralized(rt, robots, goals):
    """Every robot runs its own encoder, L rounds with its M neighbours' embeddings, decoder."""
    n = len(robots)
    obs = [build_observation(SPEC, robots[i], goals, np.delete(robots, i, axis=0)) for i in range(n)]
    idx, mask = neighbour_graph(robots, rt.info.neighbours)
    h0 = [rt.encode(o) for o in obs]
    h = list(h0)
    for l in range(rt.info.layers):
        h = [rt.layer(l, h0[i], h[i], np.stack([h[j] for j in idx[i]]), mask[i]) for i in range(n)]
    return np.stack([rt.decode(x) for x in h])


@pytest.mark.parametrize("n", [1, 2, 10, 50, 200])
def test_decentralized_equals_batched(bundle, n):
    _, d = bundle
    rt = GatpRuntime.load(d)
    rng = np.random.default_rng(n)
    robots = rng.uniform(0, 20, size=(n, 2))
    goals = rng.uniform(0, 20, size=(max(n, 3), 2))
    central = rt.swarm(robots, goals)
    local = decentralized(rt, robots, goals)
    assert central.shape == (n, 2)
    assert np.max(np.abs(central - local)) <= 1e-5


def test_bad_inputs_are_clear_errors(bundle):
    _, d = bundle
    rt = GatpRuntime.load(d)
    with pytest.raises(PlannerInputError, match="expected shape"):
        rt.encode(np.zeros(25))
    with pytest.raises(PlannerInputError, match="non-finite"):
        rt.encode(np.full(26, np.nan))
    h = rt.encode(np.zeros(26))
    with pytest.raises(PlannerInputError, match="neighbour embeddings"):
        rt.layer(0, h, h, np.zeros((3, 64)), np.ones(2))
    with pytest.raises(PlannerInputError, match="out of range"):
        rt.layer(5, h, h, np.zeros((2, 64)), np.ones(2))
    # a masked slot may carry garbage (a neighbour that never answered)
    out = rt.layer(0, h, h, np.array([np.zeros(64), np.full(64, np.nan)]), np.array([1.0, 0.0]))
    assert np.all(np.isfinite(out))


def test_missing_corrupt_and_inconsistent_bundles(bundle, tmp_path):
    _, d = bundle
    with pytest.raises(BundleError, match="no manifest.json"):
        GatpRuntime.load(tmp_path)
    broken = tmp_path / "b1"
    shutil.copytree(d, broken)
    (broken / "layer1.onnx").unlink()
    with pytest.raises(BundleError, match="graph file missing"):
        GatpRuntime.load(broken)
    corrupt = tmp_path / "b2"
    shutil.copytree(d, corrupt)
    data = bytearray((corrupt / "encoder.onnx").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (corrupt / "encoder.onnx").write_bytes(bytes(data))
    with pytest.raises(BundleError, match="checksum"):
        GatpRuntime.load(corrupt)
    wrong = tmp_path / "b3"
    shutil.copytree(d, wrong)
    m = json.loads((wrong / "manifest.json").read_text())
    m["model"]["neighbours"] = 3
    (wrong / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="layer0 expects neighbours"):
        GatpRuntime.load(wrong)
    m["model"]["neighbours"] = 2
    m["observation"]["n_goals"] = 4
    (wrong / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="obs_dim"):
        GatpRuntime.load(wrong)
    (wrong / "manifest.json").write_text("{not json")
    with pytest.raises(BundleError, match="malformed manifest"):
        GatpRuntime.load(wrong)
