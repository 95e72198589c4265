"""``tpmp sitl`` argument handling (the process itself is exercised in test_fleet)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from sitl_mock import cli

pytestmark = pytest.mark.live


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    return parser.parse_args(argv)


def test_flags_build_the_fleet_config() -> None:
    key = "ab" * 32
    args = _parse(
        "--count",
        "4",
        "--flavour",
        "ardupilot",
        "--home=-35.1,149.2,600",
        "--base-port",
        "15000",
        "--observer-base-port",
        "16000",
        "--speedup",
        "2.5",
        "--ekf-delay",
        "0",
        "--telemetry-hz",
        "20",
        "--signing-key",
        key,
        "--allow-unsigned",
        "",
        "--wind",
        "1,2,0",
        "--gps-noise",
        "0.5",
        "--seed",
        "9",
    )
    cfg = cli._config(args)
    assert (cfg.count, cfg.flavour, cfg.base_port, cfg.observer_base_port) == (
        4,
        "ardupilot",
        15000,
        16000,
    )
    assert (cfg.home.lat_deg, cfg.home.lon_deg, cfg.home.alt_m) == (-35.1, 149.2, 600.0)
    assert (cfg.speedup, cfg.ekf_delay_s, cfg.telemetry_hz) == (2.5, 0.0, 20.0)
    assert cfg.signing is not None and cfg.signing.key == bytes.fromhex(key)
    assert cfg.signing.allow_unsigned == frozenset()
    assert cfg.environment.wind_ned_m_s == (1.0, 2.0, 0.0)
    assert (cfg.environment.gps_noise_m, cfg.environment.seed) == (0.5, 9)


def test_flags_override_the_config_file(tmp_path: Path) -> None:
    path = tmp_path / "f.toml"
    path.write_text(
        'flavour = "px4"\nspeedup = 3\n[[vehicle]]\nnorth_m = 1\neast_m = 1\n'
        "[[vehicle]]\nnorth_m = 2\neast_m = 2\n"
    )
    cfg = cli._config(_parse("--config", str(path), "--speedup", "1.5"))
    assert (cfg.count, cfg.speedup, cfg.positions) == (2, 1.5, ((1.0, 1.0), (2.0, 2.0)))


@pytest.mark.parametrize(
    "argv", [("--home", "1,2"), ("--wind", "1,nan,0"), ("--allow-unsigned", "x")]
)
def test_bad_flags_are_rejected(argv: tuple[str, ...]) -> None:
    with pytest.raises(SystemExit):
        _parse(*argv)


def test_bad_values_return_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.run(_parse("--count", "0")) == 2
    assert "count" in capsys.readouterr().err


def test_fault_action_takes_the_control_port_either_side() -> None:
    a = _parse("fault", "--control-port", "5", "--vehicle", "1", "link-loss", "--duration", "3")
    b = _parse("--control-port", "5", "fault", "--vehicle", "1", "kill")
    assert (a.action, a.control_port, a.fault, a.duration) == ("fault", 5, "link-loss", 3.0)
    assert (b.action, b.control_port, b.fault) == ("fault", 5, "kill")


def test_remote_action_without_a_listener_fails_cleanly() -> None:
    from .helpers import free_port_base

    port = free_port_base(1)
    assert cli.run(_parse("status", "--control-port", str(port))) == 1


def test_strictness_and_link_flags(tmp_path: Path) -> None:
    cfg = cli._config(_parse())
    assert not cfg.lenient and cfg.ekf_delay_s == 40.0 and cfg.tcp_base_port is None
    assert not cfg.serves_pty and cfg.mav_type == 2
    args = _parse(
        "--lenient", "--mode-revert", "1.5", "--tcp-base-port", "5760", "--pty-dir",
        str(tmp_path), "--clock-offset", "-3", "--mav-type", "1",
    )
    cfg = cli._config(args)
    assert cfg.lenient and cfg.mode_revert_s == 1.5 and cfg.tcp_base_port == 5760
    assert cfg.tcp_wait and not cli._config(_parse("--tcp-no-wait")).tcp_wait
    assert cfg.serves_pty and cfg.pty_dir == str(tmp_path)
    assert (cfg.clock_offset_s, cfg.mav_type) == (-3.0, 1)
    # the lenient switch in a TOML file, overridable by nothing but the file or the flag
    path = tmp_path / "sitl.toml"
    path.write_text("lenient = true\n")
    assert cli._config(_parse("--config", str(path))).lenient


def test_remote_reboot_and_received_need_a_vehicle() -> None:
    with pytest.raises(SystemExit):
        _parse("reboot", "--control-port", "1")
    args = _parse("received", "--control-port", "1", "--vehicle", "2", "--since", "5")
    assert (args.action, args.vehicle, args.since) == ("received", 2, 5.0)
