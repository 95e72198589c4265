"""Secure by default: a swarm file must name its keys or say insecure = true."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from agent.config import parse
from agent.errors import ConfigError
from gcs.session import GcsError, SwarmInfo

DEMO = Path(__file__).parents[2] / "config" / "demo.toml"


def _demo() -> dict[str, Any]:
    return tomllib.loads(DEMO.read_text())


def test_the_demo_is_open_on_purpose() -> None:
    assert parse(_demo()).zenoh.insecure


def test_no_keys_and_not_insecure_is_an_error_saying_how_to_fix_it() -> None:
    d = _demo()
    del d["zenoh"]["insecure"]
    with pytest.raises(ConfigError, match="tpmp keys init") as e:
        parse(d)
    assert "insecure = true" in str(e.value)


def test_keys_want_tls_endpoints(tmp_path: Path) -> None:
    d = _demo()
    del d["zenoh"]["insecure"]
    d["zenoh"]["keys"] = "keys"
    with pytest.raises(ConfigError, match=r"uav\[0\]\.zenoh_listen: 'tcp/127\.0\.0\.1:7450'"):
        parse(d)
    for u in d["uav"]:
        u["zenoh_listen"] = u["zenoh_listen"].replace("tcp/", "tls/")
    cfg = parse(d, base_dir=tmp_path)
    assert cfg.zenoh.keys == str(tmp_path / "keys") and not cfg.zenoh.insecure
    d["zenoh"]["insecure"] = True
    with pytest.raises(ConfigError, match="contradict"):
        parse(d)


def test_a_secured_swarm_is_not_a_client_of_routers() -> None:
    d = _demo()
    del d["zenoh"]["insecure"]
    d["zenoh"] |= {"keys": "keys", "mode": "client", "connect": ["tls/127.0.0.1:7447"]}
    for u in d["uav"]:
        u["zenoh_listen"] = u["zenoh_listen"].replace("tcp/", "tls/")
    with pytest.raises(ConfigError, match="'client' with keys is not supported") as e:
        parse(d)
    assert "router's certificate" in str(e.value) and "mode = 'peer'" in str(e.value)
    d["zenoh"]["mode"] = "peer"
    assert parse(d).zenoh.mode == "peer"
    d["zenoh"] |= {"mode": "client", "insecure": True, "connect": ["tcp/127.0.0.1:7447"]}
    del d["zenoh"]["keys"]
    assert parse(d).zenoh.mode == "client"  # an open swarm behind `tpmp router` still may


def test_the_ground_station_reads_the_same_settings(tmp_path: Path) -> None:
    text = DEMO.read_text().replace("insecure = true", "")
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(GcsError, match="tpmp keys init"):
        SwarmInfo.load(tmp_path / "s.toml")
    text = text.replace("tcp/", "tls/").replace("lease_ms = 1000", 'lease_ms = 1000\nkeys = "k"')
    (tmp_path / "s.toml").write_text(text)
    info = SwarmInfo.load(tmp_path / "s.toml")
    assert info.zenoh.keys == str(tmp_path / "k") and info.zenoh.mode == "peer"
