"""Swarm configuration: one TOML file, parsed once into frozen dataclasses.

This is the only agent module that reads configuration files. Every key is
checked; a bad one raises :class:`~agent.errors.ConfigError` naming it. Every
default lives in its dataclass field, and :func:`parse` reads it from there.
The swarm as a whole is checked too: the topology must be a tree over the UAVs,
the initial formation must keep it, ids and MAVLink system ids must be unique,
and the formation must lie in the operating area. See ``config/demo.toml``.
"""

from __future__ import annotations

import functools
import logging
import math
import stat
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import shapely
from shapely.geometry import Point as ShapelyPoint
from shapely.geometry import Polygon

from agent.errors import ConfigError
from agent.urls import DEFAULT_BAUD, parse_url
from planner import Point, Topology, TopologyError
from planner.tp3 import Obstacle

__all__ = [
    "MAX_OBSTACLES",
    "MAX_OBSTACLE_R_M",
    "SUMMARY_PERIOD_MAX_S",
    "LinkConfig",
    "Origin",
    "SwarmConfig",
    "Timing",
    "UavConfig",
    "ZenohConfig",
    "default_of",
    "load",
    "parse",
    "parse_zenoh",
    "signing_key",
]

log = logging.getLogger("tpmp.config")

MAX_OBSTACLES = 256
"""At most this many obstacle circles in ``[swarm] obstacles``."""

MAX_OBSTACLE_R_M = 5000.0
"""The largest obstacle radius ``[swarm] obstacles`` accepts, metres."""


@dataclass(frozen=True, slots=True)
class Origin:
    """The geodetic origin of the local ENU frame."""

    lat: float
    """Latitude in degrees."""
    lon: float
    """Longitude in degrees."""
    alt: float = 0.0
    """Altitude above mean sea level in metres (the ground at the origin)."""


@dataclass(frozen=True, slots=True)
class UavConfig:
    """One airframe."""

    id: int
    """The UAV's id in the topology."""
    sysid: int
    """Its autopilot's MAVLink system id."""
    mavlink: str
    """pymavlink connection string, e.g. ``udpin:127.0.0.1:14540``."""
    x: float
    """Initial formation position, metres east of the origin."""
    y: float
    """Initial formation position, metres north of the origin."""
    zenoh_listen: str
    """Zenoh endpoint this agent listens on, e.g. ``tcp/127.0.0.1:7450``."""
    address: str = ""
    """Network address of the airframe, for ``ip route`` lines (default ``10.42.0.<id + 1>``)."""
    reserve: bool = False
    """A reserve airframe: not in the initial Ẽ; it joins with ``tpmp agent --join``."""
    baud: int = DEFAULT_BAUD
    """Baud rate of a serial ``mavlink`` device named without one."""
    signing_key_file: str | None = None
    """This airframe's MAVLink 2 signing key (32 bytes, hex), overriding the swarm's."""

    def __post_init__(self) -> None:
        if not self.address:
            object.__setattr__(self, "address", f"10.42.0.{self.id + 1}")


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """How agents and ground stations meet on Zenoh."""

    mode: str = "peer"
    """``peer`` (agents dial each other: deployment) or ``client`` (every node dials a router)."""
    connect: tuple[str, ...] = ()
    """Routers to connect to; peers also dial each other, clients dial only these."""
    multicast_scouting: bool = False
    """Off by default: explicit endpoints converge fast and do not leak off-host."""
    lease_ms: int = 1000
    """Transport lease: a hung peer is noticed within about this long."""
    config_file: str | None = None
    """A Zenoh JSON5 configuration to start from, if any."""
    keys: str | None = None
    """The swarm's keys folder (``tpmp keys init``): mutual TLS and access control on every link."""
    insecure: bool = False
    """Plain TCP, no authentication, no access control: only on a trusted network (the demo)."""
    verify_name: bool = True
    """With TLS, check that a peer's certificate names the host we connected to."""
    command_window_s: float = 30.0
    """Commands and reconfigurations stamped further than this from our clock are refused."""


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """How each agent treats its autopilot link (section ``[mavlink]``)."""

    startup_timeout_s: float = 120.0
    """Connect (heartbeat, telemetry, GPS fix, EKF) must succeed within this; a cold-booted
    autopilot takes 35-45 s to its fix."""
    progress_s: float = 5.0
    """Start-up progress lines come this often."""
    position_hz: float = 10.0
    """GLOBAL_POSITION_INT rate asked of the autopilot."""
    position_silence_s: float = 0.5
    """No position report for this long counts as a lost link: the swarm holds. The autopilot
    is set to stop following a stopped setpoint stream :data:`SETPOINT_LOSS_MARGIN_S` later."""
    clock_limit_s: float = 0.5
    """The agent refuses to depart when its clock is further than this from the autopilot's
    GPS time (ULMC departs on wall-clock time)."""
    altitude_loss_m: float = 5.0
    """In flight, this far below the flight altitude without a command means the vehicle
    is no longer ours (taken over: ``altitude_loss``)."""
    provision_signing: bool = False
    """Send the signing key to an autopilot that talks unsigned (SETUP_SIGNING)."""
    fence: bool = True
    """Upload the operating area as each autopilot's geofence and enable it."""
    tlog: str | None = None
    """Record the MAVLink traffic to this .tlog file (``tpmp agent --tlog PATH``)."""


SETPOINT_LOSS_MARGIN_S = 0.3
"""GUID_TIMEOUT / COM_OF_LOSS_T is ``position_silence_s`` plus this: the swarm's hold
(the alarm's latency and one tick) starts before the cut-off vehicle stops."""
POSITION_SILENCE_MIN_PERIODS = 3.0
"""``position_silence_s`` spans at least this many position periods (one lost report is no gap)."""
POSITION_SILENCE_MAX_S = 3.0
"""Longest ``position_silence_s``: the heartbeat's own timeout (3 s) sees a longer gap first."""

SUMMARY_PERIOD_MAX_S = 5.0
"""Longest summary period: summaries confirm leaves, bring members back and clear fault holds."""


@dataclass(frozen=True, slots=True)
class Timing:
    """Protocol and flight timing, in seconds unless named otherwise."""

    state_period_s: float = 0.2
    """How often each agent publishes its state."""
    summary_period_s: float = 1.0
    """How often that state goes to every agent (the summary); between, only to Ẽ-neighbours
    and the coordinator. From ``state_period_s`` to :data:`SUMMARY_PERIOD_MAX_S`."""
    setpoint_hz: float = 20.0
    """Rate of position/velocity setpoints to the autopilot."""
    departure_lead_s: float = 0.5
    """A plan departs this long after the coordinator decides it: the decision reaches everyone."""
    retransmit_s: float = 0.25
    """Unanswered requests and open round messages are sent again this often."""
    tp3_timeout_s: float = 30.0
    """A round whose TP3 has not finished by then is aborted."""
    arrival_tolerance_m: float = 3.0
    """A UAV within this of its destination counts as arrived."""
    rest_speed_m_s: float = 0.5
    """Below this speed a UAV counts as standing still (topology changes wait for it)."""
    autopilot_fail_s: float = 6.0
    """An autopilot silent this long, from its last position report, counts as failed: the
    UAV leaves the swarm. The swarm holds from ``[mavlink] position_silence_s`` on."""
    leave_timeout_s: float = 10.0
    """A leaving UAV waits this long for the swarm's recovery decision, then goes anyway."""
    neighbor_timeout_s: float = 1.0
    """A UAV that hears no state from an Ẽ-neighbour for this long holds by itself."""
    fault_clear_s: float = 2.0
    """A hold caused by a fault ends by itself once the fault has been clear this long."""
    depart_timeout_s: float = 600.0
    """After leaving the swarm, the agent waits this long at most for its UAV to land."""
    alone_timeout_s: float = 30.0
    """A UAV of a swarm that hears no peer for this long returns to launch."""
    startup_listen_s: float = 1.0
    """Before launching, an agent listens this long for a swarm that already holds its id."""


@dataclass(frozen=True, slots=True)
class SwarmConfig:
    """A whole swarm: geometry, ranges, topology, airframes, transport."""

    name: str
    """Swarm name; every Zenoh key starts ``tpmp/<name>/``."""
    origin: Origin
    altitude_m: float
    """Flight altitude above the origin, metres."""
    altitude_step_m: float = field(default=0.0, kw_only=True)
    """Vertical separation between altitude layers (UAV i flies in layer i % layers)."""
    layers: int = field(default=1, kw_only=True)
    """Number of altitude layers."""
    r_c: float
    """Communication range, metres: every Ẽ edge stays shorter."""
    r_s: float
    """Sensing range, metres: a target within it is covered."""
    v_max: float
    """Cruise speed of the longest leg, m/s."""
    a_max: float = field(default=2.0, kw_only=True)
    """Acceleration of the common motion profile, m/s²."""
    margin_m: float = field(default=0.0, kw_only=True)
    """TP3 plans with ``r_c - margin_m``: room for tracking and GPS error."""
    sensing_margin_m: float = field(default=1.5, kw_only=True)
    """TP3 covers targets within ``r_s - sensing_margin_m`` (:attr:`r_cover`): a UAV TP3
    places at its target's edge of range, a little off its spot, would not see it."""
    guard_m: float = field(default=1.0, kw_only=True)
    """The safety monitor alarms and holds past ``r_c - guard_m``."""
    battery_leave: float = field(default=0.25, kw_only=True)
    """A UAV leaves the swarm when its battery falls to this fraction (0 disables)."""
    area: tuple[Point, ...]
    """The operating area: a polygon in local metres."""
    obstacles: tuple[Obstacle, ...] = field(default=(), kw_only=True)
    """Circles no UAV may enter, at rest or in flight (local metres, issue 15); the area's
    polygon is the fence."""
    edges: tuple[tuple[int, int], ...]
    """The communication topology Ẽ."""
    uavs: tuple[UavConfig, ...]
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    timing: Timing = field(default_factory=Timing)
    signing_key_file: str | None = None
    """MAVLink 2 signing key (32 bytes, hex) for every link, if set."""
    link: LinkConfig = field(default_factory=LinkConfig)
    """The autopilot link's behaviour (section ``[mavlink]``)."""
    autostart: bool = False
    """Launch as soon as the autopilot is connected, without waiting for ``takeoff``."""
    blend: bool = True
    """Fold a midway target in by blending the running motion into the new plan (issue 15)
    instead of braking the swarm to rest first (the paper's transition: ``false``). Braking
    stays where no blend keeps the limits, and is counted. The safety monitor bounds
    blended edges by both ends' planned halts (``docs/interpretations.md``, "Re-planning
    without stopping", "A hold inside a blend")."""

    @property
    def r_cover(self) -> float:
        """The range TP3 covers targets within: ``r_s - sensing_margin_m``."""
        return self.r_s - self.sensing_margin_m

    @property
    def topology(self) -> Topology:
        """The configured Ẽ as a planner topology (reserve airframes are not in it)."""
        return Topology([u.id for u in self.uavs if not u.reserve], self.edges)

    @property
    def formation(self) -> dict[int, Point]:
        """Initial positions by UAV id: the formation, and each reserve's waiting point."""
        return {u.id: (u.x, u.y) for u in self.uavs}

    def uav(self, uav_id: int) -> UavConfig:
        """The airframe with this id; :class:`ConfigError` if none."""
        for u in self.uavs:
            if u.id == uav_id:
                return u
        raise ConfigError(f"no UAV with id {uav_id} in swarm {self.name!r}")

    def in_area(self, p: Point) -> bool:
        """True if ``p`` lies in the operating area (boundary included)."""
        corners = tuple((float(x), float(y)) for x, y in self.area)
        # (a point intersects a polygon exactly where the polygon covers it)
        return bool(shapely.intersects_xy(_area_shape(corners), float(p[0]), float(p[1])))

    def altitude_of(self, uav_id: int) -> float:
        """Flight altitude of one UAV above the origin: its layer's."""
        index = [u.id for u in self.uavs].index(uav_id)
        return self.altitude_m + self.altitude_step_m * (index % max(1, self.layers))


@functools.lru_cache(maxsize=32)
def _area_shape(corners: tuple[Point, ...]) -> Polygon:
    """The area's polygon, built and prepared once: every received state and decision asks
    whether a point lies in it (a new polygon each time was most of a check's cost)."""
    poly = Polygon(corners)
    shapely.prepare(poly)
    return poly


def default_of(cls: type, name: str) -> Any:
    """The default of field ``name`` of dataclass ``cls``: the one place each default lives.

    Examples
    --------
    >>> default_of(SwarmConfig, "guard_m"), default_of(ZenohConfig, "connect")
    (1.0, ())
    >>> default_of(SwarmConfig, "r_c")
    Traceback (most recent call last):
    ...
    KeyError: 'SwarmConfig.r_c has no default'
    """
    for f in fields(cls):
        if f.name == name:
            if f.default is not MISSING:
                return f.default
            if f.default_factory is not MISSING:
                return f.default_factory()
            break
    raise KeyError(f"{cls.__name__}.{name} has no default")


def _get(
    d: Mapping[str, Any], key: str, where: str, kind: type | tuple[type, ...], default: Any = ...
) -> Any:
    if key not in d:
        if default is ...:
            raise ConfigError(f"{where}.{key}: missing")
        return default
    v = d[key]
    ok = isinstance(v, kind) and not (isinstance(v, bool) and kind in (int, float, (int, float)))
    if not ok:
        raise ConfigError(f"{where}.{key}: expected {getattr(kind, '__name__', kind)}, got {v!r}")
    if isinstance(v, float) and not math.isfinite(v):
        raise ConfigError(f"{where}.{key}: not finite")
    return v


def _num(
    d: Mapping[str, Any], key: str, where: str, default: Any = ..., *, positive: bool = False
) -> float:
    v = float(_get(d, key, where, (int, float), default))
    if positive and v <= 0:
        raise ConfigError(f"{where}.{key}: must be positive, got {v}")
    return v


def _point(v: Any, where: str) -> Point:
    if (
        not isinstance(v, list)
        or len(v) != 2
        or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in v)
        or not all(math.isfinite(c) for c in v)
    ):
        raise ConfigError(f"{where}: expected [x, y] in metres, got {v!r}")
    return (float(v[0]), float(v[1]))


_KNOWN = {
    "swarm": {
        "name",
        "origin",
        "altitude_m",
        "altitude_step_m",
        "layers",
        "r_c",
        "r_s",
        "v_max",
        "a_max",
        "margin_m",
        "sensing_margin_m",
        "guard_m",
        "battery_leave",
        "area",
        "obstacles",
        "edges",
        "signing_key_file",
        "autostart",
        "blend",
    },
    "zenoh": {
        "mode",
        "connect",
        "multicast_scouting",
        "lease_ms",
        "config_file",
        "keys",
        "insecure",
        "verify_name",
        "command_window_s",
    },
    "timing": set(Timing.__dataclass_fields__),
    "uav": {
        "id",
        "sysid",
        "mavlink",
        "x",
        "y",
        "zenoh_listen",
        "address",
        "reserve",
        "baud",
        "signing_key_file",
    },
    "mavlink": set(LinkConfig.__dataclass_fields__),
}


def _unknown(d: Mapping[str, Any], section: str, where: str) -> None:
    extra = sorted(set(d) - _KNOWN[section])
    if extra:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(extra)}")


def parse(data: Mapping[str, Any], *, base_dir: Path | None = None) -> SwarmConfig:
    """Build and check a :class:`SwarmConfig` from decoded TOML."""
    extra = sorted(set(data) - {"swarm", "zenoh", "timing", "uav", "mavlink"})
    if extra:
        raise ConfigError(f"unknown section(s) {', '.join(extra)}")
    s = _get(data, "swarm", "config", dict)
    _unknown(s, "swarm", "swarm")
    name = _get(s, "name", "swarm", str)
    o = _get(s, "origin", "swarm", dict)
    origin = Origin(
        _num(o, "lat", "swarm.origin"),
        _num(o, "lon", "swarm.origin"),
        _num(o, "alt", "swarm.origin", default_of(Origin, "alt")),
    )
    if not (-90 <= origin.lat <= 90 and -180 <= origin.lon <= 180):
        raise ConfigError("swarm.origin: latitude or longitude out of range")
    r_c = _num(s, "r_c", "swarm", positive=True)
    r_s = _num(s, "r_s", "swarm", positive=True)
    margin = _num(s, "margin_m", "swarm", default_of(SwarmConfig, "margin_m"))
    guard = _num(s, "guard_m", "swarm", default_of(SwarmConfig, "guard_m"))
    if not 0 <= margin < r_c or not 0 <= guard < r_c:
        raise ConfigError("swarm.margin_m and swarm.guard_m must lie in [0, r_c)")
    sensing = _num(s, "sensing_margin_m", "swarm", default_of(SwarmConfig, "sensing_margin_m"))
    if not 0 <= sensing < r_s:
        raise ConfigError("swarm.sensing_margin_m must lie in [0, r_s)")
    battery_leave = _num(s, "battery_leave", "swarm", default_of(SwarmConfig, "battery_leave"))
    if not 0 <= battery_leave < 1:
        raise ConfigError("swarm.battery_leave: a fraction in [0, 1)")
    area_raw = _get(s, "area", "swarm", list)
    area = tuple(_point(p, f"swarm.area[{i}]") for i, p in enumerate(area_raw))
    if len(area) < 3 or not Polygon(area).is_valid or Polygon(area).area <= 0:
        raise ConfigError("swarm.area: need a simple polygon of at least 3 corners")
    edges = []
    for i, e in enumerate(_get(s, "edges", "swarm", list)):
        if not (
            isinstance(e, list)
            and len(e) == 2
            and all(isinstance(x, int) and not isinstance(x, bool) for x in e)
        ):
            raise ConfigError(f"swarm.edges[{i}]: expected [id, id], got {e!r}")
        edges.append((e[0], e[1]))
    key_file = _path(s, "signing_key_file", "swarm", base_dir)

    t = _get(data, "timing", "config", dict, {})
    _unknown(t, "timing", "timing")
    timing = Timing(**{k: _num(t, k, "timing", default_of(Timing, k), positive=True) for k in t})
    if not timing.state_period_s <= timing.summary_period_s <= SUMMARY_PERIOD_MAX_S:
        raise ConfigError(
            f"timing.summary_period_s: expected {timing.state_period_s:g} (state_period_s) "
            f"to {SUMMARY_PERIOD_MAX_S:g} s, got {timing.summary_period_s:g}"
        )

    link = _link(_get(data, "mavlink", "config", dict, {}))
    if timing.autopilot_fail_s <= link.position_silence_s:
        raise ConfigError(
            f"timing.autopilot_fail_s ({timing.autopilot_fail_s:g} s) must exceed "
            f"mavlink.position_silence_s ({link.position_silence_s:g} s): a gap is seen "
            "before it is called a failure"
        )
    uavs = []
    for i, u in enumerate(_get(data, "uav", "config", list)):
        where = f"uav[{i}]"
        if not isinstance(u, dict):
            raise ConfigError(f"{where}: expected a table")
        _unknown(u, "uav", where)
        uid = _get(u, "id", where, int)
        baud = _get(u, "baud", where, int, DEFAULT_BAUD)
        try:
            parse_url(_get(u, "mavlink", where, str), baud=baud)
        except ValueError as e:
            raise ConfigError(f"{where}.mavlink: {e}") from None
        uavs.append(
            UavConfig(
                id=uid,
                sysid=_get(u, "sysid", where, int),
                mavlink=_get(u, "mavlink", where, str),
                x=_num(u, "x", where),
                y=_num(u, "y", where),
                zenoh_listen=_get(u, "zenoh_listen", where, str),
                address=_get(u, "address", where, str, default_of(UavConfig, "address")),
                reserve=_get(u, "reserve", where, bool, default_of(UavConfig, "reserve")),
                baud=baud,
                signing_key_file=_path(u, "signing_key_file", where, base_dir),
            )
        )
    if not uavs:
        raise ConfigError("uav: the swarm has no UAVs")
    zcfg = parse_zenoh(
        _get(data, "zenoh", "config", dict, {}),
        [u.zenoh_listen for u in uavs],
        base_dir=base_dir,
    )
    for key in ("id", "sysid", "zenoh_listen", "mavlink"):
        values = [getattr(u, key) for u in uavs]
        dups = sorted({v for v in values if values.count(v) > 1}, key=str)
        if dups:
            raise ConfigError(f"uav: duplicate {key} {dups}")
    if any(not 1 <= u.sysid <= 255 for u in uavs):
        raise ConfigError("uav: sysid must lie in 1..255")

    cfg = SwarmConfig(
        name=name,
        origin=origin,
        altitude_m=_num(s, "altitude_m", "swarm", positive=True),
        altitude_step_m=_num(
            s, "altitude_step_m", "swarm", default_of(SwarmConfig, "altitude_step_m")
        ),
        layers=int(_num(s, "layers", "swarm", default_of(SwarmConfig, "layers"), positive=True)),
        r_c=r_c,
        r_s=r_s,
        v_max=_num(s, "v_max", "swarm", positive=True),
        a_max=_num(s, "a_max", "swarm", default_of(SwarmConfig, "a_max"), positive=True),
        margin_m=margin,
        sensing_margin_m=sensing,
        guard_m=guard,
        battery_leave=battery_leave,
        area=area,
        obstacles=_obstacles(s, area),
        edges=tuple(edges),
        uavs=tuple(uavs),
        zenoh=zcfg,
        timing=timing,
        signing_key_file=key_file,
        link=link,
        autostart=_get(s, "autostart", "swarm", bool, default_of(SwarmConfig, "autostart")),
        blend=_get(s, "blend", "swarm", bool, default_of(SwarmConfig, "blend")),
    )
    try:
        topo = cfg.topology
    except TopologyError as e:
        raise ConfigError(f"swarm.edges: {e}") from None
    if not topo.ids:
        raise ConfigError("uav: every UAV is a reserve; the swarm needs members")
    bad = topo.violations(cfg.formation, r_c)
    if bad:
        a, b, d = bad[0]
        raise ConfigError(
            f"uav: the initial formation breaks edge ({a}, {b}): {d:.1f} m > r_c = {r_c:g} m"
        )
    outside = [u.id for u in uavs if not cfg.in_area((u.x, u.y))]
    if outside:
        raise ConfigError(f"uav: formation positions of {outside} lie outside swarm.area")
    for u in uavs:
        for k, ob in enumerate(cfg.obstacles):
            if math.dist((u.x, u.y), (ob.x, ob.y)) < ob.r:
                raise ConfigError(
                    f"uav: UAV {u.id} starts at ({u.x:g}, {u.y:g}), inside swarm.obstacles[{k}]"
                )
    return cfg


def _obstacles(s: Mapping[str, Any], area: Sequence[Point]) -> tuple[Obstacle, ...]:
    """``[swarm] obstacles``: bounded circles ``{ x, y, r }`` whose centres lie in the area."""
    raw = _get(s, "obstacles", "swarm", list, [])
    if len(raw) > MAX_OBSTACLES:
        raise ConfigError(f"swarm.obstacles: at most {MAX_OBSTACLES} circles, got {len(raw)}")
    poly = Polygon(area)
    out = []
    for i, o in enumerate(raw):
        where = f"swarm.obstacles[{i}]"
        if not isinstance(o, dict):
            raise ConfigError(f"{where}: expected {{ x = .., y = .., r = .. }}, got {o!r}")
        extra = sorted(set(o) - {"x", "y", "r"})
        if extra:
            raise ConfigError(f"{where}: unknown key(s) {', '.join(extra)}")
        x, y, r = _num(o, "x", where), _num(o, "y", where), _num(o, "r", where, positive=True)
        if r > MAX_OBSTACLE_R_M:
            raise ConfigError(f"{where}.r: at most {MAX_OBSTACLE_R_M:g} m, got {r:g}")
        if not poly.covers(ShapelyPoint(x, y)):
            raise ConfigError(f"{where}: centre ({x:g}, {y:g}) lies outside swarm.area")
        out.append(Obstacle(x, y, r))
    return tuple(out)


def _path(d: Mapping[str, Any], key: str, where: str, base_dir: Path | None) -> str | None:
    """An optional file name, relative to the configuration file's folder."""
    v: str | None = _get(d, key, where, str, None)
    if v is not None and not v:
        raise ConfigError(f"{where}.{key}: empty file name")
    if v is not None and base_dir is not None and not Path(v).is_absolute():
        v = str(base_dir / v)
    return v


def signing_key(cfg: SwarmConfig, uav_id: int) -> bytes | None:
    """The MAVLink 2 signing key of UAV ``uav_id``'s link: its own, else the swarm's, else None.

    Read and checked when that UAV's agent starts, not in :func:`parse`: an airframe
    holds only its own key file, while every node loads the whole swarm file. A file
    that is missing, unreadable or not 64 hex digits is a :class:`ConfigError` naming
    the key; one that others than its owner may read or write gets a warning (the
    agent goes on: the operator may have reasons, but should know).
    """
    uav = cfg.uav(uav_id)
    index = cfg.uavs.index(uav)
    where, name = (
        (f"uav[{index}].signing_key_file", uav.signing_key_file)
        if uav.signing_key_file is not None
        else ("swarm.signing_key_file", cfg.signing_key_file)
    )
    if name is None:
        return None
    p = Path(name)
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="ascii", errors="strict")
    except OSError as e:
        raise ConfigError(f"{where}: cannot read {p}: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{where}: {p} is not 64 hex digits (a 32-byte key)") from None
    digits = text.strip()
    if len(digits) != 64:
        raise ConfigError(
            f"{where}: {p} holds {len(digits)} characters, not 64 hex digits (a 32-byte key)"
        )
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise ConfigError(f"{where}: {p} is not 64 hex digits (a 32-byte key)") from None
    if mode & (stat.S_IROTH | stat.S_IWOTH):
        log.warning(
            "%s: %s is readable or writable by every user (mode %o): chmod 600 it",
            where,
            p,
            stat.S_IMODE(mode),
        )
    return key


def _link(m: Mapping[str, Any]) -> LinkConfig:
    _unknown(m, "mavlink", "mavlink")
    d = LinkConfig()
    tlog = _get(m, "tlog", "mavlink", str, d.tlog)
    link = LinkConfig(
        **{
            k: _num(m, k, "mavlink", getattr(d, k), positive=True)
            for k in ("startup_timeout_s", "progress_s", "position_hz", "clock_limit_s")
        },
        altitude_loss_m=_num(m, "altitude_loss_m", "mavlink", d.altitude_loss_m, positive=True),
        provision_signing=_get(m, "provision_signing", "mavlink", bool, d.provision_signing),
        fence=_get(m, "fence", "mavlink", bool, d.fence),
        tlog=tlog,
    )
    if link.position_hz > 50:
        raise ConfigError("mavlink.position_hz: at most 50 Hz")
    silence = _num(m, "position_silence_s", "mavlink", d.position_silence_s, positive=True)
    shortest = POSITION_SILENCE_MIN_PERIODS / link.position_hz
    if not shortest <= silence <= POSITION_SILENCE_MAX_S:
        raise ConfigError(
            f"mavlink.position_silence_s: {silence:g} s is outside [{shortest:g}, "
            f"{POSITION_SILENCE_MAX_S:g}] s ({POSITION_SILENCE_MIN_PERIODS:g} position periods "
            "at position_hz up to the heartbeat timeout)"
        )
    return replace(link, position_silence_s=silence)


def parse_zenoh(
    z: Mapping[str, Any], listen: Sequence[str], *, base_dir: Path | None = None
) -> ZenohConfig:
    """Build and check the ``[zenoh]`` section; ``listen``: the UAVs' endpoints.

    The ground station reads its transport settings through this too.
    """
    _unknown(z, "zenoh", "zenoh")
    d = ZenohConfig()
    mode = _get(z, "mode", "zenoh", str, d.mode)
    if mode not in ("peer", "client"):
        raise ConfigError(f"zenoh.mode: expected 'peer' or 'client', got {mode!r}")
    connect = _get(z, "connect", "zenoh", list, list(d.connect))
    if not all(isinstance(c, str) for c in connect):
        raise ConfigError("zenoh.connect: expected a list of endpoint strings")
    if mode == "client" and not connect:
        raise ConfigError(
            "zenoh.connect: mode = 'client' dials only routers: list one (`tpmp router`)"
        )
    keys_dir = _get(z, "keys", "zenoh", str, d.keys)
    if keys_dir is not None and base_dir is not None and not Path(keys_dir).is_absolute():
        keys_dir = str(base_dir / keys_dir)
    zcfg = ZenohConfig(
        mode=mode,
        connect=tuple(connect),
        multicast_scouting=_get(z, "multicast_scouting", "zenoh", bool, d.multicast_scouting),
        lease_ms=int(_num(z, "lease_ms", "zenoh", d.lease_ms, positive=True)),
        config_file=_get(z, "config_file", "zenoh", str, d.config_file),
        keys=keys_dir,
        insecure=_get(z, "insecure", "zenoh", bool, d.insecure),
        verify_name=_get(z, "verify_name", "zenoh", bool, d.verify_name),
        command_window_s=_num(z, "command_window_s", "zenoh", d.command_window_s, positive=True),
    )
    _check_transport(zcfg, listen)
    return zcfg


_SECURE_PROTOCOLS = ("tls/", "quic/")


def _check_transport(z: ZenohConfig, listen: Sequence[str]) -> None:
    """Secure by default: TLS keys and TLS endpoints, unless the file says ``insecure = true``."""
    if z.insecure:
        if z.keys is not None:
            raise ConfigError("zenoh: keys and insecure = true contradict each other; pick one")
        return
    if z.keys is None:
        raise ConfigError(
            "zenoh: no keys for mutual TLS; create them with `tpmp keys init --swarm FILE "
            '--out DIR` and set [zenoh] keys = "DIR" (endpoints tls/HOST:PORT), or set '
            "[zenoh] insecure = true for plain TCP on a trusted network"
        )
    if z.mode == "client":
        # Behind a router every sample arrives on the router's link: the access rules (which
        # name each link's certificate) would see the router, never the UAV that sent it.
        raise ConfigError(
            "zenoh.mode: 'client' with keys is not supported: behind a router the access "
            "rules would see the router's certificate, not each UAV's; a secured swarm runs "
            "mode = 'peer' (or set insecure = true for a router on a trusted network)"
        )
    for where, ep in [
        *((f"uav[{i}].zenoh_listen", ep) for i, ep in enumerate(listen)),
        *((f"zenoh.connect[{i}]", c) for i, c in enumerate(z.connect)),
    ]:
        if not ep.startswith(_SECURE_PROTOCOLS):
            raise ConfigError(
                f"{where}: {ep!r} is not TLS; with [zenoh] keys use tls/HOST:PORT "
                "(or set [zenoh] insecure = true)"
            )


def _override(data: dict[str, Any], assignment: str) -> None:
    key, sep, raw = assignment.partition("=")
    if not sep or not key:
        raise ConfigError(f"--set {assignment!r}: expected key=value")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    node: Any = data
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {key}: {p} is not a table")
    node[parts[-1]] = value


def load(path: str | Path, overrides: Sequence[str] = ()) -> SwarmConfig:
    """Read, override (``key=value``, TOML values) and check a swarm configuration file."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as e:
        raise ConfigError(f"{p}: cannot read: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    for o in overrides:
        _override(data, o)
    try:
        return parse(data, base_dir=p.parent)
    except ConfigError as e:
        raise ConfigError(f"{p}: {e}") from None
