"""``swarmd bench swarm --point-mass-only``: the planner's coverage time on the launch layouts, no flight stack."""

import json

import pytest

from bench.swarm import main


def test_point_mass_only_writes_both_worlds_per_seed(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["--point-mass-only", "--runs", "2", "--tasks", "circle", "--planner", "hungarian",
                 "--out", str(out)]) == 0
    res = json.loads((out / "swarm_point_mass.json").read_text())
    assert [(r["task"], r["seed"]) for r in res["runs"]] == [("circle", 0), ("circle", 1)]
    for r in res["runs"]:
        # the assignment covers every goal; the reference decelerates into every subgoal, so it is slower
        assert 0 < r["planner_point_mass_s"] < r["planner_min_jerk_s"] < 20
    table = (out / "swarm_point_mass.md").read_text()
    assert "| circle | point mass | 2 | 2 |" in table and "min-jerk reference, ideal tracking" in table


def test_delay_study_settings_split_the_total_delay_over_the_two_exchanges():
    from agent.rounds import delay_settings

    assert delay_settings(0.0) == (0.0, 0.1)
    d, deadline = delay_settings(0.6)
    assert abs(d - 0.3) < 1e-12 and abs(deadline - 0.4) < 1e-12  # wait for the delayed layer, then move on


def test_delay_study_bad_delays_are_a_usage_error(capsys):
    import pytest

    for bad in ("0,x", "-1", "9"):
        with pytest.raises(SystemExit) as e:
            main(["--delays", bad])
        assert e.value.code == 2
        assert "--delays" in capsys.readouterr().err


def test_delay_study_tables_each_delay_against_no_delay(tmp_path, monkeypatch):
    """The aggregation and the outputs, on stand-in launch results (a real launch is the e2e tests' job)."""
    import bench.swarm as bs

    calls = []

    def fake_run(task, seed, args, base, keep, total_delay_s=0.0):
        calls.append((task, seed, total_delay_s))
        t = 10.0 + 10.0 * total_delay_s + seed  # mean over seeds 0, 1: 10.5 at D = 0
        covered = not (total_delay_s == 0.6 and seed == 1)
        return {"task": task, "seed": seed, "total_delay_s": total_delay_s, "coverage_time_s": t if covered else None,
                "all_covered": covered, "uncovered": [] if covered else [{"goal": 3, "nearest_m": 0.4}],
                "min_separation_m": 0.9, "violation_steps": 0, "missed_ticks_pct_max": 0.1, "cpu_pct_of_machine": 60.0,
                "end_reason": "covered" if covered else "time limit", "planner": "GATP-f1",
                "planner_round_ms_median": 20.0 + 1000 * total_delay_s, "planner_layers_full_fraction_min": 0.95}

    monkeypatch.setattr(bs, "_run", fake_run)
    out = tmp_path / "out"
    assert main(["--delays", "0,0.2,0.6", "--runs", "2", "--tasks", "circle", "--out", str(out)]) == 0
    assert calls == [("circle", s, d) for d in (0.0, 0.2, 0.6) for s in (0, 1)]
    res = json.loads((out / "swarm_delay.json").read_text())
    cell = res["summary"]["circle@0.2"]
    assert cell["coverage_time_mean_s"] == 12.5 and cell["vs_no_delay_pct"] == round(100 * (12.5 / 10.5 - 1), 1)
    assert cell["paper_vs_no_delay_pct"] == 3.8
    worst = res["summary"]["circle@0.6"]
    assert worst["all_covered"] == 1 and worst["coverage_time_mean_s"] == 16.0  # the uncovered run: named, not averaged
    table = (out / "swarm_delay.md").read_text()
    assert "| circle | 0.6 | 1 of 2 |" in table and "D = 0.6 s seed 1: not all covered" in table
    assert (out / "swarm_delay.png").stat().st_size > 1000


def test_delay_study_reuses_matching_no_delay_runs_and_refuses_others(tmp_path, monkeypatch):
    import pytest

    import bench.swarm as bs

    calls = []

    def fake_run(task, seed, args, base, keep, total_delay_s=0.0):
        calls.append((task, seed, total_delay_s))
        return {"task": task, "seed": seed, "total_delay_s": total_delay_s, "coverage_time_s": 10.0 + seed,
                "all_covered": True, "uncovered": [], "min_separation_m": 0.9, "violation_steps": 0,
                "missed_ticks_pct_max": 0.0, "cpu_pct_of_machine": 50.0, "end_reason": "covered",
                "planner": "hungarian", "planner_bundle_sha256": None, "planner_round_ms_median": 1.0,
                "planner_layers_full_fraction_min": None}

    monkeypatch.setattr(bs, "_run", fake_run)
    monkeypatch.setattr(bs, "_point_mass", lambda task, seed, args: {"planner_point_mass_s": 5.0,
                                                                     "planner_min_jerk_s": 6.0})
    base = ["--runs", "2", "--tasks", "circle", "--planner", "hungarian"]
    assert main(base + ["--out", str(tmp_path / "plain")]) == 0
    calls.clear()
    assert main(base + ["--delays", "0,0.2", "--no-delay-from", str(tmp_path / "plain" / "swarm.json"),
                        "--out", str(tmp_path / "study")]) == 0
    assert calls == [("circle", 0, 0.2), ("circle", 1, 0.2)]  # D = 0 came from the plain run
    res = json.loads((tmp_path / "study" / "swarm_delay.json").read_text())
    assert res["summary"]["circle@0"]["coverage_time_mean_s"] == 10.5
    with pytest.raises(SystemExit, match="other settings: rate_hz"):
        main(base + ["--rate-hz", "25", "--delays", "0,0.2", "--no-delay-from",
                     str(tmp_path / "plain" / "swarm.json"), "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="lacks runs"):
        main(["--runs", "3", "--tasks", "circle", "--planner", "hungarian", "--delays", "0,0.2",
              "--no-delay-from", str(tmp_path / "plain" / "swarm.json"), "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="not a bench swarm result"):
        main(base + ["--delays", "0", "--no-delay-from", str(tmp_path / "nothing.json")])


def test_security_study_pairs_each_seed_secured_and_plain_in_alternating_order(tmp_path, monkeypatch):
    """--security both: every seed flown secured and --insecure back to back, the order alternating by seed; the
    table has both launches per task and the paired relative difference (incomplete runs at the time limit)."""
    import bench.swarm as bs

    calls = []

    def fake_run(task, seed, args, base, keep, total_delay_s=0.0, insecure=False):
        calls.append((seed, insecure))
        covered = not (insecure and seed == 6)
        t = (11.0 if insecure else 12.1) + seed - 5
        return {"task": task, "seed": seed, "secured": not insecure, "coverage_time_s": t if covered else None,
                "all_covered": covered, "min_separation_m": 0.8 if insecure else 0.9, "violation_steps": 0,
                "missed_ticks_pct_max": 1.0 if insecure else 2.0, "cpu_pct_of_machine": 50.0 if insecure else 55.0,
                "end_reason": "covered", "planner": "GATP-f1"}

    monkeypatch.setattr(bs, "_run", fake_run)
    out = tmp_path / "out"
    assert main(["--security", "both", "--runs", "2", "--first-seed", "5", "--tasks", "circle", "--time-limit", "40",
                 "--out", str(out)]) == 0
    assert calls == [(5, True), (5, False), (6, False), (6, True)]  # seed 5 odd: plain first
    res = json.loads((out / "swarm_security.json").read_text())
    sec, plain = res["summary"]["circle/secured"], res["summary"]["circle/plain"]
    assert sec["all_covered"] == 2 and plain["all_covered"] == 1
    assert sec["coverage_time_s"]["mean"] == pytest.approx(12.6) and plain["coverage_time_s"]["mean"] == 25.5  # 11, 40
    cpu = res["paired"]["circle"]["cpu_pct"]
    assert cpu["n"] == 2 and abs(cpu["pct"] - 10.0) < 1e-9
    table = (out / "swarm_security.md").read_text()
    assert "| circle | secured | 2 of 2 |" in table and "| circle | plain (--insecure) | 1 of 2 |" in table
    assert "seeds 5-6" in table and "CPU +10.0 %" in table


def test_the_table_says_why_layers_went_without_a_neighbour(tmp_path, monkeypatch):
    """issue 24: the misses by cause, summed over the runs' daemons, under Table I."""
    import bench.swarm as bs

    def fake_run(task, seed, args, base, keep, total_delay_s=0.0):
        return {"task": task, "seed": seed, "coverage_time_s": 10.0, "all_covered": True, "uncovered": [],
                "min_separation_m": 0.9, "violation_steps": 0, "missed_ticks_pct_max": 0.1, "cpu_pct_of_machine": 60.0,
                "end_reason": "covered", "planner": "GATP-f1", **{k: 1.0 for k in bs.TABLE_I},
                "planner_layer_misses": {"sender_late": 2, "arrived_late": 1, "not_started": 5 + seed, "lost": 0}}

    monkeypatch.setattr(bs, "_run", fake_run)
    monkeypatch.setattr(bs, "_point_mass", lambda task, seed, args: {"planner_point_mass_s": 9.0,
                                                                      "planner_min_jerk_s": 9.5})
    out = tmp_path / "out"
    assert main(["--runs", "2", "--tasks", "circle", "--out", str(out)]) == 0
    table = (out / "swarm.md").read_text()
    assert "| task | sender late | arrived late | not started | lost |" in table
    assert "| circle | 4 | 2 | 11 | 0 |" in table
