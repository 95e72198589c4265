"""Swarm configuration: the example loads, and every kind of bad config is refused by name."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from agent.config import load, parse
from agent.errors import ConfigError

pytestmark = pytest.mark.live

DEMO = Path(__file__).parents[2] / "config" / "demo.toml"


def demo() -> dict:
    return tomllib.loads(DEMO.read_text())


def test_the_example_config_loads() -> None:
    cfg = load(DEMO)
    assert cfg.name == "demo" and len(cfg.uavs) == 6
    assert cfg.topology.edges == ((0, 1), (1, 2), (1, 3), (3, 4))
    assert cfg.topology.ids == (0, 1, 2, 3, 4) and cfg.uav(5).reserve  # 5 joins later
    assert cfg.altitude_of(0) == 20.0 and cfg.altitude_of(1) == 23.0 and cfg.altitude_of(3) == 20.0
    assert cfg.in_area((0.0, 0.0)) and not cfg.in_area((600.0, 0.0))


def test_overrides() -> None:
    cfg = load(DEMO, ["swarm.v_max=4.5", "timing.setpoint_hz=10"])
    assert cfg.v_max == 4.5 and cfg.timing.setpoint_hz == 10.0


def _break(path: str, value: object) -> dict:
    d = demo()
    node = d
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node[k]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[int(keys[-1]) if keys[-1].isdigit() else keys[-1]] = value
    return d


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (_break("swarm.edges", [[0, 1], [1, 2], [1, 3], [3, 4], [4, 0]]), "cycle"),
        (_break("swarm.edges", [[0, 1], [1, 2], [3, 4]]), "disconnected"),
        (_break("swarm.edges", [[0, 1], [1, 2], [1, 3], [3, 9]]), "unknown UAV 9"),
        (_break("uav.1.sysid", 1), "duplicate sysid"),
        (_break("uav.1.id", 0), "duplicate id"),
        (_break("uav.4.x", 300.0), "breaks edge (3, 4)"),
        (_break("uav.4.x", 9000.0), "breaks edge"),
        (_break("swarm.r_c", -1.0), "swarm.r_c: must be positive"),
        (_break("swarm.r_c", KeyError), "swarm.r_c: missing"),
        (_break("swarm.v_max", "fast"), "swarm.v_max: expected"),
        (_break("swarm.speed", 3), "unknown key(s) speed"),
        (_break("swarm.origin.lat", 123.0), "out of range"),
        (_break("swarm.area", [[0, 0], [1, 1]]), "swarm.area"),
        (_break("zenoh.mode", "router"), "zenoh.mode"),
        (_break("uav", []), "no UAVs"),
        (_break("swarm.edges", [[0, 1], [1, 2], [1, 3], [3, 4], [4, 5]]), "unknown UAV 5"),
        (_break("uav.5.reserve", "yes"), "uav[5].reserve: expected bool"),
        (_break("swarm.battery_leave", 1.5), "swarm.battery_leave"),
    ],
)
def test_bad_configs_are_refused(data: dict, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        parse(data)
    assert message in str(e.value)


def test_formation_outside_the_area_is_refused() -> None:
    d = demo()
    d["swarm"]["area"] = [[-10, -10], [10, -10], [10, 10], [-10, 10]]
    with pytest.raises(ConfigError, match=r"outside swarm\.area"):
        parse(d)


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load(tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("[swarm\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load(tmp_path / "bad.toml")


def test_agent_cli_refuses_a_bad_config(tmp_path: Path) -> None:
    import subprocess
    import sys

    bad = tmp_path / "bad.toml"
    bad.write_text(
        DEMO.read_text().replace("edges = [[0, 1], [1, 2], [1, 3], [3, 4]]", "edges = [[0, 1]]")
    )
    r = subprocess.run(
        [sys.executable, "-m", "tpmp", "agent", "--config", str(bad), "--id", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "disconnected" in r.stderr or "a tree needs" in r.stderr


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["mavlink.position_silence_s=0.2"], r"position_silence_s: 0\.2 s is outside \[0\.3, 3\]"),
        (["mavlink.position_silence_s=4"], r"outside \[0\.3, 3\] s"),
        (["mavlink.position_hz=2"], r"0\.5 s is outside \[1\.5, 3\]"),
        (["mavlink.position_silence_s=nan"], r"position_silence_s"),
        (["timing.autopilot_fail_s=0.5"], r"autopilot_fail_s \(0\.5 s\) must exceed"),
    ],
)
def test_the_link_gap_settings_are_bounded(overrides: list[str], message: str) -> None:
    """A gap is a few missed position reports, shorter than a failure."""
    with pytest.raises(ConfigError, match=message):
        load(DEMO, overrides)


def test_the_link_gap_settings_default_and_override() -> None:
    cfg = load(DEMO)
    assert (cfg.link.position_silence_s, cfg.timing.autopilot_fail_s) == (0.5, 6.0)
    cfg = load(DEMO, ["mavlink.position_silence_s=1.0", "mavlink.position_hz=5"])
    assert cfg.link.position_silence_s == 1.0
