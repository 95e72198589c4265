"""The system-test swarm's own settings: what they change, and that the mock takes them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from gcs.session import SwarmInfo
from sitl_mock import FleetConfig
from sitl_mock.autopilots import AUTOPILOTS
from sitl_mock.config import load_toml
from sitl_mock.params import ParamTable

from .swarm_proc import OBSERVER_REDIAL, Swarm, fast_vertical, observer_info, small_swarm

pytestmark = pytest.mark.live


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_a_test_swarm_climbs_at_8_m_s_and_the_mock_accepts_the_limits(
    flavour: str, tmp_path: Path
) -> None:
    sw = Swarm(small_swarm(3, 1), tmp_path / "fast", flavour=flavour)
    cfg = FleetConfig(**load_toml(sw.files.sitl))
    assert cfg.count == 3 and len(cfg.positions) == 3, "the vehicles' tables are untouched"
    table = ParamTable(AUTOPILOTS[flavour]().param_specs, dict(cfg.params))  # raises if refused
    assert table.si("speed_up") == pytest.approx(8.0)
    default = Swarm(small_swarm(3, 1), tmp_path / "slow", flavour=flavour, fast_climb=False)
    assert FleetConfig(**load_toml(default.files.sitl)).params == ()
    table = ParamTable(AUTOPILOTS[flavour]().param_specs, dict(fast_vertical(flavour)))
    assert table.si("speed_up") == pytest.approx(8.0)
    assert table.si("land_speed") == pytest.approx(2.0)
    assert table.si("speed_h") == ParamTable(AUTOPILOTS[flavour]().param_specs).si("speed_h")


def test_the_observer_redials_the_agents_but_not_the_routers(tmp_path: Path) -> None:
    sw = Swarm(small_swarm(3, 1), tmp_path)
    info = observer_info(sw.info)
    assert info.endpoints == tuple(e + OBSERVER_REDIAL for e in sw.info.endpoints)
    assert observer_info(info) == info, "applied once"
    router = "tcp/127.0.0.1:7447"
    routed = dataclasses.replace(
        sw.info,
        endpoints=(*sw.info.endpoints, router),
        zenoh=dataclasses.replace(sw.info.zenoh, connect=(router,)),
    )
    assert observer_info(routed).endpoints[-1] == router
    assert SwarmInfo.load(sw.files.swarm) == sw.info, "the swarm's own file is untouched"
