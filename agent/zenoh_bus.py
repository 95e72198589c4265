"""The Zenoh adapter: messages to key expressions and back, nothing more.

Zenoh calls back on its own threads; every inbound item goes into one
:class:`queue.SimpleQueue` that the agent's loop drains, so the protocol runs on one
thread. Inbound items are tuples:

* ``("msg", message, sender)`` — a decoded, validated message from a peer, with
  its sender from the key it came on (:meth:`agent.keys.Keys.sender`: a UAV
  id, or ``"gcs/<name>"``); with access control on, Zenoh has authenticated
  that sender (``docs/security.md``);
* ``("bad", reason)`` — a payload that failed validation, a message on a key
  that is not its sender's, a stale command (logged, reported);
* ``("alive", uav)`` / ``("lost", uav)`` — liveliness of a peer's agent;
* ``("submit", TargetSubmit, reply, sender)`` — a submission to the coordinator,
  with a callable that sends the :class:`~agent.messages.SubmitReply` back.

Each agent hears every peer's state in its summaries (``uav/*/summary``,
every ``summary_period_s``) and at the full rate only the peers it
:meth:`~ZenohBus.follow` s: its Ẽ-neighbours, or everyone as coordinator.
Peers' ``state`` messages do not queue: only the latest of each UAV matters,
so they are kept aside and taken with :meth:`ZenohBus.take_states` once per
tick. That keeps the K² state traffic of a large swarm from delaying the round
messages behind it. At an agent they wait in Zenoh's own ring buffers
(:data:`STATE_RING`), not in callbacks: a callback takes the GIL for every
sample on the session's one receiving thread, and a coordinator hearing 25
moving UAVs (250 states a second) in a process hosting several agents fell
behind by seconds, and its own puts with it (``docs/results.md``, issue 16);
the loop decodes what the rings hold once per tick.

State, routes and events are put with congestion control ``DROP`` (a congested
link loses a sample, the next one follows); protocol traffic and alarms
``BLOCK`` at a higher priority, which Zenoh bounds by closing
a link blocked longer than ``wait_before_close`` (5 s). Those puts, the
replies to submissions and the coordinator's queryable declarations go
through an :class:`~agent.outbox.Outbox`: one sender thread waits on a
congested link, never the agent's loop, which must go on reading its
neighbours and braking by itself (``docs/protocol.md``, "Partitions"). The
outbox is bounded and drops the oldest protocol message first (they are
repeated); it never drops an alarm or a declaration.

Presence rides on liveliness tokens and state is republished periodically,
because a one-shot put right after opening a session is often lost.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable, Collection
from typing import Any

import zenoh

from agent.config import SwarmConfig
from agent.errors import LinkError, RemoteProtocolError
from agent.keys import Keys, Sender
from agent.messages import (
    Alarm,
    Command,
    Message,
    Reconfigure,
    State,
    SubmitReply,
    TargetSubmit,
    decode,
    encode,
)
from agent.outbox import Outbox
from agent.replay import RateLimit, ReplayGuard, Verdict
from agent.security import session_config
from agent.wire import check_sender, key_of

__all__ = ["ZenohBus", "direct", "key_of", "zenoh_config"]

log = logging.getLogger("tpmp.zenoh")

SUBMISSIONS_PER_WINDOW = 100
"""A ground station may submit this many targets per :data:`SUBMIT_WINDOW_S` (flood guard)."""

SUBMIT_WINDOW_S = 10.0

STATE_RING = 256
"""Samples a state subscription holds between two ticks; past it the oldest go (only the
latest state of each UAV is read)."""

BAD_PER_S = 10
"""Refusals reported per second and sender key; beyond, they are counted (flood guard)."""


def direct(fn: Callable[[Any], None]) -> zenoh.handlers.Callback:
    """``fn`` as a Zenoh callback run on Zenoh's own receiving thread.

    zenoh-python's default hands every sample to a Python thread of its own
    per subscriber (``indirect=True``): one more thread per declaration and
    one more wake-up per sample, which costs an agent CPU and a round's
    messages latency on a loaded machine (``docs/results.md``, issue 16).
    Our callbacks only decode, check and queue (they never wait on the
    network), so they may run where the sample arrives.
    """
    return zenoh.handlers.Callback(fn, indirect=False)


def zenoh_config(cfg: SwarmConfig, me: int | None, identity: str | None = None) -> zenoh.Config:
    """The Zenoh configuration of agent ``me`` (or of ground station ``identity``, ``me=None``)."""
    others = [u.zenoh_listen for u in cfg.uavs if u.id != me]
    return session_config(
        cfg.zenoh,
        cfg.name,
        [u.id for u in cfg.uavs],
        listen=cfg.uav(me).zenoh_listen if me is not None else None,
        connect=others,
        identity=f"uav-{me}" if me is not None else f"gcs-{identity or 'ops'}",
    )


class ZenohBus:
    """One Zenoh session for one agent (``me``) or an observer (``me=None``)."""

    def __init__(
        self, cfg: SwarmConfig, me: int | None, inbox: queue.SimpleQueue[tuple[Any, ...]]
    ) -> None:
        self.keys = Keys(cfg.name)
        self.me = me
        self.inbox = inbox
        self.guard = ReplayGuard(cfg.zenoh.command_window_s)
        self._guard_lock = threading.Lock()
        self._submits = RateLimit(SUBMISSIONS_PER_WINDOW, SUBMIT_WINDOW_S)
        self._flooding: set[str] = set()
        self._bad_limit = RateLimit(BAD_PER_S, 1.0)
        self._quiet: dict[str, int] = {}
        self._states: dict[int, State] = {}
        self._states_lock = threading.Lock()
        self._drain_lock = threading.Lock()
        self._counts: dict[tuple[str, str], list[int]] = {}
        self._heard: dict[int, int] = {}
        self._counts_lock = threading.Lock()
        try:
            self.session = zenoh.open(zenoh_config(cfg, me))
        except zenoh.ZError as e:
            raise LinkError(f"cannot open Zenoh session: {e}") from e
        self.outbox = Outbox(f"uav-{me}" if me is not None else "observer")
        k = self.keys
        subs = [k.plan(), k.targets(), k.events(), k.command(), k.reconfigure()]
        if me is not None:
            subs.append(k.inbox(me))
        else:  # an observer (tests, benchmarks) hears every state and the routes too
            subs += [k.summary(), k.state(), k.routes()]
        self._subs = [self._subscribe(key) for key in subs]
        self._summaries = self._subscribe(k.summary(), ring=True) if me is not None else None
        # Full-rate states: everyone's until follow() says whose (changed on the outbox's
        # thread only, after this); it, the wish and whether a job is queued, under the lock.
        self._followed: dict[int | None, Any] = {}
        if me is not None:
            self._followed[None] = self._subscribe(k.state(), ring=True)
        self._want: frozenset[int] | None = None
        self._follow_queued = False
        self._follow_failed = False
        self._follow_lock = threading.Lock()
        self._live = self.session.liveliness().declare_subscriber(
            k.alive(), direct(self._on_liveliness), history=True
        )
        self._token = (
            self.session.liveliness().declare_token(k.alive(me)) if me is not None else None
        )
        self._queryable: Any = None  # touched by the outbox's thread only
        self._serving = False

    # -- inbound ----------------------------------------------------------------------

    def _subscribe(self, key: str, *, ring: bool = False) -> Any:
        """A subscriber calling back on Zenoh's thread, or (``ring``) one whose samples wait in
        a ring of :data:`STATE_RING` for :meth:`take_states`."""
        handler: Any = zenoh.handlers.RingChannel(STATE_RING) if ring else direct(self._on_sample)
        return self.session.declare_subscriber(key, handler, allowed_origin=zenoh.Locality.REMOTE)

    def follow(self, peers: Collection[int] | None) -> None:
        """Hear these UAVs' full-rate state (None: every UAV's); the others' in their summaries.

        Called every tick with the protocol's
        :meth:`~agent.protocol.view.SwarmView.full_rate_peers`; a change is
        declared and undeclared by the outbox's thread (a declaration goes to
        every peer: it must not stall the loop). Zenoh routes a put only to the
        sessions that declared a matching subscriber, so an undeclared peer's
        state no longer travels here at all (``docs/protocol.md``, "State traffic").
        """
        if self.me is None:
            raise LinkError("an observer session hears every state")
        want = None if peers is None else frozenset(peers) - {self.me}
        with self._follow_lock:
            if want == self._want and not self._follow_failed:
                return
            self._want = want
            self._follow_failed = False
            if self._follow_queued:
                return  # the queued job reads the latest wish
            self._follow_queued = True
        self.outbox.put("state subscriptions", self._refollow, keep=True)

    def _refollow(self) -> None:
        """On the outbox's thread: declare what is wanted, then undeclare what is not.

        A declaration that fails (a closing session) is tried again at the
        next :meth:`follow`.
        """
        with self._follow_lock:
            want = self._want
            self._follow_queued = False
            have = set(self._followed)
        wanted: set[int | None] = {None} if want is None else set(want)
        try:
            for u in wanted - have:
                sub = self._subscribe(self.keys.state("*" if u is None else u), ring=True)
                with self._follow_lock:
                    self._followed[u] = sub
            for u in have - wanted:
                with self._follow_lock:
                    sub = self._followed.pop(u)
                sub.undeclare()
        except zenoh.ZError as e:
            log.warning("state subscriptions not changed: %s", e)
            with self._follow_lock:
                self._follow_failed = True

    def followed(self) -> frozenset[int] | None:
        """Whose full-rate state is subscribed now (None: everyone's); for tests and logs."""
        with self._follow_lock:
            keys = set(self._followed)
        return None if None in keys else frozenset(u for u in keys if u is not None)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        raw = sample.payload.to_bytes()
        self._count("in", key, len(raw))
        try:
            msg = decode(raw)
        except RemoteProtocolError as e:
            self._bad(key, f"{key}: {e}")
            return
        sender = self.keys.sender(key)
        problem = check_sender(key, sender, msg, self.me)
        if problem is not None:
            self._bad(key, f"{key}: {problem}")
            return
        if isinstance(msg, Command | Reconfigure) and not self._fresh(key, sender, msg):
            return
        if isinstance(msg, State):
            with self._counts_lock:
                self._heard[msg.uav] = self._heard.get(msg.uav, 0) + 1
            with self._states_lock:
                old = self._states.get(msg.uav)
                if old is None or msg.t >= old.t:  # a summary can arrive after a newer state
                    self._states[msg.uav] = msg
        else:
            self.inbox.put(("msg", msg, sender))

    def _bad(self, key: str, reason: str) -> None:
        """Report a refusal; past :data:`BAD_PER_S` a second per sender, count instead.

        A peer that floods us with bad messages must not make us flood the
        swarm with refusal events; the next report says how many were not.
        """
        who = str(self.keys.sender(key))
        with self._guard_lock:
            allowed = self._bad_limit.allow(who)
            quiet = self._quiet.pop(who, 0) if allowed else self._quiet.get(who, 0) + 1
            if not allowed:
                self._quiet[who] = quiet
        if allowed:
            more = f" (and {quiet} more refused unreported)" if quiet else ""
            self.inbox.put(("bad", reason + more))
        else:
            log.debug("unreported refusal: %s", reason)

    def _fresh(self, key: str, sender: Sender, msg: Command | Reconfigure) -> bool:
        with self._guard_lock:
            verdict = self.guard.check(str(sender), msg.t, msg.nonce)
        if verdict == Verdict.DUPLICATE:
            log.debug("%s: duplicate %s dropped", key, type(msg).__name__)
        elif verdict != Verdict.ACCEPT:
            self._bad(key, f"{key}: {type(msg).__name__.lower()} refused: {verdict.value}")
        return verdict == Verdict.ACCEPT

    def _count(self, way: str, key: str, n_bytes: int) -> None:
        """Count one sample (``way`` is ``"in"`` or ``"out"``) by its key's leaf."""
        leaf = key.rsplit("/", 2)[-2] if "/inbox/" in key else key.rsplit("/", 1)[-1]
        with self._counts_lock:
            c = self._counts.setdefault((way, leaf), [0, 0])
            c[0] += 1
            c[1] += n_bytes

    def traffic(self) -> dict[str, dict[str, tuple[int, int]]]:
        """Samples and payload bytes heard (``"in"``) and put (``"out"``) so far, by key leaf.

        What this session's subscribers received and what it put, counted at
        the bus (the benchmark's traffic figures, ``docs/results.md``).
        """
        out: dict[str, dict[str, tuple[int, int]]] = {"in": {}, "out": {}}
        with self._counts_lock:
            for (way, leaf), (n, b) in self._counts.items():
                out[way][leaf] = (n, b)
        return out

    def states_heard(self) -> dict[int, int]:
        """How many states (full-rate and summaries) arrived from each UAV so far."""
        self._drain()
        with self._counts_lock:
            return dict(self._heard)

    def take_states(self) -> list[State]:
        """The latest state of every peer heard since the last call."""
        self._drain()
        with self._states_lock:
            out = list(self._states.values())
            self._states.clear()
        return out

    def _drain(self) -> None:
        """Decode and check what the state rings hold (one caller at a time)."""
        with self._follow_lock:
            rings = [*self._followed.values(), self._summaries]
        with self._drain_lock:
            for sub in rings:
                if sub is None:
                    continue
                try:
                    while (sample := sub.try_recv()) is not None:
                        self._on_sample(sample)
                except zenoh.ZError as e:  # undeclared meanwhile, or the session closed
                    log.debug("state ring not drained: %s", e)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        tail = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            uav = int(tail)
        except ValueError:
            self.inbox.put(("bad", f"liveliness token with a bad id: {sample.key_expr}"))
            return
        kind = "lost" if sample.kind == zenoh.SampleKind.DELETE else "alive"
        self.inbox.put((kind, uav))

    def serve_submissions(self, on: bool) -> None:
        """Declare (or undeclare) the coordinator's queryable of every ground station's targets.

        A declaration goes out to every peer, so the outbox's thread makes it
        (never dropped): a congested link must not stall the loop here either.
        """
        if on != self._serving:
            self._serving = on
            self.outbox.put("queryable", lambda: self._declare(on), keep=True)

    def _declare(self, on: bool) -> None:
        """On the outbox's thread: make the queryable's state ``on``."""
        if on and self._queryable is None:
            self._queryable = self.session.declare_queryable(
                self.keys.submit(), direct(self._on_query)
            )
        elif not on and self._queryable is not None:
            self._queryable.undeclare()
            self._queryable = None

    def _on_query(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        sender = self.keys.sender(key)

        def reply(answer: SubmitReply) -> None:
            payload = encode(answer)  # here, so that a bad reply fails its caller
            self.outbox.put(
                "submit reply",
                lambda: query.reply(key, payload, express=True),  # at its query's priority
            )

        if not isinstance(sender, str):
            reply(SubmitReply(accepted=False, reason="submissions come from ground stations"))
            return
        with self._guard_lock:
            allowed = self._submits.allow(sender)
            first = not allowed and sender not in self._flooding
            (self._flooding.discard if allowed else self._flooding.add)(sender)
        if not allowed:
            limit, window = self._submits.limit, self._submits.window_s
            reason = f"{sender}: over {limit} submissions in {window:g} s"
            reply(SubmitReply(accepted=False, reason=reason))
            if first:  # one report per flood, not one per query
                self.inbox.put(("bad", f"submission refused: {reason}"))
            return
        payload = query.payload
        if payload is None:
            reply(SubmitReply(accepted=False, reason="empty submission"))
            return
        try:
            msg = decode(payload.to_bytes())
        except RemoteProtocolError as e:
            reply(SubmitReply(accepted=False, reason=str(e)))
            self.inbox.put(("bad", f"submission: {e}"))
            return
        if not isinstance(msg, TargetSubmit):
            reply(
                SubmitReply(
                    accepted=False, reason=f"expected a submission, got {type(msg).__name__}"
                )
            )
            return
        log.debug("submission from %s queued for the loop", sender)
        self.inbox.put(("submit", msg, reply, sender))

    # -- outbound ---------------------------------------------------------------------

    def publish(self, msg: Message, *, summary: bool = False) -> None:
        """Broadcast on the message's key under our own name.

        ``summary``: a :class:`~agent.messages.State` goes on the summary key,
        which every agent hears, instead of the full-rate one.
        """
        if self.me is None:
            raise LinkError("an observer session publishes nothing")
        key, bulk = key_of(self.keys, msg, self.me)
        if summary and isinstance(msg, State):
            key = self.keys.summary(self.me)
        payload = encode(msg)
        if bulk:  # DROP waits at most wait_before_drop (1 ms) for room, then drops
            self._count("out", key, len(payload))
            self.session.put(
                key,
                payload,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA,
                express=True,
            )
            return
        self._later(key, payload, type(msg).__name__, keep=isinstance(msg, Alarm))

    def publish_soon(self, msg: Message) -> None:
        """:meth:`publish` on the outbox's thread, for a caller that must never wait on Zenoh:
        the MAVLink pump, which a host shares between its agents (a put that waited there
        held up every hosted agent's reports and setpoints)."""
        self.outbox.put(type(msg).__name__, lambda: self.publish(msg))

    def send(self, uav: int, msg: Message) -> None:
        """Put on one UAV's inbox, from us."""
        if self.me is None:
            raise LinkError("an observer session sends nothing")
        self._later(self.keys.inbox(uav, self.me), encode(msg), type(msg).__name__, keep=False)

    def _later(self, key: str, payload: bytes, what: str, *, keep: bool) -> None:
        """A reliable put, made by the outbox's thread: a congested link never stalls the caller."""

        def put() -> None:
            self._count("out", key, len(payload))
            self.session.put(
                key,
                payload,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
                express=True,  # a round's message goes out at once, not batched with others
            )

        self.outbox.put(what, put, keep=keep)

    def close(self) -> None:
        """Send what waits (1 s at most), undeclare everything and close the session."""
        self.outbox.close(drain_s=1.0)
        try:
            self.session.close()
        except zenoh.ZError as e:  # closing twice, or a dead router
            log.debug("closing Zenoh session: %s", e)
