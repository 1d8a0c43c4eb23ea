"""The launcher's systemd-like watchdog (swarm/supervisor.py), sans-I/O: pings, abort, kill, restart, limits."""

import pytest

from swarm.supervisor import Watchdog, WatchdogConfig


def test_silence_after_ready_aborts_then_kills_then_restarts_after_restart_sec():
    wd = Watchdog(WatchdogConfig(watchdog_s=2.0, abort_timeout_s=5.0, restart_s=1.0), [1, 2], 0.0)
    running = {1: None, 2: None}
    assert wd.step(10.0, running) == []  # never READY: the watchdog is not armed (systemd: after start-up)
    wd.message(1, "READY=1\nSTATUS=ready", 10.0)
    wd.message(2, "READY=1", 10.0)
    for t in (11.0, 11.9):
        wd.message(1, "WATCHDOG=1\nSTATUS=flying", t)
        wd.message(2, "WATCHDOG=1", t)
    assert wd.step(12.0, running) == []
    wd.message(1, "WATCHDOG=1", 13.0)  # 2 falls silent at 11.9
    assert wd.step(13.95, running) == [(2, "abort")]
    wd.message(1, "WATCHDOG=1", 15.0)
    assert wd.step(15.0, running) == []  # aborted once; it still runs (a stopped process that ignores it)
    wd.message(1, "WATCHDOG=1", 17.0)
    wd.message(1, "WATCHDOG=1", 19.0)
    assert wd.step(19.0, running) == [(2, "kill")] and wd.step(19.5, running) == []
    assert wd.step(19.6, {1: None, 2: -9}) == []  # died: restarted after RestartSec
    assert wd.step(20.7, {1: None, 2: -9}) == [(2, "restart")]
    assert wd.step(21.0, {1: None, 2: None}) == []  # the new daemon: not READY yet, so no watchdog
    assert wd.report()["restarts"] == {"2": 1}
    assert [e["event"] for e in wd.report()["watchdog"]] == ["watchdog", "kill", "died", "restart"]


def test_a_clean_exit_is_left_and_restarts_stop_at_the_start_limit():
    wd = Watchdog(WatchdogConfig(restart_s=0.5, burst=3, burst_window_s=60.0), [1, 2], 0.0)
    assert wd.step(1.0, {1: 0, 2: 1}) == []
    assert wd.step(2.0, {1: 0, 2: 1}) == [(2, "restart")]  # exit 1: Restart=on-failure; exit 0: left alone
    assert wd.step(3.0, {1: 0, 2: 1}) == []
    assert wd.step(3.6, {1: 0, 2: 1}) == [(2, "restart")]
    assert wd.step(4.0, {1: 0, 2: 1}) == []
    assert wd.step(5.0, {1: 0, 2: 1}) == []  # three starts in 60 s: StartLimitBurst, given up
    assert wd.report()["watchdog"][-1]["event"] == "gave-up" and wd.report()["restarts"] == {"2": 2}


def test_the_watchdog_range_is_checked():
    with pytest.raises(ValueError, match="watchdog"):
        WatchdogConfig(watchdog_s=0.0)
