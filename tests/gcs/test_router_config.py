"""A swarm behind a router: its files, its nodes' Zenoh settings, the router's, the demo's rule.

Pure: configurations are built and read, no session is opened
(``test_router.py`` runs a router and agents).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from agent.config import ZenohConfig, load, parse_zenoh
from agent.errors import ConfigError
from agent.security import session_config
from experiments.scenario import generate
from experiments.swarmfiles import write_swarm_files
from gcs.demo import use_router
from gcs.local import ROUTER_ABOVE
from gcs.router import router_config
from gcs.session import GcsError, SwarmInfo

ROUTER = "tcp/127.0.0.1:7447"
PEERS = ["tcp/127.0.0.1:7451", "tcp/127.0.0.1:7452"]


def _get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def test_a_client_dials_only_its_routers_and_listens_nowhere() -> None:
    z = ZenohConfig(mode="client", connect=(ROUTER,), insecure=True)
    conf = session_config(z, "s", [0, 1, 2], listen=PEERS[0], connect=PEERS, identity="uav-0")
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == [ROUTER]
    assert PEERS[0] not in json.dumps(_get(conf, "listen/endpoints"))


def test_a_peer_dials_its_routers_and_every_peer_and_listens_on_its_endpoint() -> None:
    z = ZenohConfig(mode="peer", connect=(ROUTER,), insecure=True)
    conf = session_config(
        z, "s", [0, 1, 2], listen="tcp/127.0.0.1:7450", connect=PEERS, identity="uav-0"
    )
    assert _get(conf, "connect/endpoints") == [ROUTER, *PEERS]
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7450"]


def test_client_mode_without_a_router_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"zenoh\.connect"):
        parse_zenoh({"mode": "client", "insecure": True}, PEERS)
    assert parse_zenoh({"mode": "client", "connect": [ROUTER], "insecure": True}, PEERS).connect


def test_swarm_files_behind_a_router_make_every_node_its_client(tmp_path: Path) -> None:
    files = write_swarm_files(generate(4, 0, 1), tmp_path, router=ROUTER)
    cfg = load(files.swarm)
    assert (cfg.zenoh.mode, cfg.zenoh.connect) == ("client", (ROUTER,))
    info = SwarmInfo.load(files.swarm)
    assert info.zenoh.mode == "client" and ROUTER in info.endpoints
    peer = load(write_swarm_files(generate(4, 0, 1), tmp_path / "p").swarm)
    assert (peer.zenoh.mode, peer.zenoh.connect) == ("peer", ())


def test_the_router_listens_where_its_clients_dial_with_the_swarms_lease(tmp_path: Path) -> None:
    info = SwarmInfo.load(write_swarm_files(generate(4, 0, 1), tmp_path, router=ROUTER).swarm)
    conf = router_config(info, info.zenoh.connect)
    assert _get(conf, "mode") == "router"
    assert _get(conf, "listen/endpoints") == [ROUTER]
    assert _get(conf, "connect/endpoints") == []
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "transport/link/tx/lease") == info.zenoh.lease_ms
    with pytest.raises(GcsError, match="no router"):
        router_config(info, ())


def test_the_router_refuses_a_secured_swarm(tmp_path: Path) -> None:
    info = SwarmInfo.load(write_swarm_files(generate(4, 0, 1), tmp_path, router=ROUTER).swarm)
    secured = dataclasses.replace(
        info, zenoh=ZenohConfig(mode="client", connect=("tls/127.0.0.1:7447",), keys=str(tmp_path))
    )
    with pytest.raises(GcsError, match="peer-to-peer"):
        router_config(secured, secured.zenoh.connect)


@pytest.mark.parametrize(
    ("choice", "k", "router"),
    [
        ("auto", ROUTER_ABOVE, False),
        ("auto", ROUTER_ABOVE + 1, True),
        ("auto", 10, False),
        ("peer", 100, False),
        ("router", 3, True),
    ],
)
def test_the_demo_meets_through_a_router_above_10_uavs_or_when_asked(
    choice: str, k: int, router: bool
) -> None:
    assert ROUTER_ABOVE == 10
    assert use_router(choice, k) is router
