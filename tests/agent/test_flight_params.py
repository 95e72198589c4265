"""Leave no trace: the PX4 parameters the agent changes come back when it lands or stops."""

from __future__ import annotations

import time

import pytest

from agent.autopilots import Px4
from agent.config import SETPOINT_LOSS_MARGIN_S, load
from agent.flight import Flight
from agent.mavlink_link import MavlinkLink
from gcs.local import free_port_base
from sitl_mock import Fleet, FleetConfig

from .swarm_proc import fast_vertical

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(120)]

CHANGED = ("MIS_TAKEOFF_ALT", "MPC_XY_VEL_MAX", "COM_OF_LOSS_T")


def test_px4_parameters_are_read_first_and_restored_on_landing() -> None:
    base = free_port_base(2)
    cfg = load(
        "config/demo.toml",
        ["swarm.altitude_m=6.0", "swarm.v_max=5.0", "mavlink.startup_timeout_s=30"],
    )
    # the climb and the landing are not the point: 8 m/s up, 2 m/s down (none of CHANGED)
    fleet_cfg = FleetConfig(count=1, flavour="px4", base_port=base, ekf_delay_s=0.5,
                            params=fast_vertical("px4"))  # fmt: skip
    with Fleet(fleet_cfg):
        link = MavlinkLink(f"udpin://127.0.0.1:{base}", 1)
        flight = Flight(cfg, 0, link)
        try:
            flight.connect()
            assert flight.failed is None, flight.failed
            before = {n: link.get_param(n) for n in CHANGED}
            before["GF_ACTION"] = link.params.saved["GF_ACTION"]  # the fence is already on
            assert before["GF_ACTION"] == 2, "PX4's default breach action: hold"
            flight.launch(60)
            assert flight.ready.is_set(), flight.failed
            during = {n: link.get_param(n) for n in (*CHANGED, "GF_ACTION")}
            assert during["MIS_TAKEOFF_ALT"] == pytest.approx(6.0)
            assert during["MPC_XY_VEL_MAX"] == pytest.approx(cfg.v_max * 1.5)
            bound = cfg.link.position_silence_s + SETPOINT_LOSS_MARGIN_S
            assert during["COM_OF_LOSS_T"] == pytest.approx(bound), "cut off, it stops"
            assert all(during[n] != before[n] for n in CHANGED), (before, during)
            assert set(link.params.saved) == set(Px4.params_changed), "as documented"
            assert during["GF_ACTION"] == 3
            flight.land()
            after = {n: link.get_param(n) for n in CHANGED}
            assert after == {n: before[n] for n in CHANGED}, "the owner's values are back"
            assert link.get_param("GF_ACTION") == 3, "the fence's stay while it is up"
            assert list(link.params.saved) == ["GF_ACTION"]
            deadline = time.monotonic() + 60
            while link.telemetry.armed and time.monotonic() < deadline:
                time.sleep(0.2)
            assert not link.telemetry.armed, "landed and disarmed"
            flight.close()  # on the ground: fence cleared, then GF_ACTION back
            assert flight.fence == "removed"
            assert link.get_param("GF_ACTION") == before["GF_ACTION"]
            assert link.params.saved == {}
        finally:
            flight.close()
            link.close()
