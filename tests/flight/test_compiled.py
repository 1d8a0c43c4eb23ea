"""Compiled CasADi artifacts: built once, cached by content hash, safe under concurrency."""

import logging
import multiprocessing as mp

import casadi as ca
import numpy as np

from flight.compiled import compiled


def make_fn(scale=2.0):
    x = ca.SX.sym("x", 3)
    return ca.Function("toy_fn", [x], [ca.sin(x) * scale + ca.dot(x, x)])


def test_compile_then_cache_hit(tmp_path):
    f = make_fn()
    g, how = compiled(f, directory=tmp_path)
    assert how == "compiled"
    x = np.array([0.1, -0.4, 2.0])
    assert np.allclose(np.asarray(g(x)), np.asarray(f(x)), atol=1e-12)
    _, how = compiled(make_fn(), directory=tmp_path)
    assert how == "cached"
    _, how = compiled(make_fn(scale=3.0), directory=tmp_path)  # a different problem: a new artifact
    assert how == "compiled"
    assert len(list((tmp_path / "casadi").glob("*.so"))) == 2
    assert not list((tmp_path / "casadi").glob("tmp*"))  # temporary build folders are gone


def test_no_compiler_falls_back_with_warning(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("SWARMD_NO_COMPILE", "1")
    with caplog.at_level(logging.WARNING, logger="swarmd.compiled"):
        g, how = compiled(make_fn(), directory=tmp_path)
    assert how == "interpreted" and "interpreted" in caplog.text
    assert float(g(np.zeros(3))[0]) == 0.0


def test_broken_compiler_falls_back(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "/bin/false")
    g, how = compiled(make_fn(), directory=tmp_path)
    assert how == "interpreted"


def _build(directory, q):
    g, how = compiled(make_fn(), directory=directory)
    q.put((how, float(np.asarray(g(np.array([1.0, 2.0, 3.0])))[0, 0])))


def test_concurrent_builders_build_once(tmp_path):
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    procs = [ctx.Process(target=_build, args=(tmp_path, q)) for _ in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    results = [q.get(timeout=5) for _ in procs]
    assert sorted(h for h, _ in results).count("compiled") == 1
    assert len({v for _, v in results}) == 1
