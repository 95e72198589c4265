"""Wire messages of a tpmp swarm: versioned, validated msgspec structs (``docs/protocol.md``).

Every message is a frozen struct tagged by ``type`` and carrying ``v``, the
schema version. :func:`decode` validates a payload (JSON) and raises
:class:`~agent.errors.RemoteProtocolError` on anything malformed, from the
wrong version to NaN coordinates or a latitude past the pole; :func:`encode`
is its inverse. Building a message with a value it cannot carry (``x = inf``)
raises :class:`MessageError`, a :class:`~agent.errors.LocalProtocolError`,
and :func:`encode` checks that what it produced decodes, so an agent never
puts a message its peers must refuse.

What a message may carry in one particular swarm (positions near its
operating area, its UAV ids, speeds it can fly, bounded lists) is not the
schema's business: :class:`Bounds`, built once from the swarm configuration,
checks every received message against it (:meth:`Bounds.check`).

Positions are local ENU metres (x east, y north) from the swarm's origin;
times are seconds of the swarm clock (UNIX time, which airframes keep in step
through GPS or NTP).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import msgspec

from agent.errors import LocalProtocolError, RemoteProtocolError

if TYPE_CHECKING:
    from agent.config import SwarmConfig

__all__ = [
    "VERSION",
    "Alarm",
    "Bounds",
    "Command",
    "Decision",
    "Event",
    "HelpReply",
    "HelpRequest",
    "InView",
    "JoinRequest",
    "Leaving",
    "Message",
    "MessageError",
    "Reconfigure",
    "RoundStart",
    "Routes",
    "Stage",
    "State",
    "SubmitReply",
    "TargetStatus",
    "TargetSubmit",
    "Tp3Done",
    "decode",
    "encode",
]

VERSION = 1
"""Schema version; a message with another ``v`` is refused."""

XY = tuple[int, float, float]
"""An id and a position: ``[id, x, y]`` on the wire."""


class MessageError(LocalProtocolError, ValueError):
    """A message was built with a value it cannot carry; the text names the field.

    A :class:`ValueError` too, so that :func:`decode` turns the same check on
    a received payload into a :class:`~agent.errors.RemoteProtocolError`.
    """


def _finite(msg: object, **values: float | None) -> None:
    for name, v in values.items():
        if v is None:
            continue
        try:
            ok = math.isfinite(v)
        except TypeError:
            raise MessageError(f"{type(msg).__name__}.{name}: not a number: {v!r}") from None
        if not ok:
            raise MessageError(f"{type(msg).__name__}.{name}: non-finite number {v!r}")


def _finite_xy(msg: object, name: str, items: list[XY]) -> None:
    for i, (_, x, y) in enumerate(items):
        try:
            ok = math.isfinite(x) and math.isfinite(y)
        except TypeError:
            ok = False
        if not ok:  # name the field only when it is wrong: lists can be long
            _finite(msg, **{f"{name}[{i}].x": x, f"{name}[{i}].y": y})


class _Msg(msgspec.Struct, frozen=True, tag_field="type", kw_only=True):
    v: int = VERSION

    def __post_init__(self) -> None:
        if self.v != VERSION:
            raise MessageError(f"unsupported schema version {self.v} (this agent speaks {VERSION})")


class State(_Msg, tag="state", frozen=True):
    """A UAV's periodic state: what the ground station shows and neighbours check."""

    uav: int
    t: float
    phase: str
    mode: str = ""
    armed: bool = False
    battery: float = -1.0
    x: float = 0.0
    y: float = 0.0
    alt: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    dest_x: float = 0.0
    dest_y: float = 0.0
    epoch: int = 0
    version: int = 0
    """The topology version this UAV flies under (0: the configured Ẽ)."""
    covered: list[int] = []
    link_ok: bool = True
    coordinator: bool = False
    backs: int = -1
    """The coordinator this UAV backs for the recovery from its topology ``version`` (-1: none);
    a coordinator decides a recovery only with a majority of Ẽ backing it."""
    clock_offset_s: float | None = None
    """The autopilot's GPS time minus this computer's clock (None: not measured yet)."""
    halt_t: float | None = None
    """When this UAV's hold began halting its blended motion (``planner.blend.Halt.t_brake``,
    this computer's clock); None while it flies no halt. The neighbours' safety monitors
    predict its halt from it (issue 15)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        f = math.isfinite
        try:  # the common case in one expression: every agent decodes K states a second
            ok = (
                f(self.t) and f(self.battery) and f(self.x) and f(self.y) and f(self.alt)
                and f(self.vx) and f(self.vy) and f(self.dest_x) and f(self.dest_y)
                and (self.clock_offset_s is None or f(self.clock_offset_s))
                and (self.halt_t is None or f(self.halt_t))
            )  # fmt: skip
        except TypeError:
            ok = False
        if ok:
            return
        _finite(self, t=self.t, battery=self.battery, x=self.x, y=self.y, alt=self.alt)
        _finite(self, clock_offset_s=self.clock_offset_s, halt_t=self.halt_t)
        _finite(self, vx=self.vx, vy=self.vy)
        _finite(self, dest_x=self.dest_x, dest_y=self.dest_y)


class TargetSubmit(_Msg, tag="submit", frozen=True):
    """A target for the swarm, in local metres or in degrees (not both)."""

    target_id: int | None = None
    x: float | None = None
    y: float | None = None
    lat: float | None = None
    lon: float | None = None
    source: str = "gcs"

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, x=self.x, y=self.y, lat=self.lat, lon=self.lon)
        if self.lat is not None and not -90.0 <= self.lat <= 90.0:
            raise MessageError(f"TargetSubmit.lat: {self.lat!r} is not a latitude (-90..90)")
        if self.lon is not None and not -180.0 <= self.lon <= 180.0:
            raise MessageError(f"TargetSubmit.lon: {self.lon!r} is not a longitude (-180..180)")
        local = self.x is not None and self.y is not None
        geo = self.lat is not None and self.lon is not None
        if local == geo:
            raise MessageError("give either x and y, or lat and lon")


class SubmitReply(_Msg, tag="submit_reply", frozen=True):
    """The coordinator's answer to a submission."""

    accepted: bool
    target_id: int | None = None
    seq: int | None = None
    reason: str = ""


class TargetStatus(_Msg, tag="target", frozen=True):
    """A target's life: accepted, covered (by whom, when), given up or refused (why)."""

    target_id: int | None
    status: Literal["accepted", "covered", "given_up", "refused", "waiting"]
    t: float
    x: float = 0.0
    y: float = 0.0
    by: int | None = None
    reason: str = ""

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, t=self.t, x=self.x, y=self.y)


class RoundStart(_Msg, tag="round", frozen=True):
    """The coordinator opens planning round ``r`` for one target, its KMA root elected.

    Self-contained: the base destinations, the targets that appeared before it
    and the running plan's targets are all here, so every UAV plans from the
    same state even if it missed earlier traffic. Every KMA bid is a function
    of exactly these fields and Ẽ, so the coordinator computes them all and
    names the winner, ``root``, which starts TP3 on receipt.
    """

    r: int
    after: int
    """The decided round this one builds on; a UAV that has not applied it yet waits."""
    kind: Literal["start", "midway"]
    target_id: int
    tx: float
    ty: float
    base: list[XY]
    existing: list[XY]
    root: int
    """The KMA winner (paper §4.2): the smallest (disturbed, distance, id) bid over ``base``."""
    plan_targets: list[XY] = []
    version: int = 0
    """The topology version the round plans under."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, tx=self.tx, ty=self.ty)
        _finite_xy(self, "base", self.base)
        _finite_xy(self, "existing", self.existing)
        _finite_xy(self, "plan_targets", self.plan_targets)


class HelpRequest(_Msg, tag="help", frozen=True):
    """TPUB: ``src`` asks its bottleneck ``dst`` to approach ``(aim_x, aim_y)``.

    Carries the asker's current destination, which ``dst`` needs for its
    neighbour circle.
    """

    r: int
    req: int
    src: int
    dst: int
    aim_x: float
    aim_y: float
    src_x: float
    src_y: float

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, aim_x=self.aim_x, aim_y=self.aim_y, src_x=self.src_x, src_y=self.src_y)


class HelpReply(_Msg, tag="help_reply", frozen=True):
    """TPUB: ``src`` answers request ``req`` with its destination and whether anything changed.

    ``dests`` carries the destinations of ``src`` and of every UAV below it
    (away from the root) that took part in this round's TP3, as they stand
    now: up the tree they add up to every destination TP3 changed, which the
    root reports in :class:`Tp3Done`.
    """

    r: int
    req: int
    src: int
    dst: int
    x: float
    y: float
    progressed: bool
    dests: list[XY] = []

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, x=self.x, y=self.y)
        _finite_xy(self, "dests", self.dests)


class Tp3Done(_Msg, tag="tp3_done", frozen=True):
    """The root of round ``r`` covers the target (``ok``) or gave up (``reason``).

    With ``ok``, ``dests`` lists every UAV's destination after TP3 once (the
    round's base, updated with what the help replies brought up): all the
    coordinator needs to compute every ULMC bid itself (Alg. 3).
    """

    r: int
    root: int
    ok: bool
    steps: int = 0
    reason: str = ""
    dests: list[XY] = []

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite_xy(self, "dests", self.dests)


MAX_STAGES = 8
"""Most earlier courses a decision's blend may carry (``Decision.blend_from``)."""


class Stage(msgspec.Struct, frozen=True, kw_only=True):
    """One course of the motion a decision blends from (``Decision.blend_from``).

    The course flies ``starts`` → ``dests`` on the common profile of
    ``t_move`` departing at ``t_dep`` with start speed ``v0``; when
    ``blend_s`` is set, it took over from the stages before it by a blend over
    ``[t_dep, t_dep + blend_s]`` (:class:`planner.blend.Blend`).
    """

    t_dep: float
    t_move: float
    v0: float = 0.0
    blend_s: float = 0.0
    starts: list[XY] = []
    dests: list[XY] = []

    def __post_init__(self) -> None:
        _finite(self, t_dep=self.t_dep, t_move=self.t_move, v0=self.v0, blend_s=self.blend_s)
        _finite_xy(self, "starts", self.starts)
        _finite_xy(self, "dests", self.dests)


class Decision(_Msg, tag="decision", frozen=True):
    """The coordinator closes round ``r``.

    ``committed``: fly ``starts`` → ``dests`` departing at ``t_dep`` over the
    common profile of ``t_move`` (after the running plan has braked to rest
    from ``t_brake``, if that is set). ``deferred``: the midway target waits.
    ``given_up`` / ``aborted``: nothing changes, ``reason`` says why.
    ``topology``: Ẽ changes (``change`` says why: a UAV failed, left or joined,
    or a reconfiguration); the move ``starts`` → ``dests`` keeps the old edges
    among the remaining UAVs, and the new topology (``members``, ``edges``)
    holds from ``t_switch`` on. In every case ``dests``, ``plan_targets``,
    ``waiting`` and the topology are the swarm's state after the round.
    """

    r: int
    outcome: Literal["committed", "deferred", "given_up", "aborted", "topology"]
    target_id: int
    t_dep: float = 0.0
    t_move: float = 0.0
    t_brake: float = 0.0
    """When non-zero, the plan this one replaces brakes to rest from this time, then it departs."""
    starts: list[XY] = []
    dests: list[XY] = []
    plan_targets: list[XY] = []
    waiting: list[XY] = []
    reason: str = ""
    version: int = 0
    """Topology version after this decision; 0 is the configured Ẽ (then ``members`` is empty)."""
    members: list[int] = []
    edges: list[tuple[int, int]] = []
    t_switch: float = 0.0
    """When the topology of ``version`` takes over from the previous one."""
    change: str = ""
    v0: float = 0.0
    """Start speed (m/s) of the plan's profile: a flying start, hidden by the blend."""
    blend_s: float = 0.0
    """When non-zero, the plan takes over from the running motion (``blend_from``) without
    stopping: a blend over ``[t_dep, t_dep + blend_s]`` (:mod:`planner.blend`)."""
    blend_from: list[Stage] = []
    """The running motion the plan blends from, oldest course first (empty: no blend)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, t_dep=self.t_dep, t_move=self.t_move, v0=self.v0, blend_s=self.blend_s)
        _finite(self, t_brake=self.t_brake, t_switch=self.t_switch)
        if self.version > 0 and not self.members:
            raise MessageError("a topology version without members")
        _finite_xy(self, "starts", self.starts)
        _finite_xy(self, "dests", self.dests)
        _finite_xy(self, "plan_targets", self.plan_targets)
        _finite_xy(self, "waiting", self.waiting)


class Command(_Msg, tag="command", frozen=True):
    """A ground-station command to the whole swarm, or to one UAV."""

    cmd: Literal["hold", "resume", "land", "rtl", "leave", "takeoff"]
    uav: int | None = None
    t: float = 0.0
    """When the ground station stamped it (swarm clock); agents refuse stale ones."""
    nonce: str = ""
    """Random, once per command: agents refuse repeats (``agent.replay``)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self.t)
        if self.cmd == "leave" and self.uav is None:
            raise MessageError("leave needs the UAV's id")


class Reconfigure(_Msg, tag="reconfigure", frozen=True):
    """A ground-station request to switch to a new topology Ẽ' (paper §5.2).

    ``positions``, if given, are where the UAVs go under Ẽ' after the switch.
    """

    edges: list[tuple[int, int]]
    method: Literal["shrink", "solver"] = "shrink"
    positions: list[XY] = []
    request: int = 0
    """Chosen by the sender; repeats of one request are carried out once."""
    t: float = 0.0
    """When the ground station stamped it (swarm clock); agents refuse stale ones."""
    nonce: str = ""
    """Random, once per request: agents refuse repeats (``agent.replay``)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, t=self.t)
        _finite_xy(self, "positions", self.positions)


class Leaving(_Msg, tag="leaving", frozen=True):
    """A UAV leaves the swarm (§5.1): its last position and its Ẽ-neighbours' ids and addresses.

    ``reason`` is ``commanded`` (``tpmp gcs leave``), ``battery`` or
    ``autopilot`` (the autopilot is lost: the UAV cannot follow plans); or the
    vehicle was taken from the agent: ``operator`` (a mode change it did not
    make), ``failsafe`` (the autopilot's own), ``disarmed``, ``altitude_loss``.
    """

    t: float
    uav: int
    x: float
    y: float
    reason: Literal[
        "commanded", "battery", "autopilot", "operator", "failsafe", "disarmed", "altitude_loss"
    ]
    neighbours: list[tuple[int, str]] = []

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, t=self.t, x=self.x, y=self.y)


class JoinRequest(_Msg, tag="join", frozen=True):
    """A UAV outside Ẽ, at rest at ``(x, y)``, asks to join as a leaf (§5)."""

    t: float
    uav: int
    x: float
    y: float

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, t=self.t, x=self.x, y=self.y)


class Event(_Msg, tag="event", frozen=True):
    """Something the ground station should see: a refusal, a fault, a decision."""

    t: float
    code: str
    text: str
    uav: int | None = None
    level: Literal["info", "warning", "error"] = "info"


class Alarm(_Msg, tag="alarm", frozen=True):
    """A safety alarm: an edge past the guard band, a lost neighbour or autopilot, a failsafe."""

    t: float
    uav: int
    kind: Literal[
        "edge",
        "neighbour_lost",
        "link_lost",
        "neighbour_silent",
        "bad_plan",
        "taken_over",
    ]
    peer: int | None = None
    length: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, t=self.t, length=self.length)


class InView(_Msg, tag="in_view", frozen=True):
    """UAV ``uav`` first had target ``target_id`` within sensing range at ``t``, at ``(x, y)``.

    Coverage as it happens (issue 15), besides the coordinator's phase-end
    ``covered``: each UAV reports a target at most once, under its own key.
    """

    target_id: int
    uav: int
    t: float
    x: float
    y: float

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self, t=self.t, x=self.x, y=self.y)


class Routes(_Msg, tag="routes", frozen=True):
    """A UAV's static routing table over Ẽ: ``[destination, next hop]`` pairs."""

    uav: int
    table: list[tuple[int, int]]
    version: int = 0


Message = (
    State
    | TargetSubmit
    | SubmitReply
    | TargetStatus
    | RoundStart
    | HelpRequest
    | HelpReply
    | Tp3Done
    | Decision
    | Command
    | Event
    | Alarm
    | Routes
    | Reconfigure
    | Leaving
    | JoinRequest
    | InView
)
"""Any wire message."""

_decoder = msgspec.json.Decoder(Message)


def _enc_hook(obj: object) -> object:
    item = getattr(obj, "item", None)  # numpy scalars
    if callable(item):
        return item()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


_encoder = msgspec.json.Encoder(enc_hook=_enc_hook)
MAX_BYTES = 1 << 20
"""Payloads above this size are refused unread."""


def decode(payload: bytes | bytearray | memoryview | str) -> Message:
    """Validate and decode one payload; raises :class:`RemoteProtocolError` with the reason.

    Examples
    --------
    >>> decode(b'{"type":"tp3_done","r":3,"root":7,"ok":true}')
    Tp3Done(r=3, root=7, ok=True, steps=0, reason='', dests=[], v=1)
    >>> decode(b'{"type":"tp3_done","r":3,"ok":true}')
    Traceback (most recent call last):
    ...
    agent.errors.RemoteProtocolError: bad message: Object missing required field `root`
    """
    data = payload.encode() if isinstance(payload, str) else bytes(payload)
    if len(data) > MAX_BYTES:
        raise RemoteProtocolError(f"bad message: {len(data)} bytes is over the limit")
    try:
        return _decoder.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise RemoteProtocolError(f"bad message: {e}") from None


def encode(msg: Message) -> bytes:
    """Encode one message as JSON; :class:`MessageError` if a peer could not decode it.

    The constructors already refuse non-finite numbers; this also catches a
    field of the wrong type (msgspec does not check types on construction),
    so nothing leaves an agent that its peers must refuse.

    Examples
    --------
    >>> encode(Tp3Done(r=3, root=7, ok=True))
    b'{"type":"tp3_done","r":3,"root":7,"ok":true,"steps":0,"reason":"","dests":[],"v":1}'
    >>> encode(Tp3Done(r=3, root="seven", ok=True))
    Traceback (most recent call last):
    ...
    agent.messages.MessageError: cannot send Tp3Done: Expected `int`, got `str` - at `$.root`
    """
    try:
        data = _encoder.encode(msg)
        _decoder.decode(data)
    except (msgspec.EncodeError, msgspec.ValidationError, NotImplementedError, TypeError) as e:
        raise MessageError(f"cannot send {type(msg).__name__}: {e}") from None
    return data


# -- bounds: what one swarm's messages may carry --------------------------------------------

BOUNDS_MARGIN_M = 1000.0
"""Positions may lie this far outside the operating area's bounding box (fly-aways, homes)."""

WIND_MARGIN_M_S = 10.0
"""Reported speeds may exceed 3 × ``v_max`` by this much (ground speed in a strong wind)."""

MAX_TARGETS = 4096
"""Longest list of targets a message may carry (plan, waiting, covered…)."""

MAX_TARGET_ID = 2**31 - 1
"""Largest target id; -1 marks a decision that concerns no target."""

MAX_COUNT = 2**53
"""Largest round, request, sequence or version number."""

MAX_TIME_S = 1e11
"""Largest absolute swarm time (UNIX seconds, some thousand years ahead)."""

MAX_DURATION_S = 86400.0
"""Longest move, timeout or delay a message may carry."""

MAX_ALT_M = 10_000.0
"""Largest altitude magnitude a UAV may report."""

MAX_CLOCK_OFFSET_S = MAX_TIME_S
"""Farthest a computer's clock may be reported from GPS time (a clock never set is years off)."""

HALT_AHEAD_S = 5.0
"""A state's ``halt_t`` may lie this far after its ``t`` (the loop's clock against the
report's), no farther: a halt begun after its report was stamped is no halt it flies."""

MAX_TEXT = 2000
"""Longest free text (reasons, event texts); ids and names are much shorter."""

MAX_NAME = 64
"""Longest short string (phase, mode, source)."""


@dataclass(frozen=True, slots=True)
class Bounds:
    """What a received message may plausibly carry in one swarm; :meth:`check` refuses the rest.

    Built once from the swarm configuration (:meth:`from_config`): positions
    within the operating area's bounding box widened by ``margin_m``, target
    positions in the area itself (the coordinator accepts no other), UAV ids
    of the swarm, speeds up to ``speed_max_m_s``, lists no longer than the
    swarm (or :data:`MAX_TARGETS`), finite times and bounded counters.
    """

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    uav_ids: frozenset[int]
    speed_max_m_s: float
    in_area: Callable[[tuple[float, float]], bool] | None = None
    """Target positions must satisfy this, if set (the operating area)."""
    max_targets: int = MAX_TARGETS

    @classmethod
    def from_config(cls, cfg: SwarmConfig, *, margin_m: float = BOUNDS_MARGIN_M) -> Bounds:
        """The bounds of swarm ``cfg``: its area plus ``margin_m``, its ids, 3 ``v_max`` + 10 m/s.

        Examples
        --------
        >>> from agent.config import load
        >>> b = Bounds.from_config(load("config/demo.toml"))
        >>> b.x_min_m, b.x_max_m, sorted(b.uav_ids)
        (-1500.0, 1500.0, [0, 1, 2, 3, 4, 5])
        """
        from shapely import prepared
        from shapely.geometry import Point as ShapelyPoint
        from shapely.geometry import Polygon

        area = prepared.prep(Polygon(cfg.area))  # built once: every target is checked against it
        xs = [p[0] for p in cfg.area]
        ys = [p[1] for p in cfg.area]
        return cls(
            x_min_m=min(xs) - margin_m,
            x_max_m=max(xs) + margin_m,
            y_min_m=min(ys) - margin_m,
            y_max_m=max(ys) + margin_m,
            uav_ids=frozenset(u.id for u in cfg.uavs),
            speed_max_m_s=3.0 * cfg.v_max + WIND_MARGIN_M_S,
            in_area=lambda p: bool(area.covers(ShapelyPoint(p))),
        )

    def check(self, msg: Message) -> None:
        """Refuse ``msg`` with :class:`RemoteProtocolError` naming the field, or return.

        Examples
        --------
        >>> b = Bounds(-600.0, 600.0, -600.0, 600.0, frozenset({1, 2}), 24.0)
        >>> b.check(State(uav=1, t=1.0, phase="ready", x=10.0, y=-20.0))
        >>> b.check(State(uav=1, t=1.0, phase="ready", x=1.7e308, y=1.7e308))
        Traceback (most recent call last):
        ...
        agent.errors.RemoteProtocolError: State.x: 1.7e+308 m is outside -600..600 m
        >>> b.check(Tp3Done(r=1, root=9, ok=True))
        Traceback (most recent call last):
        ...
        agent.errors.RemoteProtocolError: Tp3Done.root: unknown UAV 9
        """
        check = _CHECKS.get(type(msg))
        if check is not None:
            check(_Checker(self, type(msg).__name__), msg)

    def plausible(self, x: float, y: float) -> bool:
        """True if ``(x, y)`` is a finite position within the widened bounding box."""
        return self.x_min_m <= x <= self.x_max_m and self.y_min_m <= y <= self.y_max_m


class _Checker:
    """One message's checks: each raises :class:`RemoteProtocolError` naming ``what.field``."""

    __slots__ = ("b", "what")

    def __init__(self, bounds: Bounds, what: str) -> None:
        self.b = bounds
        self.what = what

    def fail(self, field: str, why: str) -> None:
        raise RemoteProtocolError(f"{self.what}.{field}: {why}")

    def number(self, field: str, v: float, lo: float, hi: float, unit: str = "") -> None:
        if not lo <= v <= hi:  # also refuses NaN
            self.fail(field, f"{v!r}{unit} is outside {lo:g}..{hi:g}{unit}")

    def time(self, field: str, t: float) -> None:
        self.number(field, t, -MAX_TIME_S, MAX_TIME_S, " s")

    def duration(self, field: str, t: float) -> None:
        self.number(field, t, 0.0, MAX_DURATION_S, " s")

    def count(self, field: str, n: int) -> None:
        self.number(field, n, 0, MAX_COUNT)

    def position(self, field: str, x: float, y: float) -> None:
        b = self.b
        if not b.x_min_m <= x <= b.x_max_m:
            self.fail(f"{field}x", f"{x:g} m is outside {b.x_min_m:g}..{b.x_max_m:g} m")
        if not b.y_min_m <= y <= b.y_max_m:
            self.fail(f"{field}y", f"{y:g} m is outside {b.y_min_m:g}..{b.y_max_m:g} m")

    def target(self, field: str, x: float, y: float) -> None:
        self.position(field, x, y)
        if self.b.in_area is not None and not self.b.in_area((x, y)):
            self.fail(f"{field}(x, y)", f"target at ({x:.1f}, {y:.1f}) lies outside the area")

    def target_id(self, field: str, tid: int | None) -> None:
        if tid is not None:
            self.number(field, tid, -1, MAX_TARGET_ID)

    def uav(self, field: str, uav: int | None) -> None:
        if uav is not None and uav not in self.b.uav_ids:
            self.fail(field, f"unknown UAV {uav}")

    def length(self, field: str, items: Iterable[object] | str, most: int) -> None:
        n = len(list(items)) if not isinstance(items, str) else len(items)
        if n > most:
            self.fail(field, f"{n} items, at most {most}")

    def uavs_at(self, field: str, items: list[XY]) -> None:
        b = self.b
        self.length(field, items, len(b.uav_ids))
        for i, (u, x, y) in enumerate(items):
            if u not in b.uav_ids or not b.plausible(x, y):  # names built only on failure
                self.uav(f"{field}[{i}]", u)
                self.position(f"{field}[{i}].", x, y)

    def targets_at(self, field: str, items: list[XY]) -> None:
        self.length(field, items, self.b.max_targets)
        for i, (tid, x, y) in enumerate(items):
            if not -1 <= tid <= MAX_TARGET_ID or not self.b.plausible(x, y):
                self.target_id(f"{field}[{i}]", tid)
            self.target(f"{field}[{i}].", x, y)

    def edges(self, field: str, edges: list[tuple[int, int]]) -> None:
        self.length(field, edges, len(self.b.uav_ids))
        for i, (a, b) in enumerate(edges):
            self.uav(f"{field}[{i}]", a)
            self.uav(f"{field}[{i}]", b)

    def text(self, field: str, s: str, most: int = MAX_TEXT) -> None:
        if len(s) > most:
            self.fail(field, f"{len(s)} characters, at most {most}")


def _state(c: _Checker, m: State) -> None:
    c.uav("uav", m.uav)
    c.time("t", m.t)
    c.text("phase", m.phase, MAX_NAME)
    c.text("mode", m.mode, MAX_NAME)
    c.number("battery", m.battery, -1.0, 2.0)
    c.position("", m.x, m.y)
    c.position("dest_", m.dest_x, m.dest_y)
    c.number("alt", m.alt, -MAX_ALT_M, MAX_ALT_M, " m")
    c.number("(vx, vy)", math.hypot(m.vx, m.vy), 0.0, c.b.speed_max_m_s, " m/s")
    c.count("epoch", m.epoch)
    c.count("version", m.version)
    if m.backs != -1:
        c.uav("backs", m.backs)
    c.length("covered", m.covered, c.b.max_targets)
    if m.clock_offset_s is not None:
        c.number("clock_offset_s", m.clock_offset_s, -MAX_CLOCK_OFFSET_S, MAX_CLOCK_OFFSET_S, " s")
    if m.halt_t is not None:  # a halt begun after its report was stamped is no halt it flies
        c.number("halt_t", m.halt_t, -MAX_TIME_S, min(MAX_TIME_S, m.t + HALT_AHEAD_S), " s")


def _submit(c: _Checker, m: TargetSubmit) -> None:
    # No area check: the coordinator refuses a target outside the area with that reason.
    c.target_id("target_id", m.target_id)
    c.text("source", m.source, MAX_NAME)


def _submit_reply(c: _Checker, m: SubmitReply) -> None:
    c.target_id("target_id", m.target_id)
    if m.seq is not None:
        c.count("seq", m.seq)
    c.text("reason", m.reason)


def _target_status(c: _Checker, m: TargetStatus) -> None:
    c.target_id("target_id", m.target_id)
    c.time("t", m.t)
    if m.status != "refused":  # a refused target may lie anywhere: that is why it was refused
        c.target("", m.x, m.y)
    c.uav("by", m.by)
    c.text("reason", m.reason)


def _round(c: _Checker, m: RoundStart) -> None:
    c.count("r", m.r)
    c.count("after", m.after)
    c.target_id("target_id", m.target_id)
    c.target("t", m.tx, m.ty)
    c.uavs_at("base", m.base)
    c.targets_at("existing", m.existing)
    c.targets_at("plan_targets", m.plan_targets)
    c.count("version", m.version)
    c.uav("root", m.root)


def _help(c: _Checker, m: HelpRequest) -> None:
    c.count("r", m.r)
    c.count("req", m.req)
    c.uav("src", m.src)
    c.uav("dst", m.dst)
    c.position("aim_", m.aim_x, m.aim_y)
    c.position("src_", m.src_x, m.src_y)


def _help_reply(c: _Checker, m: HelpReply) -> None:
    c.count("r", m.r)
    c.count("req", m.req)
    c.uav("src", m.src)
    c.uav("dst", m.dst)
    c.position("", m.x, m.y)
    c.uavs_at("dests", m.dests)


def _tp3_done(c: _Checker, m: Tp3Done) -> None:
    c.count("r", m.r)
    c.uav("root", m.root)
    c.count("steps", m.steps)
    c.text("reason", m.reason)
    c.uavs_at("dests", m.dests)


def _decision(c: _Checker, m: Decision) -> None:
    c.count("r", m.r)
    c.target_id("target_id", m.target_id)
    c.time("t_dep", m.t_dep)
    c.duration("t_move", m.t_move)
    c.time("t_brake", m.t_brake)
    c.time("t_switch", m.t_switch)
    c.uavs_at("starts", m.starts)
    c.uavs_at("dests", m.dests)
    c.targets_at("plan_targets", m.plan_targets)
    c.targets_at("waiting", m.waiting)
    c.text("reason", m.reason)
    c.count("version", m.version)
    c.length("members", m.members, len(c.b.uav_ids))
    for i, u in enumerate(m.members):
        c.uav(f"members[{i}]", u)
    c.edges("edges", m.edges)
    c.text("change", m.change)
    c.number("v0", m.v0, 0.0, c.b.speed_max_m_s, " m/s")
    c.duration("blend_s", m.blend_s)
    c.length("blend_from", m.blend_from, MAX_STAGES)
    for i, st in enumerate(m.blend_from):
        c.time(f"blend_from[{i}].t_dep", st.t_dep)
        c.duration(f"blend_from[{i}].t_move", st.t_move)
        c.number(f"blend_from[{i}].v0", st.v0, 0.0, c.b.speed_max_m_s, " m/s")
        c.duration(f"blend_from[{i}].blend_s", st.blend_s)
        c.uavs_at(f"blend_from[{i}].starts", st.starts)
        c.uavs_at(f"blend_from[{i}].dests", st.dests)


def _command(c: _Checker, m: Command) -> None:
    c.uav("uav", m.uav)


def _reconfigure(c: _Checker, m: Reconfigure) -> None:
    c.edges("edges", m.edges)
    c.uavs_at("positions", m.positions)
    c.count("request", m.request)


def _leaving(c: _Checker, m: Leaving) -> None:
    c.time("t", m.t)
    c.uav("uav", m.uav)
    c.position("", m.x, m.y)
    c.length("neighbours", m.neighbours, len(c.b.uav_ids))
    for i, (u, address) in enumerate(m.neighbours):
        c.uav(f"neighbours[{i}]", u)
        c.text(f"neighbours[{i}].address", address, MAX_NAME)


def _join(c: _Checker, m: JoinRequest) -> None:
    c.time("t", m.t)
    c.uav("uav", m.uav)
    c.position("", m.x, m.y)


def _event(c: _Checker, m: Event) -> None:
    c.time("t", m.t)
    c.text("code", m.code, MAX_NAME)
    c.text("text", m.text)
    c.uav("uav", m.uav)


def _alarm(c: _Checker, m: Alarm) -> None:
    c.time("t", m.t)
    c.uav("uav", m.uav)
    c.uav("peer", m.peer)
    c.number("length", m.length, 0.0, _diagonal(c.b), " m")


def _in_view(c: _Checker, m: InView) -> None:
    c.target_id("target_id", m.target_id)
    c.uav("uav", m.uav)
    c.time("t", m.t)
    c.position("", m.x, m.y)


def _routes(c: _Checker, m: Routes) -> None:
    c.uav("uav", m.uav)
    c.edges("table", m.table)
    c.count("version", m.version)


def _diagonal(b: Bounds) -> float:
    return math.hypot(b.x_max_m - b.x_min_m, b.y_max_m - b.y_min_m)


_CHECKS: dict[type, Callable[[_Checker, Any], None]] = {
    State: _state,
    TargetSubmit: _submit,
    SubmitReply: _submit_reply,
    TargetStatus: _target_status,
    RoundStart: _round,
    HelpRequest: _help,
    HelpReply: _help_reply,
    Tp3Done: _tp3_done,
    Decision: _decision,
    Command: _command,
    Reconfigure: _reconfigure,
    Leaving: _leaving,
    JoinRequest: _join,
    Event: _event,
    Alarm: _alarm,
    Routes: _routes,
    InView: _in_view,
}
"""One check per message type; every type of :data:`Message` has one."""
