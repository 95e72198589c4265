"""Config defaults live in the dataclasses only; every bad key or value is refused by name."""

from __future__ import annotations

import tomllib
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Any

import pytest

from agent.config import (
    Origin,
    SwarmConfig,
    Timing,
    UavConfig,
    ZenohConfig,
    default_of,
    load,
    parse,
)
from agent.errors import ConfigError

DEMO = Path(__file__).parents[2] / "config" / "demo.toml"

REQUIRED_SWARM = {"name", "origin", "altitude_m", "r_c", "r_s", "v_max", "area", "edges"}
REQUIRED_UAV = {"id", "sysid", "mavlink", "x", "y", "zenoh_listen"}


def minimal() -> dict[str, Any]:
    """The demo swarm with every optional key removed: defaults decide everything else."""
    d = tomllib.loads(DEMO.read_text())
    d["swarm"] = {k: v for k, v in d["swarm"].items() if k in REQUIRED_SWARM}
    d["swarm"]["origin"] = {k: v for k, v in d["swarm"]["origin"].items() if k != "alt"}
    d["uav"] = [{k: v for k, v in u.items() if k in REQUIRED_UAV} for u in d["uav"]][:5]
    d["zenoh"] = {"insecure": True}  # the one key without a default: secure unless it says so
    d.pop("timing", None)
    return d


def test_parse_takes_every_default_from_its_dataclass() -> None:
    cfg = parse(minimal())
    for cls, obj in [(SwarmConfig, cfg), (ZenohConfig, cfg.zenoh), (Timing, cfg.timing)]:
        for f in fields(cls):
            if (cls, f.name) in ((ZenohConfig, "insecure"), (SwarmConfig, "zenoh")):
                continue  # minimal() sets insecure = true; every other [zenoh] default holds
            if f.default is not MISSING or f.default_factory is not MISSING:
                assert getattr(obj, f.name) == default_of(cls, f.name), f"{cls.__name__}.{f.name}"
    assert cfg.zenoh.insecure is True
    assert cfg.origin.alt == default_of(Origin, "alt")
    for u in cfg.uavs:
        assert u.reserve is default_of(UavConfig, "reserve")
        assert u.address == f"10.42.0.{u.id + 1}"


def test_a_default_is_changed_in_one_place(monkeypatch: pytest.MonkeyPatch) -> None:
    """parse() reads the dataclass: patching the field's default changes what parse() gives."""
    f = next(f for f in fields(SwarmConfig) if f.name == "guard_m")
    monkeypatch.setattr(f, "default", 2.5)
    assert parse(minimal()).guard_m == 2.5


def test_the_demo_config_keeps_its_values() -> None:
    cfg = load(DEMO)
    assert (cfg.a_max, cfg.margin_m, cfg.guard_m, cfg.layers) == (1.5, 5.0, 1.0, 3)
    assert cfg.zenoh.lease_ms == 1000 and cfg.timing.setpoint_hz == 20.0
    assert cfg.uav(5).reserve and cfg.uav(0).address == "10.42.0.1"


def _set(path: str, value: object) -> dict[str, Any]:
    d = tomllib.loads(DEMO.read_text())
    node: Any = d
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node.setdefault(k, {})
    node[keys[-1]] = value
    return d


BAD_VALUES = [
    ("swarm.name", 5, "swarm.name: expected str"),
    ("swarm.origin.alt", "high", "swarm.origin.alt: expected"),
    ("swarm.origin.lon", 200.0, "swarm.origin: latitude or longitude out of range"),
    ("swarm.altitude_m", 0.0, "swarm.altitude_m: must be positive"),
    ("swarm.altitude_step_m", "3", "swarm.altitude_step_m: expected"),
    ("swarm.layers", 0, "swarm.layers: must be positive"),
    ("swarm.r_s", True, "swarm.r_s: expected"),
    ("swarm.a_max", -1.0, "swarm.a_max: must be positive"),
    ("swarm.margin_m", 80.0, "swarm.margin_m"),
    ("swarm.guard_m", -1.0, "swarm.guard_m"),
    ("swarm.battery_leave", -0.1, "swarm.battery_leave"),
    ("swarm.signing_key_file", 7, "swarm.signing_key_file: expected str"),
    ("swarm.edges", [[0, "1"]], "swarm.edges[0]"),
    ("swarm.area", [[0, 0], [1, "x"], [0, 1]], "swarm.area[1]"),
    ("zenoh.mode", "router", "zenoh.mode"),
    ("zenoh.connect", ["tcp/1.2.3.4:7447", 5], "zenoh.connect"),
    ("zenoh.multicast_scouting", "no", "zenoh.multicast_scouting: expected bool"),
    ("zenoh.lease_ms", 0, "zenoh.lease_ms: must be positive"),
    ("zenoh.config_file", 1, "zenoh.config_file: expected str"),
    ("timing.setpoint_hz", -20.0, "timing.setpoint_hz: must be positive"),
    ("timing.tp3_timeout_s", "3", "timing.tp3_timeout_s: expected"),
    ("uav.0.sysid", 300, "sysid must lie in 1..255"),
    ("uav.0.mavlink", 14540, "uav[0].mavlink: expected str"),
    ("uav.0.address", 10, "uav[0].address: expected str"),
    ("uav.0.x", float("nan"), "uav[0].x: not finite"),
    ("uav.0.zenoh_listen", None, "uav[0].zenoh_listen: expected str"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD_VALUES, ids=[b[0] for b in BAD_VALUES])
def test_a_bad_value_names_its_key(path: str, value: object, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        parse(_set(path, value))
    assert message in str(e.value)


@pytest.mark.parametrize("section", ["swarm", "zenoh", "timing", "uav.0"])
def test_an_unknown_key_names_itself(section: str) -> None:
    with pytest.raises(ConfigError, match=r"unknown key\(s\) bogus_key"):
        parse(_set(f"{section}.bogus_key", 1))


def test_an_unknown_section_names_itself() -> None:
    with pytest.raises(ConfigError, match=r"unknown section\(s\) extra"):
        parse({**tomllib.loads(DEMO.read_text()), "extra": {}})


def test_a_bad_override_names_its_key() -> None:
    with pytest.raises(ConfigError, match=r"swarm\.v_max: expected"):
        load(DEMO, ["swarm.v_max=fast"])
    with pytest.raises(ConfigError, match="expected key=value"):
        load(DEMO, ["swarm.v_max"])
