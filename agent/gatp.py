"""GATP runtime on onnxruntime: a model bundle and the per-robot round API.

    planner = GatpRuntime.load(bundle_dir)
    h0 = planner.encode(obs)                        # (F,)
    h1 = planner.layer(0, h0, h0, nbrs (M, F), mask (M,))
    h2 = planner.layer(1, h0, h1, ...)
    s_tilde = planner.decode(h2)                    # (2,), subgoal via subgoal_from_output

Sessions run single-threaded without spinning (ten daemons share two cores), are created
once and warmed up. A bundle whose manifest and graphs disagree is refused.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BUNDLE_FORMAT = 1


class BundleError(ValueError):
    """A model bundle is missing, corrupt or inconsistent."""


class PlannerInputError(ValueError):
    """An input to the planner has the wrong shape or non-finite values."""


@dataclass(frozen=True)
class BundleInfo:
    path: Path
    architecture: str
    obs_dim: int
    features: int
    layers: int
    neighbours: int
    world_m: float
    n_goals: int
    n_robots: int
    spatial_horizon_m: float
    manifest: dict


def _session(path: Path):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.add_session_config_entry("session.inter_op.allow_spinning", "0")
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own types for corrupt graphs
        raise BundleError(f"{path}: not a loadable ONNX graph ({e.__class__.__name__}: {str(e)[:200]})") from None


def read_manifest(bundle_dir: str | Path) -> BundleInfo:
    d = Path(bundle_dir)
    mf = d / "manifest.json"
    if not mf.is_file():
        raise BundleError(f"{d}: no manifest.json (not a swarmd model bundle)")
    try:
        m = json.loads(mf.read_text())
        if m.get("format") != BUNDLE_FORMAT:
            raise BundleError(f"{mf}: bundle format {m.get('format')!r}, this swarmd reads {BUNDLE_FORMAT}")
        spec, obs = m["model"], m["observation"]
        info = BundleInfo(d, spec["architecture"], int(spec["obs_dim"]), int(spec["features"]), int(spec["layers"]),
                          int(spec["neighbours"]), float(obs["world_m"]), int(obs["n_goals"]), int(obs["n_robots"]),
                          float(m["spatial_horizon_m"]), m)
        graphs = m["graphs"]
    except BundleError:
        raise
    except (ValueError, KeyError, TypeError) as e:
        raise BundleError(f"{mf}: malformed manifest ({e.__class__.__name__}: {e})") from None
    if info.obs_dim != 2 + 3 * info.n_goals + 3 * info.n_robots:
        raise BundleError(f"{mf}: obs_dim {info.obs_dim} does not match P_g={info.n_goals}, P_r={info.n_robots}")
    needed = ["encoder", "decoder", "swarm"] + [f"layer{l}" for l in range(info.layers)]
    for name in needed:
        if name not in graphs:
            raise BundleError(f"{mf}: graph {name!r} missing from the manifest")
        p = d / graphs[name]["file"]
        if not p.is_file():
            raise BundleError(f"{p}: graph file missing")
        if hashlib.sha256(p.read_bytes()).hexdigest() != graphs[name]["sha256"]:
            raise BundleError(f"{p}: checksum does not match the manifest (corrupt or replaced)")
    return info


def record_metrics(bundle_dir: str | Path, key: str, value: dict) -> None:
    """Write ``value`` as ``metrics[key]`` of the bundle's manifest (its graphs and their checksums untouched),
    after checking the bundle as a load does; the manifest is replaced in one rename."""
    info = read_manifest(bundle_dir)
    m = dict(info.manifest)
    m["metrics"] = {**m.get("metrics", {}), key: value}
    mf = info.path / "manifest.json"
    tmp = mf.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(m, indent=2) + "\n")
    tmp.replace(mf)


def _shape_of(sess, name: str | int = 0, output: bool = False) -> list:
    metas = sess.get_outputs() if output else sess.get_inputs()
    if isinstance(name, int):
        return list(metas[name].shape)
    for meta in metas:
        if meta.name == name:
            return list(meta.shape)
    return []


class GatpRuntime:
    def __init__(self, info: BundleInfo) -> None:
        self.info = info
        g = info.manifest["graphs"]
        self._enc = _session(info.path / g["encoder"]["file"])
        self._layers = [_session(info.path / g[f"layer{l}"]["file"]) for l in range(info.layers)]
        self._dec = _session(info.path / g["decoder"]["file"])
        self._swarm = None
        f, dim, m = info.features, info.obs_dim, info.neighbours
        if _shape_of(self._enc) != [1, dim] or _shape_of(self._enc, output=True) != [1, f]:
            raise BundleError(f"{info.path}: encoder shapes {_shape_of(self._enc)} do not match the manifest")
        for l, s in enumerate(self._layers):
            if _shape_of(s, "h_nbrs") != [m, f]:
                raise BundleError(f"{info.path}: layer{l} expects neighbours {_shape_of(s, 'h_nbrs')}, "
                                  f"manifest says {m}x{f}")
        # exporters drop unused inputs (GATP-f2's layers never read h0): feed what each graph takes
        self._layer_inputs = [{i.name for i in s.get_inputs()} for s in self._layers]
        self.warm_up()

    @classmethod
    def load(cls, bundle_dir: str | Path) -> GatpRuntime:
        return cls(read_manifest(bundle_dir))

    def warm_up(self) -> None:
        h0 = self.encode(np.zeros(self.info.obs_dim))
        h = self.layer(0, h0, h0, np.zeros((self.info.neighbours, self.info.features)), np.zeros(self.info.neighbours))
        self.decode(h)

    # --- the round API ---------------------------------------------------------------
    def _vec(self, x, shape: tuple, name: str) -> np.ndarray:
        a = np.asarray(x, dtype=np.float32)
        if a.shape != shape:
            raise PlannerInputError(f"{name}: expected shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise PlannerInputError(f"{name}: non-finite value")
        return a

    def encode(self, obs) -> np.ndarray:
        o = self._vec(obs, (self.info.obs_dim,), "observation")
        return self._enc.run(None, {"obs": o[None]})[0][0]

    def layer(self, l: int, h0, h, h_nbrs, mask) -> np.ndarray:
        f, m = self.info.features, self.info.neighbours
        if not 0 <= l < self.info.layers:
            raise PlannerInputError(f"layer {l} out of range 0..{self.info.layers - 1}")
        mk = self._vec(mask, (m,), "mask")
        nb = np.asarray(h_nbrs, dtype=np.float32)
        if nb.shape != (m, f):
            raise PlannerInputError(f"neighbour embeddings: expected shape {(m, f)}, got {nb.shape}")
        nb = np.where(mk[:, None] > 0.5, nb, 0.0).astype(np.float32)  # masked slots may hold garbage
        if not np.all(np.isfinite(nb)):
            raise PlannerInputError("neighbour embeddings: non-finite value in an unmasked slot")
        feeds = {"h0": self._vec(h0, (f,), "h0")[None], "h": self._vec(h, (f,), "h")[None], "h_nbrs": nb, "mask": mk}
        names = self._layer_inputs[l]
        return self._layers[l].run(None, {k: v for k, v in feeds.items() if k in names})[0][0]

    def decode(self, h) -> np.ndarray:
        return self._dec.run(None, {"h": self._vec(h, (self.info.features,), "h")[None]})[0][0]

    # --- centralized evaluation --------------------------------------------------------
    def swarm(self, robots_ne_m, goals_ne_m) -> np.ndarray:
        """Every robot's s~ from raw positions, in one batched graph (benchmarks)."""
        if self._swarm is None:
            self._swarm = _session(self.info.path / self.info.manifest["graphs"]["swarm"]["file"])
        r = np.asarray(robots_ne_m, dtype=np.float32)
        g = np.asarray(goals_ne_m, dtype=np.float32)
        if r.ndim != 2 or r.shape[1] != 2 or g.ndim != 2 or g.shape[1] != 2 or len(r) == 0 or len(g) == 0:
            raise PlannerInputError(f"robots and goals must be (n, 2) and (m, 2), got {r.shape} and {g.shape}")
        return self._swarm.run(None, {"robots_ne_m": r, "goals_ne_m": g})[0]


def shipped_bundle(architecture: str = "gatp-f1") -> Path | None:
    """The trained bundle shipped as package data (``agent/models/<architecture>/``), if any."""
    p = Path(__file__).parent / "models" / architecture
    return p if (p / "manifest.json").is_file() else None
