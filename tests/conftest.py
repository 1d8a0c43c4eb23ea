import itertools
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")

# Non-default port bases so tests never collide with a PX4 SITL on the same machine;
# every simulator instance gets a fresh block.
_BLOCK = itertools.count()


@pytest.fixture
def ports():
    k = next(_BLOCK)
    base = 30000 + (os.getpid() % 200) * 150 + (k % 10) * 15 - 0
    return {"bind_base_port": base, "send_base_port": base + 5, "feed.base_port": base + 10}


@pytest.fixture
def sim_factory(ports, tmp_path):
    from sim.config import load_sim_config
    from sim.server import SimThread

    started = []

    def make(vehicles=1, realism=False, log=False, **overrides):
        cfg = load_sim_config(vehicles=vehicles, **ports, **{"realism.enabled": realism}, **overrides)
        t = SimThread(cfg, log_dir=tmp_path / "run" if log else None).start()
        started.append(t)
        return t

    yield make
    for t in started:
        t.stop()


def pytest_sessionfinish(session, exitstatus):
    """In CI a skipped test is a failure: every dependency is installed there."""
    if os.environ.get("CI") and exitstatus == 0:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None and reporter.stats.get("skipped"):
            reporter.write_line("CI: skipped tests are not allowed (is a dependency missing?)", red=True)
            session.exitstatus = 1
