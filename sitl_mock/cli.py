"""``tpmp sitl``: serve N mock vehicles; ``tpmp sitl fault|clear|status``: talk to them.

Serving::

    tpmp sitl --count 10 --flavour ardupilot --speedup 2 --control-port 14500

Fault injection into a running fleet (through its ``--control-port``)::

    tpmp sitl fault --control-port 14500 --vehicle 3 kill
    tpmp sitl fault --control-port 14500 --vehicle 3 link-loss --duration 5
    tpmp sitl clear --control-port 14500 --vehicle 3
    tpmp sitl reboot --control-port 14500 --vehicle 3
    tpmp sitl clock --control-port 14500 --vehicle 3 --offset 2.5
    tpmp sitl received --control-port 14500 --vehicle 3 --since 1765000000
    tpmp sitl status --control-port 14500
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import signal
import sys
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from sitl_mock.config import FleetConfig, load_toml
from sitl_mock.endpoint import SigningConfig
from sitl_mock.geo import GeoPoint
from sitl_mock.states import Fault
from sitl_mock.values import Environment

__all__ = ["add_arguments", "run"]


def _home(text: str) -> GeoPoint:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
        return GeoPoint(lat, lon, alt)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--home wants LAT,LON,ALT: {exc}") from exc


def _ids(text: str) -> frozenset[int]:
    try:
        return frozenset(int(v) for v in text.split(",") if v.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"message ids wanted: {exc}") from exc


def _floats(n: int) -> Callable[[str], tuple[float, ...]]:
    def parse(text: str) -> tuple[float, ...]:
        values = tuple(float(v) for v in text.split(","))
        if len(values) != n or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"{n} comma-separated finite numbers wanted")
        return values

    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``sitl`` options and its ``fault``/``clear``/``status`` actions."""
    parser.add_argument("--count", type=int, help="number of vehicles (default 1)")
    parser.add_argument("--flavour", choices=["ardupilot", "px4"], help="default px4")
    parser.add_argument("--home", type=_home, help="LAT,LON,ALT of the fleet home")
    parser.add_argument("--base-port", type=int, help="vehicle i streams to this + i (14540)")
    parser.add_argument("--observer-base-port", type=int, help="read-only telemetry copies")
    parser.add_argument("--control-port", type=int, help="UDP port of the control endpoint")
    parser.add_argument("--signing-key", help="64 hex digits: enforce MAVLink 2 signing")
    parser.add_argument(
        "--allow-unsigned",
        type=_ids,
        default=None,
        metavar="IDS",
        help="message ids accepted unsigned under signing (default 0,109: "
        "HEARTBEAT, RADIO_STATUS; '' for none)",
    )
    parser.add_argument("--speedup", type=float, help="sim seconds per wall second (1)")
    parser.add_argument(
        "--ekf-delay", type=float, help="sim seconds to the GPS fix and EKF position (40)"
    )
    parser.add_argument(
        "--lenient",
        action="store_true",
        default=None,
        help="the pre-issue-13 mock (transition only): full telemetry unasked on every link, "
        "positions before the fix, no ArduPilot start-up mode revert",
    )
    parser.add_argument(
        "--mode-revert", type=float, help="ArduPilot: sim s to the start-up mode revert (2)"
    )
    parser.add_argument(
        "--tcp-base-port", type=int, help="vehicle i also serves TCP on this + 10·i (like SITL)"
    )
    parser.add_argument(
        "--tcp-no-wait",
        dest="tcp_wait",
        action="store_false",
        default=None,
        help="with --tcp-base-port: boot at once instead of at the first TCP connection",
    )
    parser.add_argument("--pty", action="store_true", default=None,
                        help="also serve each vehicle on a pseudo-terminal (path printed)")
    parser.add_argument("--pty-dir", help="symlink DIR/vehicle<i> to each pty (implies --pty)")
    parser.add_argument("--clock-offset", type=float, help="seconds added to SYSTEM_TIME (0)")
    parser.add_argument("--mav-type", type=int, help="HEARTBEAT.type (2 quadrotor; 1 plane)")
    parser.add_argument(
        "--stream-param-names",
        choices=["MAV", "SR"],
        help="ArduPilot stream-rate parameters: MAVn_* (4.7+, default) or SRn_* (older)",
    )
    parser.add_argument("--telemetry-hz", type=float, help="position/attitude rate (10)")
    parser.add_argument("--wind", type=_floats(3), metavar="N,E,D", help="steady wind, m/s")
    parser.add_argument("--gust", type=float, help="gust standard deviation, m/s")
    parser.add_argument("--gps-noise", type=float, help="GPS noise standard deviation, m")
    parser.add_argument("--seed", type=int, help="random seed (vehicle i uses seed + i)")
    parser.add_argument("--config", help="TOML file (positions, params, environment)")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="log warnings only (default: one INFO line per refusal)")
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    fault = actions.add_parser("fault", help="inject a fault into a running fleet")
    fault.add_argument("fault", choices=[f.value for f in Fault])
    fault.add_argument("--vehicle", type=int, required=True, help="0-based vehicle index")
    fault.add_argument("--duration", type=float, default=0.0, help="link-loss sim seconds")
    clear = actions.add_parser("clear", help="clear GPS/link faults of a vehicle")
    clear.add_argument("--vehicle", type=int, required=True)
    reboot = actions.add_parser("reboot", help="reboot a vehicle's autopilot")
    reboot.add_argument("--vehicle", type=int, required=True)
    clock = actions.add_parser("clock", help="set a vehicle's GPS-time offset (SYSTEM_TIME)")
    clock.add_argument("--vehicle", type=int, required=True)
    clock.add_argument("--offset", type=float, required=True, help="seconds ahead (+) or behind")
    received = actions.add_parser("received", help="what a vehicle received, as JSON")
    received.add_argument("--vehicle", type=int, required=True)
    received.add_argument("--since", type=float, help="Unix time (default: everything)")
    status = actions.add_parser("status", help="print the fleet's state as JSON")
    for action in (fault, clear, reboot, clock, received, status):
        # SUPPRESS keeps a --control-port given before the action from being reset.
        action.add_argument(
            "--control-port",
            type=int,
            default=argparse.SUPPRESS,
            help="the fleet's control endpoint port",
        )


def _config(args: argparse.Namespace) -> FleetConfig:
    kwargs: dict[str, Any] = load_toml(args.config) if args.config else {}
    flags = {
        "count": args.count,
        "flavour": args.flavour,
        "home": args.home,
        "base_port": args.base_port,
        "observer_base_port": args.observer_base_port,
        "control_port": args.control_port,
        "speedup": args.speedup,
        "ekf_delay_s": args.ekf_delay,
        "telemetry_hz": args.telemetry_hz,
        "lenient": args.lenient,
        "mode_revert_s": args.mode_revert,
        "tcp_base_port": args.tcp_base_port,
        "tcp_wait": args.tcp_wait,
        "pty": args.pty,
        "pty_dir": args.pty_dir,
        "clock_offset_s": args.clock_offset,
        "mav_type": args.mav_type,
        "stream_param_names": args.stream_param_names,
    }
    kwargs.update({k: v for k, v in flags.items() if v is not None})
    if args.signing_key:
        kwargs["signing"] = SigningConfig.from_hex(args.signing_key, args.allow_unsigned)
    if args.allow_unsigned is not None and "vehicle_signing" in kwargs:
        allowed = frozenset(args.allow_unsigned)
        kwargs["vehicle_signing"] = tuple(
            None if s is None else replace(s, allow_unsigned=allowed)
            for s in kwargs["vehicle_signing"]
        )
    env = {
        "wind_ned_m_s": args.wind,
        "gust_m_s": args.gust,
        "gps_noise_m": args.gps_noise,
        "seed": args.seed,
    }
    env = {k: v for k, v in env.items() if v is not None}
    if env:
        kwargs["environment"] = replace(kwargs.get("environment", Environment()), **env)
    per_vehicle = ("positions", "vehicle_signing")
    config = FleetConfig(**{k: v for k, v in kwargs.items() if k not in per_vehicle})
    if "positions" in kwargs:
        config = replace(config, positions=tuple(kwargs["positions"])[: config.count])
    if "vehicle_signing" in kwargs:
        config = replace(config, vehicle_signing=tuple(kwargs["vehicle_signing"])[: config.count])
    return config


def _remote(args: argparse.Namespace) -> int:
    from sitl_mock.control import request

    if args.control_port is None:
        print("--control-port is required", file=sys.stderr)
        return 2
    if args.action == "fault":
        payload = {
            "op": "fault",
            "vehicle": args.vehicle,
            "fault": args.fault,
            "duration_s": args.duration,
        }
    elif args.action in ("clear", "reboot"):
        payload = {"op": args.action, "vehicle": args.vehicle}
    elif args.action == "clock":
        payload = {"op": "clock", "vehicle": args.vehicle, "offset_s": args.offset}
    elif args.action == "received":
        payload = {"op": "received", "vehicle": args.vehicle}
        if args.since is not None:
            payload["since_wall_s"] = args.since
    else:
        payload = {"op": "status"}
    try:
        answer = request(args.control_port, payload)
    except OSError as exc:
        print(f"no answer from control port {args.control_port}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(answer, indent=1 if args.action in ("status", "received") else None))
    return 0 if answer.get("ok") else 1


def run(args: argparse.Namespace) -> int:
    """Serve the fleet until SIGINT/SIGTERM, or run a control action."""
    if args.action is not None:
        return _remote(args)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        config = _config(args)
    except ValueError as exc:
        print(f"tpmp sitl: {exc}", file=sys.stderr)
        return 2
    from sitl_mock.fleet import Fleet

    fleet = Fleet(config)
    signal.signal(signal.SIGTERM, lambda *_: fleet.stop())
    with fleet:
        for i in range(fleet.count):
            tcp, pty = fleet.tcp_port(i), fleet.pty_path(i)
            print(
                f"vehicle {i} sysid {i + 1} {config.flavour}: streams to udp "
                f"{config.host}:{fleet.port(i)} from :{fleet.vehicle_port(i)}"
                + (f", tcp {config.host}:{tcp}" if tcp is not None else "")
                + (f", pty {pty}" if pty is not None else ""),
                flush=True,
            )
        if config.lenient:
            print("lenient mock (pre-issue-13 behaviour): not what real firmware does", flush=True)
        if config.control_port is not None:
            print(f"control endpoint on udp {config.host}:{config.control_port}", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            fleet.wait()
    return 0
