"""A swarm that flies signed end to end: per-UAV MAVLink keys, TLS and access control on.

Three real agents on the mock, each UAV's link signed with its own
``uav-<id>.mavlink.key`` from the swarm's keys folder (the mock vehicle holds
the same key, and no other), Zenoh on mutual TLS with access rules from the
same folder. The swarm takes off and covers a target with no Ẽ edge over r_c
in ground truth. Then a stranger on the network sends a force-disarm straight
to a flying vehicle's MAVLink port: unsigned, signed with a random key, and
signed with another UAV's key. The mock drops every one (its counters say so,
and its received record holds none), the vehicle stays armed at altitude, and
the agents refused no frame from the vehicles all along: the mock signed all
of its traffic with the right per-vehicle key. A positive control signed with
the victim's own key is answered, so the stranger did reach the vehicle.
"""

from __future__ import annotations

import secrets
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import signing_key
from agent.pki import init_keys
from sitl_mock.control import request
from tests.agent.swarm_proc import Swarm, small_swarm

from .stranger import Stranger

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(240)]

ATTEMPTS = 3
"""Force-disarms per kind of forgery."""


def _status(sw: Swarm) -> list[dict[str, Any]]:
    answer = request(sw.control_port, {"op": "status"})
    assert answer["ok"], answer
    vehicles: list[dict[str, Any]] = answer["vehicles"]
    return vehicles


def _flying(v: dict[str, Any], altitude_m: float) -> bool:
    return bool(v["armed"]) and v["landed"] == "IN_AIR" and -v["down_m"] > altitude_m - 3.0


def test_signed_swarm_flies_and_a_strangers_disarm_is_dropped(tmp_path: Path) -> None:
    scenario = small_swarm(3, 5)
    name = "signed3"
    keys = tmp_path / "keys"
    init_keys(keys, name, [(u.id, ["127.0.0.1"]) for u in scenario.uavs], ["ops"])
    with Swarm(scenario, tmp_path / "run", name=name, keys=keys, signing=keys) as sw:
        cfg = sw.cfg
        own = {u.id: signing_key(cfg, u.id) for u in cfg.uavs}
        assert None not in own.values() and len(set(own.values())) == len(own)
        assert cfg.zenoh.keys == str(keys) and not cfg.zenoh.insecure
        t_start = time.time()
        sw.wait(sw.ready, 120, "every agent in formation")
        t_ready = time.time() - t_start
        vehicles = _status(sw)
        assert all(v["signed"] for v in vehicles), vehicles
        # The agents signed everything with the right key from their first frame.
        for v in vehicles:
            assert v["stats"].get("unsigned", 0) == 0, v
            assert v["stats"].get("bad_signature", 0) == 0, v

        x, y = max(((u.x, u.y) for u in cfg.uavs), key=lambda p: p[0])
        reply = sw.submit(x + 2.5 * cfg.r_s, y)  # out of everyone's sensing range: they fly
        assert reply.accepted, reply
        sw.wait(lambda: reply.target_id in sw.statuses("covered"), 90, "the target covered")
        t_covered = time.time() - t_start
        moved = sw.truth.positions_at(time.time())
        assert max(px for px, _ in moved.values()) > x + cfg.r_s, moved
        sw.wait(sw.ready, 30, "every agent ready again")

        # The stranger picks a flying vehicle and its port.
        index = len(cfg.uavs) - 1
        victim = cfg.uavs[index]
        other = cfg.uavs[0]
        altitude = cfg.altitude_of(victim.id)
        before = _status(sw)[index]
        assert _flying(before, altitude), before
        port = before["udp_port"]
        t_attack = time.time()
        unsigned = Stranger(port)
        random_key = Stranger(port, key=secrets.token_bytes(32), link_id=1)
        borrowed = Stranger(port, key=own[other.id], link_id=2)  # another UAV's key
        holder = Stranger(port, key=own[victim.id], link_id=3)  # the control: the right key
        try:
            for _ in range(ATTEMPTS):
                for s in (unsigned, random_key, borrowed):
                    s.force_disarm(victim.sysid)
                time.sleep(0.1)
            for s in (unsigned, random_key, borrowed):
                assert not s.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.5), "a forgery was answered"
            holder.command(
                victim.sysid, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            )
            assert holder.acks(mav.MAV_CMD_REQUEST_MESSAGE, 2.0), "the key holder got no answer"
            addresses = {s.address for s in (unsigned, random_key, borrowed)}
        finally:
            for s in (unsigned, random_key, borrowed, holder):
                s.close()

        stats = _status(sw)[index]["stats"]
        assert stats.get("unsigned", 0) == ATTEMPTS, stats
        assert stats.get("bad_signature", 0) == 2 * ATTEMPTS, stats
        record = request(
            sw.control_port, {"op": "received", "vehicle": index, "since_wall_s": t_attack}
        )
        assert record["ok"], record
        forged = [c for c in record["counts"] if c[1] in addresses]
        assert not forged, f"the vehicle decoded a stranger's frame: {forged}"
        assert not [e for e in record["entries"] if e["command"] == 400], record["entries"]

        # Ground truth: still armed and at altitude, a few seconds on; the swarm flies on.
        for _ in range(20):
            sw.pump(0.1)
        after = _status(sw)
        assert _flying(after[index], altitude), after[index]
        assert all(v["armed"] for v in after), after
        assert all(p.poll() is None for p in sw.agents.values()), sw.log_tails()
        members = set(cfg.topology.ids)
        latest = {m.uav: m for m in sw.received if type(m).__name__ == "State"}
        assert members <= set(latest) and all(latest[u].phase == "ready" for u in members)
        assert not sw.events("taken_over"), sw.events("taken_over")
        longest, when = sw.longest_live_edge()
        assert longest <= cfg.r_c, f"an edge reached {longest:.2f} m in ground truth at {when}"

    # The agents' side: no frame from the vehicles was refused (the mock signed it all right).
    for log in sw.logs:
        if log.name.startswith("agent"):
            text = log.read_text(errors="replace")
            assert "locked to the autopilot" in text, text[-2000:]
            assert "frame(s) so far" not in text, text[-2000:]
    print(f"signed swarm: ready {t_ready:.1f} s, target covered {t_covered:.1f} s after start")
