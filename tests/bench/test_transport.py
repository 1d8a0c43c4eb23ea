"""``swarmd bench transport --quick``: real processes over Zenoh, both bridges, the secured transport, beacons;
and bad input."""

import json
import os

from bench.transport import main


def test_quick_transport_benchmark_measures_both_bridges_and_beacons(tmp_path, capsys):
    out = tmp_path / "out"
    port = 32000 + (os.getpid() % 300) * 10
    assert main(["--quick", "--base-port", str(port), "--out", str(out)]) == 0
    res = json.loads((out / "transport.json").read_text())
    assert res["machine"]["cores"] == os.cpu_count()
    assert [(r["bridge"], r["transport"]) for r in res["rounds"]] == [
        ("poll", "plain TCP"), ("callback", "plain TCP"), ("poll", "TLS + ACL")]  # secured beside plain, one run
    for r in res["rounds"]:
        assert r["rounds_completed"] == 4 * 4  # every daemon finished every round
        assert r["layers"] == 4 * 4 * 2
        assert r["layers_full_fraction"] >= 0.9  # 100 ms deadline on loopback
        assert 0 < r["comm_delay_ms_median"] <= r["comm_delay_ms_p99"] <= 100 + 50
        assert 0 < r["msg_latency_ms_median"] < 100 and r["messages"] >= 4 * 4 * 2 * 2
        assert r["cpu_pct_of_core_per_daemon_median"] > 0 and r["rejected"] == 0
    # the callback bridge sleeps until something happens; polling wakes every 2 ms
    assert res["rounds"][1]["wakeups_per_s_median"] < res["rounds"][0]["wakeups_per_s_median"] / 3
    (b,) = res["beacons"]
    assert b["hz"] == 10 and b["delivered_fraction_min"] >= 0.8 and b["cpu_pct_of_core_per_daemon_median"] > 0
    table = (out / "transport.md").read_text()
    assert "| poll | plain TCP |" in table and "| callback |" in table and "| poll | TLS + ACL |" in table
    assert "26.04" in table
    assert "bridge callback" in capsys.readouterr().out  # progress is shown


def test_bad_arguments_are_one_line_errors(capsys):
    assert main(["--bridges", "carrier-pigeon"]) == 2
    assert main(["--beacon-rates", "fast"]) == 2
    assert main(["--agents", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 3 and "Traceback" not in err
