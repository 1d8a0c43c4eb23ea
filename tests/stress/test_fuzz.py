"""The decoder fuzzer (stress/fuzz.py), short form: the full 1e5-per-target run is the documented command."""

import json

import pytest

from stress import fuzz


def test_short_form_finds_no_crash_and_counts_every_rejection():
    """2000 inputs per target: nothing crashes, the simulator stays finite, and rejections are counted by the
    receivers' own kinds; each receiver also accepts some (the generator reaches the handlers)."""
    reports = {r.target: r for r in fuzz.run(fuzz.TARGETS, 7, range(2000))}
    for r in reports.values():
        assert r.crash_count == 0, r.crashes
        assert r.inputs == 2000 and r.accepted > 100 and sum(r.rejected.values()) > 100, r.as_dict()
    assert {"malformed", "shape", "type"} <= set(reports["wire"].rejected)
    assert {"bad_frames", "non_finite_state", "foreign"} <= set(reports["link"].rejected)
    assert {"non_finite_setpoint", "malformed_frame", "wrong_target_system"} <= set(reports["sim"].rejected)


def test_inputs_come_from_seed_and_index_alone():
    assert fuzz.mavlink_input(3, 41, fuzz._SIM_TYPES) == fuzz.mavlink_input(3, 41, fuzz._SIM_TYPES)
    assert fuzz.wire_input(3, 41) == fuzz.wire_input(3, 41)
    assert len({fuzz.mavlink_input(3, i, fuzz._LINK_TYPES) for i in range(50)}) == 50


def test_a_decoder_that_raises_is_reported_with_the_input_that_broke_it(monkeypatch):
    import transport.wire as wire

    real = wire.decode

    def broken(data, **kw):
        if len(data) % 7 == 0:
            raise KeyError("planted")
        return real(data, **kw)

    monkeypatch.setattr(wire, "decode", broken)
    rep = fuzz.fuzz_wire(1, range(300))
    assert rep.crash_count > 0 and "planted" in rep.crashes[0]["error"]
    first = rep.crashes[0]
    assert bytes.fromhex(first["input_hex"]) == fuzz.wire_input(1, first["index"])[:200]


def test_a_simulator_handler_error_counts_as_a_crash(monkeypatch):
    from sim.mavlink_endpoint import VehicleEndpoint

    def boom(self, msg, now_s):
        raise ZeroDivisionError("planted")

    monkeypatch.setattr(VehicleEndpoint, "_on_attitude_target", boom)
    rep = fuzz.fuzz_sim(1, range(300))
    assert rep.crash_count > 0 and "handler error" in rep.crashes[0]["error"]


def test_the_command_replays_one_input_and_writes_its_report(tmp_path, capsys):
    out = tmp_path / "f.json"
    assert fuzz.main(["--inputs", "10", "--only", "5", "--targets", "link", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["inputs_per_target"] == 1 and doc["targets"][0]["target"] == "link"


@pytest.mark.parametrize("argv", [["--targets", "disk"], ["--inputs", "0"], ["--seed", "-1"], ["--targets", ","]])
def test_bad_arguments_exit_with_a_message(argv, capsys):
    with pytest.raises(SystemExit) as e:
        fuzz.main(argv)
    assert e.value.code == 2 and "error" in capsys.readouterr().err
