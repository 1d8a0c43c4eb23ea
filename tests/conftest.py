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


# What the faults work (docs/faults.md) adds to the default run, for its CI budget: `python -m pytest
# -m "faults and not full" --durations=0` runs and times just these (docs/faults.md#ci). Whole modules, then
# single tests elsewhere.
FAULTS_TESTS = (
    "tests/stress/test_faults.py", "tests/stress/test_fuzz.py", "tests/stress/test_live.py",
    "tests/flight/test_faults.py", "tests/flight/test_position_fault.py", "tests/flight/test_braking.py",
    "tests/sim/test_stock_sdk.py", "tests/agent/test_silence.py",
    "tests/agent/test_agent_core.py::test_a_robot_lost_mid_mission",
    "tests/agent/test_agent_core.py::test_the_survivor_of_two",
    "tests/agent/test_agent_core.py::test_an_operators_clear_releases",
    "tests/agent/test_daemon.py::test_notify_ready_and_watchdog",
    "tests/agent/test_daemon.py::test_a_flying_daemon_shrugs_off_malformed",
    "tests/agent/test_daemon.py::test_a_300_ms_gatp_inference",
    "tests/agent/test_planner.py::", "tests/agent/test_clock.py::test_a_clock",
    "tests/agent/test_clock.py::test_one_peer_off", "tests/agent/test_clock.py::test_with_one_or_two_peers",
    "tests/transport/test_wire.py::test_fuzzed", "tests/transport/test_backends.py::test_a_restarted_peer_session",
    "tests/transport/test_backends.py::test_a_resumable_session",
    "tests/flight/test_link.py::test_urls_parse", "tests/flight/test_link.py::test_setpoints_refuse_non_finite",
    "tests/flight/test_link.py::test_non_finite_state",
    "tests/flight/test_flight_loopback.py::test_an_error_inside_a_control_tick",
    "tests/flight/test_flight_loopback.py::test_injected_solver_failures",
    "tests/sim/test_mavlink_sim.py::test_nan_command_parameters", "tests/sim/test_mavlink_sim.py::test_bad_input_is",
    "tests/swarm/test_multihost.py::test_a_daemon_whose_link_goes_down",
    "tests/stress/test_compute.py::test_slow_ticks_overrun", "tests/flight/test_landing.py::test_the_ladders_landing",
)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.nodeid.startswith(FAULTS_TESTS):
            item.add_marker(pytest.mark.faults)
