"""``tpmp gcs``: send targets and commands to a swarm, watch it, record it, plot it."""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import sys
import time
import tomllib
from pathlib import Path

from rich.console import Console
from rich.live import Live
from rich.measure import Measurement
from rich.table import Table

from agent.messages import (
    MAX_COUNT,
    Command,
    Decision,
    Event,
    InView,
    Reconfigure,
    TargetStatus,
    TargetSubmit,
)
from agent.security import init_zenoh_log
from gcs.record import Recorder
from gcs.session import GcsError, Session, SwarmInfo
from gcs.view import SwarmView, TopologyTimeline, snapshot

__all__ = ["add_arguments", "run"]

DEFAULT_SWARM = "config/demo.toml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register ``tpmp gcs`` and its subcommands."""
    p.add_argument(
        "--swarm", default=DEFAULT_SWARM, help=f"swarm configuration (default {DEFAULT_SWARM})"
    )
    p.add_argument(
        "--identity", help="on a secured swarm: our ground-station name in its keys folder"
    )
    sub = p.add_subparsers(dest="gcs_command", required=True, metavar="SUBCOMMAND")
    t = sub.add_parser("target", help="send one target; wait for its outcome")
    t.add_argument("x", type=float, nargs="?", help="metres east of the origin")
    t.add_argument("y", type=float, nargs="?", help="metres north of the origin")
    t.add_argument("--lat", type=float)
    t.add_argument("--lon", type=float)
    t.add_argument("--id", type=int, help="target id (default: the coordinator assigns one)")
    t.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for coverage")
    t.add_argument("--no-wait", action="store_true", help="return once accepted")
    ts = sub.add_parser("targets", help="stream a scenario's targets at their appearance times")
    ts.add_argument("scenario", help="scenario JSON (tpmp scenario)")
    ts.add_argument("--timeout", type=float, default=600.0)
    s = sub.add_parser("status", help="live view of every UAV")
    s.add_argument("--once", action="store_true", help="print one snapshot and exit")
    s.add_argument("--wait", type=float, default=2.0, help="seconds to listen before the snapshot")
    s.add_argument(
        "--json",
        action="store_true",
        help="one JSON object per line (docs/operator.md lists the fields), for scripts",
    )
    s.add_argument(
        "--interval",
        type=float,
        default=1.0,
        help="seconds between JSON lines, or between tables when stdout is not a terminal",
    )
    w = sub.add_parser("web", help="serve a live map of the swarm to a local browser")
    w.add_argument("--port", type=int, default=8080, help="TCP port (default 8080)")
    w.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1: only this machine reaches the page)",
    )
    w.add_argument(
        "--map", metavar="FILE", help="TOML with [map] tile_url (a basemap) and fence to draw"
    )
    sub.add_parser("routes", help="every UAV's static routing table")
    r = sub.add_parser("record", help="record all swarm traffic to JSON Lines until stopped")
    r.add_argument("file")
    r.add_argument("--duration", type=float, help="stop after this many seconds")
    pl = sub.add_parser("plot", help="plot a recording")
    pl.add_argument("file")
    pl.add_argument("--out", required=True, help="PNG to write")
    c = sub.add_parser("command", help="hold, resume, land, rtl or takeoff (all UAVs, or --uav)")
    c.add_argument("cmd", choices=["hold", "resume", "land", "rtl", "takeoff"])
    c.add_argument("--uav", type=int)
    lv = sub.add_parser("leave", help="take one UAV out of the swarm: it flies home and lands")
    lv.add_argument("uav", type=int)
    lv.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for recovery")
    rc = sub.add_parser("reconfigure", help="switch the swarm to a new topology (paper §5.2)")
    rc.add_argument("--topology", required=True, help="TOML or JSON file with edges = [[a, b], …]")
    rc.add_argument(
        "--positions", help="TOML or JSON file with [positions] id = [x, y]: where to go after"
    )
    rc.add_argument("--method", choices=["shrink", "solver"], default="shrink")
    rc.add_argument("--timeout", type=float, default=120.0)


def _fail(msg: str) -> int:
    print(f"tpmp gcs: error: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    """Dispatch a ``tpmp gcs`` subcommand."""
    # Zenoh's lines go to stdout, which is this command's output: only when RUST_LOG asks.
    # A ground station listens nowhere, so it has no refused link of its own to report.
    init_zenoh_log(None)
    try:
        info = SwarmInfo.load(args.swarm)
        if args.gcs_command == "plot":
            from gcs.plot import plot

            figures = plot(args.file, info, args.out)
            print(
                f"wrote {args.out}: {int(figures['covered'])} targets covered, "
                f"longest edge {figures['longest_edge']:.1f} m (r_c {info.r_c:g} m)"
            )
            return 0
        if args.gcs_command == "target" and (why := _target_error(args)) is not None:
            return _fail(why)
        with Session(info, identity=args.identity) as session:
            if args.gcs_command != "web":  # the page may open before the swarm is up
                session.wait_for_swarm()
            return _COMMANDS[args.gcs_command](session, args)
    except GcsError as e:
        return _fail(str(e))
    except KeyboardInterrupt:
        return 130


def _target_error(args: argparse.Namespace) -> str | None:
    """Why ``tpmp gcs target``'s arguments name no target, or None: checked before connecting."""
    if (args.x is None) != (args.y is None) or (args.lat is None) != (args.lon is None):
        return "give X and Y, or --lat and --lon"
    if (args.x is None) == (args.lat is None):
        return "give either X Y or --lat/--lon"
    values = [v for v in (args.x, args.y, args.lat, args.lon) if v is not None]
    if not all(math.isfinite(v) for v in values):
        return "coordinates must be finite numbers"
    if args.lat is not None and not -90.0 <= args.lat <= 90.0:
        return f"--lat {args.lat:g} is not a latitude (-90..90 degrees)"
    if args.lon is not None and not -180.0 <= args.lon <= 180.0:
        return f"--lon {args.lon:g} is not a longitude (-180..180 degrees)"
    if args.id is not None and not 0 <= args.id < 2**31:
        return f"--id {args.id} is not a target id (0..2147483647)"
    return None


def _target(session: Session, args: argparse.Namespace) -> int:
    sub = TargetSubmit(
        target_id=args.id, x=args.x, y=args.y, lat=args.lat, lon=args.lon, source="gcs"
    )
    reply = session.submit(sub)
    if not reply.accepted:
        print(f"refused: {reply.reason}")
        return 1
    print(f"accepted: target {reply.target_id} (#{reply.seq})", flush=True)
    if args.no_wait:
        return 0
    return _await(session, {reply.target_id: None}, args.timeout)


def _await(session: Session, pending: dict[int | None, object], timeout_s: float) -> int:
    """Print outcomes until every pending target is covered or given up."""
    deadline = time.time() + timeout_s
    done: set[int] = set()
    seen: set[int] = set()
    t_start = time.time()
    failed = 0
    while time.time() < deadline and len(done) < len(pending):
        for _, _, msg, _ in session.drain(0.2):
            if isinstance(msg, InView) and msg.target_id in pending and msg.target_id not in seen:
                seen.add(msg.target_id)
                after = msg.t - t_start
                print(f"in view: target {msg.target_id} by UAV {msg.uav} after {after:.1f} s")
                continue
            if (
                not isinstance(msg, TargetStatus)
                or msg.target_id not in pending
                or msg.target_id in done
            ):
                continue
            if msg.status == "covered":
                after = msg.t - t_start
                tid, by = msg.target_id, msg.by
                print(f"covered: target {tid} by UAV {by} after {after:.1f} s ({msg.reason})")
                done.add(msg.target_id)
            elif msg.status == "given_up":
                print(f"given up: target {msg.target_id}: {msg.reason}")
                done.add(msg.target_id)
                failed += 1
            elif msg.status == "waiting":
                print(f"waiting: target {msg.target_id}: {msg.reason}")
    missing = len(pending) - len(done)
    if missing:
        print(f"timed out: {missing} target(s) without an outcome after {timeout_s:g} s")
    return 1 if missing or failed else 0


def _targets(session: Session, args: argparse.Namespace) -> int:
    try:
        doc = json.loads(Path(args.scenario).read_text())
        specs = sorted(
            (
                (float(t.get("t", 0.0)), int(t["id"]), float(t["x"]), float(t["y"]))
                for t in doc["targets"]
            ),
        )
    except OSError as e:
        return _fail(f"{args.scenario}: cannot read: {e.strerror}")
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        return _fail(f"{args.scenario}: not a scenario with targets ({e})")
    bad = [tid for t, tid, x, y in specs if not all(math.isfinite(v) for v in (t, x, y))]
    if bad:
        return _fail(f"{args.scenario}: targets {bad} have non-finite times or coordinates")
    t0 = time.time()
    pending: dict[int | None, object] = {}
    refused = 0
    for t, tid, x, y in specs:
        time.sleep(max(0.0, t0 + t - time.time()))
        reply = session.submit(TargetSubmit(target_id=tid, x=x, y=y, source="scenario"))
        if reply.accepted:
            print(f"accepted: target {reply.target_id} at t = {time.time() - t0:.1f} s", flush=True)
            pending[reply.target_id] = None
        else:
            print(f"refused: target {tid}: {reply.reason}", flush=True)
            refused += 1
    code = _await(session, pending, args.timeout)
    return 1 if refused else code


def _status_table(view: SwarmView, now: float) -> Table:
    pending = view.count("accepted") + view.count("waiting")
    tab = Table(
        title=f"epoch {view.epoch} · topology v{view.version} · "
        f"targets: {view.count('covered')} covered, {view.count('in_view')} in view, "
        f"{pending} pending, "
        f"{view.count('given_up')} given up, {len(view.refused)} refused · "
        f"alarms {len(view.alarms)} · r_c {view.r_c:g} m"
    )
    for col in (
        "UAV",
        "phase",
        "mode",
        "armed",
        "battery",
        "position (m)",
        "destination (m)",
        "covered",
        "edges (m)",
        "heard",
        "clock",
    ):
        tab.add_column(col)
    lengths = view.edge_lengths()
    for u in view.uavs:
        s = view.states.get(u)
        if s is None:
            tab.add_row(str(u), "—", "", "", "", "", "", "", "", "never", "")
            continue
        edges = " ".join(
            f"{b if a == u else a}:{d:.0f}{'!' if d > view.r_c else ''}"
            for (a, b), d in sorted(lengths.items())
            if u in (a, b)
        )
        tab.add_row(
            str(u),
            s.phase,
            s.mode,
            "yes" if s.armed else "no",
            f"{100 * s.battery:.0f} %" if s.battery >= 0 else "?",
            f"{s.x:7.1f} {s.y:7.1f}",
            f"{s.dest_x:7.1f} {s.dest_y:7.1f}",
            ",".join(map(str, s.covered)) or "—",
            edges,
            f"{now - view.heard[u]:.1f} s ago",
            f"{s.clock_offset_s:+.3f} s" if s.clock_offset_s is not None else "?",
        )
    return tab


def _console(table: Table) -> Console:
    """A console for ``table``: the terminal's, or one wide enough that nothing is cut.

    Off a terminal (a pipe, a file, a CI log) rich falls back to 80 columns and
    truncates cells with ``…``; there the console takes the table's natural
    width instead, so every position and edge length stays readable.
    """
    console = Console()
    if console.is_terminal:
        return console
    width = Measurement.get(console, console.options.update_width(1000), table).maximum
    return Console(width=max(80, width), soft_wrap=False)


def _listen(
    session: Session,
    view: SwarmView,
    wait_s: float,
    timeline: TopologyTimeline | None = None,
    *,
    early: bool = True,
) -> None:
    """Fold what arrives for ``wait_s`` (``early``: less, once every member has reported)."""
    end = time.time() + wait_s
    while time.time() < end:
        for t, _, msg, _ in session.drain(0.1):
            if msg is not None:
                view.add(t, msg)
                if timeline is not None:
                    timeline.add(msg)
        if early and set(view.members) <= set(view.states) and time.time() > end - wait_s / 2:
            break


def _status(session: Session, args: argparse.Namespace) -> int:
    info = session.info
    view = SwarmView(info.uavs, info.edges, info.r_c)
    if not (math.isfinite(args.interval) and 0.05 <= args.interval <= 3600):
        return _fail("--interval must lie in [0.05, 3600] seconds")
    if args.json:
        return _status_json(session, view, args)
    if args.once:
        _listen(session, view, args.wait)
        table = _status_table(view, time.time())
        _console(table).print(table)
        return 0 if set(view.members) <= set(view.states) else 1
    console = Console()
    if not console.is_terminal:  # a log or a pipe: a whole table every --interval seconds
        try:
            while True:
                _listen(session, view, args.interval, early=False)
                table = _status_table(view, time.time())
                _console(table).print(table)
                sys.stdout.flush()
        except BrokenPipeError:
            return _closed_pipe()
    with Live(_status_table(view, time.time()), console=console, refresh_per_second=4) as live:
        while True:
            for t, _, msg, _ in session.drain(0.25):
                if msg is not None:
                    view.add(t, msg)
            live.update(_status_table(view, time.time()))


def _status_json(session: Session, view: SwarmView, args: argparse.Namespace) -> int:
    """``status --json``: a snapshot line (``--once``) or one every ``--interval`` seconds."""
    from gcs.web.mapinfo import MapInfo

    margin = MapInfo.load(args.swarm).margin_m
    timeline = TopologyTimeline(session.info.edges)

    def line() -> None:
        snap = snapshot(
            view, time.time(), name=session.info.name, margin_m=margin, timeline=timeline
        )
        print(json.dumps(snap, separators=(",", ":")), flush=True)

    try:
        if args.once:
            _listen(session, view, args.wait, timeline)
            line()
            return 0 if set(view.members) <= set(view.states) else 1
        while True:
            _listen(session, view, args.interval, timeline, early=False)
            line()
    except BrokenPipeError:
        return _closed_pipe()


def _closed_pipe() -> int:
    """``… | head -1`` closed stdout: a normal way to stop (no traceback at exit)."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _web(session: Session, args: argparse.Namespace) -> int:
    """``tpmp gcs web``: serve the live map until Ctrl-C or SIGTERM."""
    import asyncio

    try:
        from gcs.web.server import serve_session
    except ImportError:
        return _fail("the web map needs the web extra: pip install 'tpmp[web]'")
    from gcs.web.mapinfo import MapInfo

    mapinfo = MapInfo.load(args.swarm, args.map)

    def ready(url: str) -> None:
        print(f"serving the map of swarm {session.info.name!r} at {url} (Ctrl-C stops)", flush=True)

    def interrupt(*_: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    try:
        asyncio.run(serve_session(session, mapinfo, host=args.host, port=args.port, on_ready=ready))
    except KeyboardInterrupt:
        print("stopped", flush=True)
    return 0


def _routes(session: Session, args: argparse.Namespace) -> int:
    info = session.info
    view = SwarmView(info.uavs, info.edges, info.r_c)
    end = time.time() + 7.0  # routes are republished every 5 s
    while time.time() < end and len(view.routes) < len(info.uavs):
        for t, _, msg, _ in session.drain(0.2):
            if msg is not None:
                view.add(t, msg)
    for u in info.uavs:
        r = view.routes.get(u)
        if r is None:
            print(f"UAV {u}: no routing table heard")
            continue
        print(f"UAV {u} ({info.addresses[u]}):")
        for dst, hop in r.table:
            a, h = info.addresses[dst], info.addresses[hop]
            print(f"  {a:>12} via {h:<12}  (UAV {dst} via UAV {hop})")
    return 0 if len(view.routes) == len(info.uavs) else 1


def _record(session: Session, args: argparse.Namespace) -> int:
    rec = Recorder(args.file)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    end = time.time() + args.duration if args.duration else math.inf
    try:
        while not stop["now"] and time.time() < end:
            for t, key, msg, raw in session.drain(0.2):
                rec.write(t, key, msg, raw)
    except KeyboardInterrupt:
        pass
    finally:
        rec.close()
    print(f"recorded {rec.lines} messages to {args.file}")
    return 0


def _read_doc(path: str) -> dict[str, object]:
    """A TOML or JSON document (by extension), or :class:`GcsError`."""
    try:
        text = Path(path).read_text()
        doc = json.loads(text) if path.endswith(".json") else tomllib.loads(text)
    except OSError as e:
        raise GcsError(f"{path}: cannot read: {e.strerror}") from None
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        raise GcsError(f"{path}: cannot parse: {e}") from None
    if not isinstance(doc, dict):
        raise GcsError(f"{path}: expected a table")
    return doc


def read_topology(path: str) -> list[tuple[int, int]]:
    """The ``edges`` of a topology file."""
    edges = _read_doc(path).get("edges")
    try:
        assert isinstance(edges, list)
        return [(int(a), int(b)) for a, b in edges]
    except (AssertionError, TypeError, ValueError):
        raise GcsError(f"{path}: expected edges = [[a, b], …] of UAV ids") from None


def read_positions(path: str) -> list[tuple[int, float, float]]:
    """The ``positions`` (id -> [x, y]) of a positions file."""
    table = _read_doc(path).get("positions")
    try:
        assert isinstance(table, dict)
        out = [(int(u), float(p[0]), float(p[1])) for u, p in table.items()]
    except (AssertionError, TypeError, ValueError, IndexError):
        raise GcsError(f"{path}: expected [positions] with id = [x, y]") from None
    if not all(math.isfinite(c) for _, x, y in out for c in (x, y)):
        raise GcsError(f"{path}: positions must be finite")
    return sorted(out)


NOTABLE = ("leaving", "recovery_failed", "reconfigure_accepted", "reconfigure_refused")
"""Events that ``leave`` and ``reconfigure`` print while they wait."""


def _await_change(
    session: Session, timeout_s: float, wanted: str, refused: str | None = None
) -> Decision | None:
    """Print the swarm's events until a topology change naming ``wanted`` has switched."""
    deadline = time.time() + timeout_s
    change: Decision | None = None
    while time.time() < deadline:
        for _, _, msg, _ in session.drain(0.2):
            if isinstance(msg, Event) and msg.code in NOTABLE:
                print(f"{msg.code}: {msg.text}", flush=True)
                if refused is not None and msg.code == refused:
                    return None
            if (
                isinstance(msg, Decision)
                and msg.outcome == "topology"
                and wanted in msg.change
                and change is None
            ):
                change = msg
                print(
                    f"decided: {msg.change} ({msg.reason}); topology version {msg.version}, "
                    f"edges {[tuple(e) for e in msg.edges]}",
                    flush=True,
                )
        if change is not None and time.time() >= change.t_switch:
            return change
    print(f"timed out after {timeout_s:g} s")
    return None


def _send(session: Session, msg: Command | Reconfigure) -> None:
    """Publish a command three times: a one-shot put right after opening can be lost."""
    for _ in range(3):
        session.command(msg)
        time.sleep(0.2)


def _leave(session: Session, args: argparse.Namespace) -> int:
    if args.uav not in session.info.uavs:
        return _fail(f"no UAV {args.uav} in swarm {session.info.name!r}")
    t0 = time.time()
    _send(session, Command(cmd="leave", uav=args.uav))
    change = _await_change(session, args.timeout, f"UAV {args.uav} left")
    if change is None:
        return 1
    print(f"recovered {time.time() - t0:.1f} s after the command; UAV {args.uav} flies home")
    return 0


def reconfigure_message(topology: str, method: str, positions: str | None = None) -> Reconfigure:
    """The request ``tpmp gcs reconfigure`` sends: Ẽ' from a file, a fresh request id.

    The id stays within the counters every agent accepts (``MAX_COUNT``, JSON-safe).
    """
    return Reconfigure(
        edges=read_topology(topology),
        method=method,
        positions=read_positions(positions) if positions else [],
        request=random.randrange(1, MAX_COUNT),
    )


def _reconfigure(session: Session, args: argparse.Namespace) -> int:
    msg = reconfigure_message(args.topology, args.method, args.positions)
    t0 = time.time()
    _send(session, msg)
    change = _await_change(session, args.timeout, "reconfiguration", "reconfigure_refused")
    if change is None:
        return 1
    print(f"switched {time.time() - t0:.1f} s after the request")
    return 0


def _command(session: Session, args: argparse.Namespace) -> int:
    _send(session, Command(cmd=args.cmd, uav=args.uav))
    print(f"sent {args.cmd} to {'UAV ' + str(args.uav) if args.uav is not None else 'the swarm'}")
    return 0


_COMMANDS = {
    "target": _target,
    "targets": _targets,
    "status": _status,
    "web": _web,
    "routes": _routes,
    "record": _record,
    "command": _command,
    "leave": _leave,
    "reconfigure": _reconfigure,
}
