"""``tpmp agent --config FILE --id N [--join]``: run one UAV's agent (or print its routes).

``--id`` repeated, or ``--ids 0-9``, hosts several agents in one process
(:mod:`agent.host`): for simulation only; an airframe runs one agent.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys

from agent.config import SwarmConfig, load
from agent.errors import ConfigError
from agent.logs import DEFAULT_BACKUPS, DEFAULT_MAX_BYTES, configure
from agent.urls import parse_url


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options of ``tpmp agent``."""
    p.add_argument("--config", required=True, help="swarm configuration (TOML)")
    p.add_argument(
        "--id",
        type=int,
        action="append",
        default=[],
        help="this UAV's id; repeated, several agents in one process (simulation only)",
    )
    p.add_argument(
        "--ids",
        action="append",
        default=[],
        metavar="A-B",
        help="host these UAVs' agents in one process: a range or a list (0-9, 0,2,4); "
        "simulation only",
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key"
    )
    p.add_argument(
        "--join",
        action="store_true",
        help="bring this UAV into a running swarm (a reserve, or one that left) as a leaf of Ẽ",
    )
    p.add_argument(
        "--routes", action="store_true", help="print the static routes as `ip route` lines and exit"
    )
    p.add_argument(
        "--mavlink",
        metavar="URL",
        help="this airframe's autopilot link, overriding the config (e.g. serial:///dev/ttyACM0:115200)",
    )
    p.add_argument(
        "--tlog", metavar="PATH", help="record the MAVLink traffic with the autopilot to a .tlog"
    )
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.add_argument(
        "--log-file", metavar="PATH", help="also log to this file, rotating (see --log-max-bytes)"
    )
    p.add_argument(
        "--log-max-bytes",
        type=int,
        default=DEFAULT_MAX_BYTES,
        help=f"rotate the log file at this size (default {DEFAULT_MAX_BYTES})",
    )
    p.add_argument(
        "--log-backups",
        type=int,
        default=DEFAULT_BACKUPS,
        help=f"rotated log files to keep (default {DEFAULT_BACKUPS})",
    )
    p.add_argument(
        "--log-format",
        choices=["text", "json"],
        default="text",
        help="json: one object per line (time, level, logger, message, uav)",
    )


def ip_routes(cfg_path: str, uav: int, overrides: list[str]) -> list[str]:
    """``ip route`` lines for the UAV's static routing table over Ẽ."""
    cfg = load(cfg_path, overrides)
    addr = {u.id: u.address for u in cfg.uavs}
    table = cfg.topology.routing_table(cfg.uav(uav).id)
    return [f"ip route replace {addr[d]}/32 via {addr[h]}" for d, h in table.items()]


def with_link(cfg: SwarmConfig, uav: int, mavlink: str | None, tlog: str | None) -> SwarmConfig:
    """``cfg`` with one airframe's MAVLink URL and the .tlog path overridden (CLI options)."""
    if mavlink is not None:
        me = cfg.uav(uav)
        try:
            parse_url(mavlink, baud=me.baud)
        except ValueError as e:
            raise ConfigError(f"--mavlink: {e}") from None
        uavs = tuple(dataclasses.replace(u, mavlink=mavlink) if u is me else u for u in cfg.uavs)
        cfg = dataclasses.replace(cfg, uavs=uavs)
    if tlog is not None:
        cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, tlog=tlog))
    return cfg


def hosted_ids(cfg: SwarmConfig | None, ids: list[int], ranges: list[str]) -> list[int]:
    """The UAV ids the command line names, checked against the swarm; :class:`ConfigError`."""
    from agent.host import parse_ids

    try:
        out = parse_ids(ids, ranges)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if cfg is None:
        return out
    known = {u.id for u in cfg.uavs}
    unknown = [u for u in out if u not in known]
    if unknown:
        raise ConfigError(
            f"no UAV with id {', '.join(map(str, unknown))} in swarm {cfg.name!r} "
            f"(it has {', '.join(map(str, sorted(known)))})"
        )
    return out


def run(args: argparse.Namespace) -> int:
    """Load the configuration and run the agent(s) until SIGINT/SIGTERM."""
    if len(args.id) + len(args.ids) != 1 or args.ids:
        return _run_hosted(args)
    args.id = args.id[0]
    try:
        configure(
            args.id,
            level=args.log_level,
            fmt=args.log_format,
            file=args.log_file,
            max_bytes=args.log_max_bytes,
            backups=args.log_backups,
        )
        if args.routes:
            print("\n".join(ip_routes(args.config, args.id, args.set)))
            return 0
        cfg = with_link(load(args.config, args.set), args.id, args.mavlink, args.tlog)
        if cfg.uav(args.id).reserve and not args.join:
            raise ConfigError(f"UAV {args.id} is a reserve: start it with --join")
    except ConfigError as e:
        print(f"tpmp agent: error: {e}", file=sys.stderr)
        return 2
    from agent.node import Node
    from agent.security import init_zenoh_log

    init_zenoh_log()
    logging.getLogger("tpmp.cli").info(
        "agent for UAV %d of swarm %r starting (config %s)", args.id, cfg.name, args.config
    )
    node = Node(cfg, args.id, join=args.join)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: node.stop())
    return node.run()


def _run_hosted(args: argparse.Namespace) -> int:
    """Several agents in this process (:class:`agent.host.Host`), for simulation."""
    try:
        configure(
            None,
            level=args.log_level,
            fmt=args.log_format,
            file=args.log_file,
            max_bytes=args.log_max_bytes,
            backups=args.log_backups,
        )
        hosted_ids(None, args.id, args.ids)  # a malformed list is refused before the file is read
        if args.routes:
            raise ConfigError("--routes prints one UAV's routes: give one --id")
        if args.mavlink is not None:
            raise ConfigError("--mavlink overrides one airframe's link: give one --id")
        cfg = with_link(load(args.config, args.set), 0, None, args.tlog)
        ids = hosted_ids(cfg, args.id, args.ids)
        if args.tlog is not None and len(ids) > 1:
            raise ConfigError("--tlog records one link: give one --id")
        reserves = [u for u in ids if cfg.uav(u).reserve]
        if reserves and not args.join:
            raise ConfigError(f"UAV(s) {reserves} are reserves: start them with --join")
    except ConfigError as e:
        print(f"tpmp agent: error: {e}", file=sys.stderr)
        return 2
    from agent.host import Host
    from agent.security import init_zenoh_log

    init_zenoh_log()
    logging.getLogger("tpmp.cli").info(
        "%d agents of swarm %r in one process (simulation; config %s)",
        len(ids),
        cfg.name,
        args.config,
    )
    host = Host(cfg, ids, join=args.join)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: host.stop())
    return host.run()
