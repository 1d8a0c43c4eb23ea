"""Bad simulator configs produce one clear error naming the key path."""

import pytest

from agent.configtree import ConfigError
from sim.config import load_sim_config

CASES = [
    ({"vehicles": 0}, "sim: vehicles must be in"),
    ({"vehicles": "four"}, "sim.vehicles: expected an integer"),
    ({"physics_hz": 200.0}, "physics_hz must be >= 500"),
    ({"control_hz": 300.0}, "control_hz must be >= 100 and divide physics_hz"),
    ({"failsafe_action": "rtl"}, "sim.failsafe_action: must be one of"),
    ({"bogus": 1}, "sim.bogus: unknown key"),
    ({"realism.gust_tau_s": 0.0}, "sim.realism: gust_tau_s must be > 0"),
    ({"realism.wind_mean_ned_mps": [1.0, 2.0]}, "sim.realism.wind_mean_ned_mps: expected 3 values"),
    ({"realism.telemetry_latency_s": float("nan")}, "must be finite"),
    ({"feed.rate_hz": 0.0}, "sim.feed: rate_hz"),
    ({"bind_base_port": 80}, "outside 1024..65535"),
    ({"vehicles": 3, "bind_base_port": 20000, "send_base_port": 20002}, "port layout overlaps"),
    ({"vehicles": 2, "spawn_ne_m": [[0.0, 0.0], [0.5, 0.0]]}, "closer than min_spawn_spacing_m"),
    ({"vehicles": 2, "spawn_ne_m": [[0.0, 0.0]]}, "spawn_ne_m has 1 points for 2 vehicles"),
    ({"speed": 100.0}, "speed must be in"),
    ({"mavlink_signing_key_hex": "abc"}, "signing key: not 64 hex characters"),
    ({"mavlink_signing_key_file": "/nonexistent/mavlink.key"}, "signing key file /nonexistent/mavlink.key: No such"),
    ({"mavlink_signing_key_hex": "00" * 32, "mavlink_signing_key_file": "k"}, "hex or its file, not both"),
]


@pytest.mark.parametrize("overrides,message", CASES)
def test_bad_values_rejected_with_key_path(overrides, message):
    with pytest.raises(ConfigError) as e:
        load_sim_config(**overrides)
    assert message in str(e.value)
    assert "\n" not in str(e.value)


def test_toml_file_loading(tmp_path):
    f = tmp_path / "sim.toml"
    f.write_text('[sim]\nvehicles = 3\nfailsafe_action = "land"\n[sim.realism]\nenabled = false\n')
    cfg = load_sim_config(str(f), vehicles=5)  # CLI overrides the file
    assert cfg.vehicles == 5 and cfg.failsafe_action == "land" and not cfg.realism.enabled


@pytest.mark.parametrize("text,message", [
    ("[sim\nvehicles=1", "not valid TOML"),
    ("[simulator]\nvehicles = 1\n", "unknown table [simulator]"),
    ("[sim]\nrealism = 3\n", "sim.realism: expected a table"),
])
def test_bad_files(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_sim_config(str(f))


def test_missing_file():
    with pytest.raises(ConfigError, match="no such config file"):
        load_sim_config("/nonexistent/sim.toml")


def test_grid_spawn_and_default_layout():
    cfg = load_sim_config(vehicles=5)
    pts = cfg.spawn_points_ne_m()
    assert len(pts) == 5 and len(set(pts)) == 5
    assert cfg.bind_base_port == 14580 and cfg.send_base_port == 14540


def test_shipped_example_config_loads_with_defaults():
    from pathlib import Path

    from sim.config import SimConfig

    example = Path(__file__).resolve().parents[2] / "deploy" / "sim.example.toml"
    assert load_sim_config(str(example)) == SimConfig()
