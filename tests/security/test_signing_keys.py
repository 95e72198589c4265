"""Per-UAV MAVLink signing keys: agent config, the mock's per-vehicle keys, the swarm files."""

from __future__ import annotations

import logging
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import load, parse, signing_key
from agent.errors import ConfigError
from agent.mavlink_link import MavlinkLink
from agent.pki import init_keys
from experiments.swarmfiles import write_swarm_files
from gcs.local import free_port_base
from sitl_mock import Fleet, FleetConfig, SigningConfig
from sitl_mock.config import load_toml
from tests.agent.link_peer import Peer, wait_until
from tests.agent.swarm_proc import small_swarm

from .stranger import Stranger

pytestmark = pytest.mark.live

KEY_A = bytes(range(32))
KEY_B = bytes(range(32, 64))
DEMO = Path(__file__).parents[2] / "config" / "demo.toml"


def _key_file(path: Path, key: bytes, mode: int = 0o600) -> Path:
    path.write_text(key.hex() + "\n")
    path.chmod(mode)
    return path


def _data(swarm_key: str | None = None, **per_uav: str) -> dict[str, Any]:
    """The demo swarm's decoded TOML; ``per_uav``: ``u<id>=file`` sets that UAV's key file."""
    data = tomllib.loads(DEMO.read_text())
    if swarm_key is not None:
        data["swarm"]["signing_key_file"] = swarm_key
    for u in data["uav"]:
        if f"u{u['id']}" in per_uav:
            u["signing_key_file"] = per_uav[f"u{u['id']}"]
    return data


def test_a_uavs_own_key_overrides_the_swarms_and_paths_are_relative_to_the_file(
    tmp_path: Path,
) -> None:
    _key_file(tmp_path / "swarm.key", KEY_A)
    (tmp_path / "k").mkdir()
    _key_file(tmp_path / "k" / "uav-1.mavlink.key", KEY_B)
    cfg = parse(_data("swarm.key", u1="k/uav-1.mavlink.key"), base_dir=tmp_path)
    assert cfg.uav(1).signing_key_file == str(tmp_path / "k" / "uav-1.mavlink.key")
    assert cfg.uav(0).signing_key_file is None
    assert signing_key(cfg, 1) == KEY_B
    assert signing_key(cfg, 0) == KEY_A == signing_key(cfg, 2)
    no_keys = parse(_data(), base_dir=tmp_path)
    assert signing_key(no_keys, 0) is None


def test_only_the_own_uavs_key_file_need_exist(tmp_path: Path) -> None:
    """An airframe holds its own key only: loading the swarm file never reads the others'."""
    _key_file(tmp_path / "uav-0.mavlink.key", KEY_A)
    cfg = parse(
        _data(u0="uav-0.mavlink.key", u1="uav-1.mavlink.key", u2="uav-2.mavlink.key"),
        base_dir=tmp_path,
    )
    assert signing_key(cfg, 0) == KEY_A
    with pytest.raises(ConfigError, match=r"uav\[1\]\.signing_key_file: cannot read .*uav-1"):
        signing_key(cfg, 1)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("00" * 31, "holds 62 characters, not 64 hex digits"),
        ("zz" * 32, "is not 64 hex digits"),
        ("", "holds 0 characters"),
    ],
)
def test_a_bad_key_file_is_a_config_error_naming_the_key(
    tmp_path: Path, content: str, match: str
) -> None:
    (tmp_path / "bad.key").write_text(content)
    (tmp_path / "bad.key").chmod(0o600)
    cfg = parse(_data(u2="bad.key"), base_dir=tmp_path)
    with pytest.raises(ConfigError, match=rf"uav\[2\]\.signing_key_file: .*bad\.key {match}"):
        signing_key(cfg, 2)
    (tmp_path / "bin.key").write_bytes(b"\xff" * 64)
    with pytest.raises(ConfigError, match="not 64 hex digits"):
        signing_key(parse(_data("bin.key"), base_dir=tmp_path), 0)


def test_config_keys_are_type_checked() -> None:
    d = _data()
    d["uav"][0]["signing_key_file"] = 7
    with pytest.raises(ConfigError, match=r"uav\[0\]\.signing_key_file: expected str"):
        parse(d)
    d["uav"][0]["signing_key_file"] = ""
    with pytest.raises(ConfigError, match=r"uav\[0\]\.signing_key_file: empty"):
        parse(d)


def test_a_world_readable_key_gets_a_warning_and_still_works(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    _key_file(tmp_path / "open.key", KEY_A, 0o644)
    _key_file(tmp_path / "shut.key", KEY_B, 0o600)
    cfg = parse(_data(u0="open.key", u1="shut.key"), base_dir=tmp_path)
    with caplog.at_level(logging.WARNING, "tpmp.config"):
        assert signing_key(cfg, 1) == KEY_B
        assert not caplog.records
        assert signing_key(cfg, 0) == KEY_A
    assert len(caplog.records) == 1
    assert "uav[0].signing_key_file" in caplog.text and "chmod 600" in caplog.text
    assert "644" in caplog.text


def test_the_agent_stops_at_start_on_a_bad_key(tmp_path: Path) -> None:
    from agent.node import Node

    (tmp_path / "bad.key").write_text("not a key")
    cfg = parse(_data(u0="bad.key"), base_dir=tmp_path)
    assert Node(cfg, 0).run() == 2  # before any Zenoh session or MAVLink socket opens


def test_mock_vehicles_have_their_own_keys_over_the_fleets(tmp_path: Path) -> None:
    toml = tmp_path / "sitl.toml"
    toml.write_text(
        f'signing_key = "{KEY_A.hex()}"\ncount = 3\n'
        f'[[vehicle]]\nnorth_m = 0.0\neast_m = 0.0\nsigning_key = "{KEY_B.hex()}"\n'
        "[[vehicle]]\nnorth_m = 5.0\neast_m = 0.0\n"
        "[[vehicle]]\nnorth_m = 10.0\neast_m = 0.0\n"
    )
    cfg = FleetConfig(**load_toml(toml))
    assert cfg.signing_of(0) == SigningConfig(KEY_B)
    assert cfg.signing_of(1) == SigningConfig(KEY_A) == cfg.signing_of(2)
    toml.write_text('[[vehicle]]\nnorth_m = 0.0\neast_m = 0.0\nsigning_key = "abcd"\n')
    with pytest.raises(ValueError, match=r"\[\[vehicle\]\] 0: bad signing_key"):
        load_toml(toml)
    with pytest.raises(ValueError, match="2 signing entries given for 3 vehicles"):
        FleetConfig(count=3, vehicle_signing=(None, SigningConfig(KEY_A)))


def test_the_mock_cli_cuts_and_restricts_per_vehicle_keys(tmp_path: Path) -> None:
    import argparse

    from sitl_mock import cli

    toml = tmp_path / "sitl.toml"
    toml.write_text(
        "".join(
            f'[[vehicle]]\nnorth_m = {5.0 * i}\neast_m = 0.0\nsigning_key = "{k.hex()}"\n'
            for i, k in enumerate((KEY_A, KEY_B, KEY_A))
        )
    )
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    cfg = cli._config(parser.parse_args(["--config", str(toml)]))
    assert [s.key for s in cfg.vehicle_signing if s is not None] == [KEY_A, KEY_B, KEY_A]
    args = parser.parse_args(["--config", str(toml), "--count", "2", "--allow-unsigned", ""])
    cfg = cli._config(args)
    assert cfg.count == 2 and len(cfg.vehicle_signing) == 2
    assert all(s is not None and not s.allow_unsigned for s in cfg.vehicle_signing)


@pytest.mark.timeout(60)
def test_a_mock_vehicle_takes_only_its_own_key() -> None:
    base = free_port_base(2)
    cfg = FleetConfig(
        count=2,
        base_port=base,
        ekf_delay_s=0.0,
        vehicle_signing=(SigningConfig(KEY_A), SigningConfig(KEY_B)),
    )
    with Fleet(cfg) as fleet:
        assert fleet.signed(0) and fleet.signed(1)
        request = (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        for i, key, other in ((0, KEY_A, KEY_B), (1, KEY_B, KEY_A)):
            wrong = Stranger(fleet.vehicle_port(i), key=other, link_id=1)
            right = Stranger(fleet.vehicle_port(i), key=key, link_id=2)
            try:
                wrong.command(i + 1, *request)
                assert not wrong.acks(request[0], 1.0), "another vehicle's key was taken"
                assert fleet.stats(i)["bad_signature"] == 1
                right.command(i + 1, *request)
                assert right.acks(request[0], 2.0), "its own key was refused"
            finally:
                wrong.close()
                right.close()


@pytest.mark.timeout(60)
def test_a_badly_signed_frame_does_not_block_the_key_holders_stream() -> None:
    """As in the firmware's C library: the signature is checked before the timestamp is kept."""
    base = free_port_base(1)
    cfg = FleetConfig(count=1, base_port=base, ekf_delay_s=0.0, signing=SigningConfig(KEY_A))
    request = (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    with Fleet(cfg) as fleet:
        # The forger claims the key holder's stream, an hour ahead of its clock.
        forger = Stranger(fleet.vehicle_port(0), key=KEY_B, link_id=4, ahead_s=3600.0)
        holder = Stranger(fleet.vehicle_port(0), key=KEY_A, link_id=4)
        try:
            for _ in range(3):
                forger.command(1, *request)
            assert not forger.acks(request[0], 0.5)
            assert fleet.stats(0)["bad_signature"] == 3
            holder.command(1, *request)
            assert holder.acks(request[0], 2.0), "the forger's timestamp blocked the key holder"
            assert fleet.stats(0)["bad_signature"] == 3
        finally:
            forger.close()
            holder.close()


@pytest.mark.timeout(30)
def test_a_forged_heartbeat_before_the_lock_does_not_lock_the_agent_out() -> None:
    """A stranger's badly signed heartbeat on the autopilot's stream, an hour ahead."""
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1, signing_key=KEY_A)
    forger = Stranger(port, key=KEY_B, sysid=1, link_id=0, ahead_s=3600.0)
    forger.mav.srcComponent = 1
    peer: Peer | None = None
    try:
        forger.send(forger.mav.heartbeat_encode(2, 3, 0, 0, 4))
        wait_until(lambda: link.stats["bad_signature"] == 1, 5, "the forgery refused")
        peer = Peer(agent_port=port, signing_key=KEY_A)
        wait_until(lambda: link.flavour is not None, 5, "the real autopilot heard")
        assert link.stats["bad_signature"] == 1
    finally:
        for x in (peer, forger, link):
            if x is not None:
                x.close()


@pytest.mark.timeout(30)
def test_the_link_logs_refused_frames_sparingly(caplog: pytest.LogCaptureFixture) -> None:
    port = free_port_base(1)
    with caplog.at_level(logging.WARNING, "tpmp.mavlink"):
        link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1, signing_key=KEY_A)
        peer = Peer(agent_port=port, signing_key=KEY_B, hb_hz=50.0)
        try:
            wait_until(lambda: link.stats["bad_signature"] >= 40, 10, "40 refused frames")
        finally:
            peer.close()
            link.close()
    lines = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    n = link.stats["bad_signature"]
    assert lines and "refused 1 badly signed or replayed frame(s)" in lines[0]
    assert "system 1 component 1 message 0" in lines[0]
    assert len(lines) <= n.bit_length() + 1, lines  # logarithmic in the count


def test_swarm_files_give_each_uav_and_its_vehicle_the_same_own_key(tmp_path: Path) -> None:
    scenario = small_swarm(3, 5)
    keys = tmp_path / "keys"
    init_keys(keys, "signed", [(u.id, ["127.0.0.1"]) for u in scenario.uavs], ["ops"])
    files = write_swarm_files(scenario, tmp_path / "run", name="signed", signing=keys)
    assert stat.S_IMODE(os.stat(files.sitl).st_mode) == 0o600
    cfg = load(files.swarm)
    fleet = FleetConfig(**load_toml(files.sitl))
    own = {u.id: signing_key(cfg, u.id) for u in cfg.uavs}
    assert len(set(own.values())) == 3 and None not in own.values()
    for i, u in enumerate(cfg.uavs):
        assert u.sysid == i + 1
        vehicle = fleet.signing_of(i)
        assert vehicle is not None and vehicle.key == own[u.id]
    assert fleet.signing is None  # no fleet-wide key: a vehicle takes its own only
    plain = write_swarm_files(scenario, tmp_path / "plain", name="plain")
    assert "signing" not in plain.swarm.read_text() + plain.sitl.read_text()
    assert tomllib.loads(plain.sitl.read_text())["count"] == 3
    with pytest.raises(ValueError, match=r"uav-\d+\.mavlink\.key: no MAVLink signing key"):
        write_swarm_files(scenario, tmp_path / "nokeys", signing=tmp_path / "empty")
