"""Import direction of docs/design.md §2, checked on the source with the ast module."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["agent", "transport", "flight", "sim", "swarm", "stress", "bench", "learn"]
# package -> project packages it must never import (docs/design.md §2; nothing imports bench/)
FORBIDDEN = {
    "transport": {"agent", "flight", "sim", "swarm", "stress", "bench", "learn"},
    "flight": {"agent", "transport", "sim", "swarm", "stress", "bench", "learn"},
    "agent": {"sim", "swarm", "stress", "bench", "learn"},
    "sim": {"swarm", "stress", "bench", "learn"},
    "swarm": {"stress", "bench", "learn"},
    "stress": {"bench", "learn"},
    "bench": set(),
    "learn": {"flight", "transport", "swarm", "stress", "bench"},
}
# third-party imports allowed in the low layers
THIRD_PARTY = {
    "transport": {"numpy", "msgpack", "zenoh", "cryptography"},
    "flight": {"numpy", "casadi", "pymavlink"},
}
HEAVY = {"torch", "matplotlib", "onnx"}  # lazy only (inside functions), never at module level outside learn/


def imports(path: Path, module_level_only: bool = False):
    tree = ast.parse(path.read_text(), filename=str(path))
    nodes = tree.body if module_level_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0]


def sources(pkg):
    return sorted((ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("pkg", PACKAGES)
def test_import_direction(pkg):
    bad = [(p.relative_to(ROOT), m) for p in sources(pkg) for m in imports(p) if m in FORBIDDEN[pkg]]
    assert not bad, f"{pkg} imports what it must not: {bad}"


@pytest.mark.parametrize("pkg", sorted(THIRD_PARTY))
def test_low_layers_third_party(pkg):
    import sys

    stdlib = set(sys.stdlib_module_names)
    allowed = THIRD_PARTY[pkg] | stdlib | {pkg}
    bad = [(p.relative_to(ROOT), m) for p in sources(pkg) for m in imports(p) if m not in allowed]
    assert not bad, f"{pkg} imports outside its allowed set: {bad}"


@pytest.mark.parametrize("pkg", ["agent", "transport", "flight", "sim", "swarm", "stress", "bench"])
def test_heavy_dependencies_are_lazy(pkg):
    bad = [(p.relative_to(ROOT), m) for p in sources(pkg) for m in imports(p, module_level_only=True)
           if m in HEAVY]
    assert not bad, f"heavy imports at module level: {bad}"


def test_dispatcher_never_imports_sim_or_learn_statically():
    mods = set(imports(ROOT / "agent" / "cli.py"))
    assert not mods & {"sim", "swarm", "stress", "bench", "learn"}


def private_imports(path: Path):
    """(module, name) for every ``from X import _name`` where X is a project package other than path's own."""
    own = path.relative_to(ROOT).parts[0]
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            top = node.module.split(".")[0]
            if top in PACKAGES and top != own:
                yield from ((node.module, a.name) for a in node.names if a.name.startswith("_"))


@pytest.mark.parametrize("pkg", PACKAGES)
def test_no_package_imports_another_packages_private_names(pkg):
    bad = [(p.relative_to(ROOT), m) for p in sources(pkg) for m in private_imports(p)]
    assert not bad, f"private names imported across packages (make them public in their owner): {bad}"


def test_the_simulator_package_is_the_simulator_only():
    """docs/design.md §2: launcher, benchmarks and harnesses live in swarm/, bench/ and stress/."""
    names = {p.stem for p in (ROOT / "sim").glob("*.py")}
    assert not {n for n in names if n.startswith(("bench", "launch")) or "harness" in n or "sweep" in n}, names


def test_the_mavlink_endpoint_sees_only_its_own_vehicle():
    """No circle between the world and its endpoints: sim.world builds them and hands each a narrow view of its own
    vehicle (sim.mavlink_endpoint.OwnVehicle); the endpoint module never imports the world, not even for typing."""
    endpoint = ROOT / "sim" / "mavlink_endpoint.py"
    modules = {n.module for n in ast.walk(ast.parse(endpoint.read_text())) if isinstance(n, ast.ImportFrom)}
    assert "sim.world" not in modules, modules
    assert "SimWorld" not in endpoint.read_text()

    from sim.config import SimConfig
    from sim.world import SimWorld

    ep = SimWorld(SimConfig(vehicles=2)).endpoints[1]
    assert not hasattr(ep, "world") and ep.vehicle.index == 1 and ep.sysid == ep.vehicle.sysid
