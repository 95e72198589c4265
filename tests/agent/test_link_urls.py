"""MAVLink URLs: both spellings accepted and translated, anything else refused at load by key."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from agent.cli import with_link
from agent.config import load, parse
from agent.errors import ConfigError
from agent.urls import Serial, Tcp, UdpIn, UdpOut, parse_url

pytestmark = pytest.mark.live

DEMO = Path(__file__).parents[2] / "config" / "demo.toml"


@pytest.mark.parametrize(
    ("text", "parsed"),
    [
        ("udpin:127.0.0.1:14540", UdpIn("127.0.0.1", 14540)),
        ("udpin://0.0.0.0:14540", UdpIn("0.0.0.0", 14540)),
        ("udp://:14540", UdpIn("0.0.0.0", 14540)),
        ("udp:127.0.0.1:14550", UdpIn("127.0.0.1", 14550)),
        ("udpout://10.0.0.2:14555", UdpOut("10.0.0.2", 14555)),
        ("udpout:localhost:14555", UdpOut("localhost", 14555)),
        ("tcp://127.0.0.1:5760", Tcp("127.0.0.1", 5760)),
        ("tcp:127.0.0.1:5762", Tcp("127.0.0.1", 5762)),
        ("tcpout://sitl:5760", Tcp("sitl", 5760)),
        ("serial:///dev/ttyUSB0:57600", Serial("/dev/ttyUSB0", 57600)),
        ("serial:///dev/ttyACM0", Serial("/dev/ttyACM0", 57600)),
        ("/dev/ttyACM0", Serial("/dev/ttyACM0", 57600)),
        ("/dev/ttyAMA0,921600", Serial("/dev/ttyAMA0", 921600)),
        ("serial://COM3:115200", Serial("COM3", 115200)),
    ],
)
def test_accepted_forms(text: str, parsed: object) -> None:
    assert parse_url(text) == parsed
    assert parse_url(str(parsed)) == parsed, "the canonical form parses to itself"


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("", "empty"),
        ("tcpin://0.0.0.0:5760", "not supported"),
        ("udpbcast:10.0.0.255:14550", "not supported"),
        ("udpin://0.0.0.0", "HOST:PORT"),
        ("udpin://0.0.0.0:99999", "out of 1..65535"),
        ("udpout://:14550", "a host is needed"),
        ("tcp://bad host:5760", "bad host"),
        ("serial://ttyUSB0:57600", "/dev/"),
        ("serial:///dev/ttyUSB0:12345", "unusual baud"),
        ("14540", "not a MAVLink URL"),
    ],
)
def test_refused_forms_say_what_to_use(text: str, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        parse_url(text)


def test_the_baud_key_applies_to_a_device_without_one() -> None:
    assert parse_url("/dev/ttyACM0", baud=115200) == Serial("/dev/ttyACM0", 115200)
    assert parse_url("serial:///dev/ttyACM0:921600", baud=115200).baud == 921600


def _demo() -> dict:
    return tomllib.loads(DEMO.read_text())


def test_a_bad_url_is_refused_at_load_naming_the_key() -> None:
    d = _demo()
    d["uav"][2]["mavlink"] = "tcpin://0.0.0.0:5760"
    with pytest.raises(ConfigError, match=r"uav\[2\]\.mavlink: .*udpin://HOST:PORT"):
        parse(d)
    d = _demo()
    d["uav"][1]["mavlink"] = "/dev/ttyUSB0"
    d["uav"][1]["baud"] = 1234
    with pytest.raises(ConfigError, match=r"uav\[1\]\.mavlink: .*unusual baud rate 1234"):
        parse(d)


def test_link_section_keys_are_checked() -> None:
    d = _demo()
    d["mavlink"] = {"startup_timeout_s": 90, "clock_limit_s": 0.2, "tlog": "a.tlog"}
    cfg = parse(d)
    assert cfg.link.startup_timeout_s == 90 and cfg.link.clock_limit_s == 0.2
    assert cfg.link.tlog == "a.tlog" and cfg.link.fence
    for bad, key in (({"startup_timeout_s": -1}, "startup_timeout_s"), ({"nope": 1}, "nope")):
        d["mavlink"] = bad
        with pytest.raises(ConfigError, match=f"mavlink.*{key}"):
            parse(d)
    assert load(DEMO).link.startup_timeout_s == 120.0, "a cold-booted autopilot meets the default"


def test_cli_overrides_one_airframes_url_and_the_tlog() -> None:
    cfg = with_link(load(DEMO), 2, "serial:///dev/ttyUSB0:921600", "uav2.tlog")
    assert cfg.uav(2).mavlink == "serial:///dev/ttyUSB0:921600"
    assert cfg.uav(1).mavlink == load(DEMO).uav(1).mavlink
    assert cfg.link.tlog == "uav2.tlog"
    with pytest.raises(ConfigError, match=r"--mavlink: .*not supported"):
        with_link(load(DEMO), 2, "tcpin://0.0.0.0:1", None)


def test_tpmp_agent_refuses_a_bad_mavlink_option() -> None:
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "tpmp",
            "agent",
            "--config",
            str(DEMO),
            "--id",
            "1",
            "--mavlink",
            "tcpin://0.0.0.0:5760",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert "--mavlink" in p.stderr and "udpin://HOST:PORT" in p.stderr
