"""The Zenoh adapter: messages to key expressions and back, nothing more.

Zenoh calls back on its own threads; every inbound item goes into one
:class:`queue.Queue` that the agent's loop drains, so the protocol runs on one
thread. Inbound items are tuples:

* ``("msg", message)`` — a decoded, validated message from a peer;
* ``("bad", reason)`` — a payload that failed validation (logged, reported);
* ``("alive", uav)`` / ``("lost", uav)`` — liveliness of a peer's agent;
* ``("submit", TargetSubmit, reply)`` — a submission to the coordinator, with a
  callable that sends the :class:`~agent.messages.SubmitReply` back.

Peers' ``state`` messages do not queue: only the latest of each UAV matters,
so they are kept aside and taken with :meth:`ZenohBus.take_states` once per
tick. That keeps the K² state traffic of a large swarm from delaying the round
messages behind it.

Presence rides on liveliness tokens and state is republished periodically,
because a one-shot put right after opening a session is often lost.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from typing import Any

import zenoh

from agent.config import SwarmConfig
from agent.errors import LinkError, RemoteProtocolError
from agent.keys import Keys
from agent.messages import (
    Alarm,
    Command,
    Decision,
    Event,
    JoinRequest,
    KmaBid,
    Leaving,
    Message,
    Reconfigure,
    RootElected,
    RoundStart,
    Routes,
    State,
    SubmitReply,
    TargetStatus,
    TargetSubmit,
    Tp3Done,
    UlmcBid,
    decode,
    encode,
)

__all__ = ["ZenohBus", "key_of", "zenoh_config"]

log = logging.getLogger("tpmp.zenoh")

_PLAN = (RoundStart, KmaBid, RootElected, Tp3Done, UlmcBid, Decision, Leaving, JoinRequest)


def key_of(keys: Keys, msg: Message) -> str:
    """The key a broadcast message is published on."""
    if isinstance(msg, State):
        return keys.state(msg.uav)
    if isinstance(msg, Routes):
        return keys.routes(msg.uav)
    if isinstance(msg, _PLAN):
        return keys.plan
    if isinstance(msg, TargetStatus):
        return keys.targets
    if isinstance(msg, Event | Alarm):
        return keys.events
    if isinstance(msg, Command | Reconfigure):
        return keys.command
    raise ValueError(f"{type(msg).__name__} is not broadcast")


def zenoh_config(cfg: SwarmConfig, me: int | None) -> zenoh.Config:
    """A Zenoh configuration: listen on our endpoint, connect to every other agent's."""
    z = cfg.zenoh
    conf = zenoh.Config.from_file(z.config_file) if z.config_file else zenoh.Config()
    others = [u.zenoh_listen for u in cfg.uavs if u.id != me]
    conf.insert_json5("mode", json.dumps(z.mode))
    conf.insert_json5("connect/endpoints", json.dumps([*z.connect, *others]))
    if me is not None and z.mode == "peer":
        conf.insert_json5("listen/endpoints", json.dumps([cfg.uav(me).zenoh_listen]))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(z.multicast_scouting))
    conf.insert_json5("transport/link/tx/lease", json.dumps(z.lease_ms))
    return conf


class ZenohBus:
    """One Zenoh session for one agent (``me``) or a ground station (``me=None``)."""

    def __init__(
        self, cfg: SwarmConfig, me: int | None, inbox: queue.Queue[tuple[Any, ...]]
    ) -> None:
        self.keys = Keys(cfg.name)
        self.me = me
        self.inbox = inbox
        self._states: dict[int, State] = {}
        self._states_lock = threading.Lock()
        try:
            self.session = zenoh.open(zenoh_config(cfg, me))
        except zenoh.ZError as e:
            raise LinkError(f"cannot open Zenoh session: {e}") from e
        remote = zenoh.Locality.REMOTE
        k = self.keys
        subs = [k.state(), k.plan, k.targets, k.command, k.events]
        if me is not None:
            subs.append(k.inbox(me))
        else:
            subs.append(k.routes())  # an observer (tests, benchmarks) hears the routes too
        self._subs = [
            self.session.declare_subscriber(key, self._on_sample, allowed_origin=remote)
            for key in subs
        ]
        self._live = self.session.liveliness().declare_subscriber(
            k.alive(), self._on_liveliness, history=True
        )
        self._token = (
            self.session.liveliness().declare_token(k.alive(me)) if me is not None else None
        )
        self._queryable: Any = None

    # -- inbound ----------------------------------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except RemoteProtocolError as e:
            self.inbox.put(("bad", f"{sample.key_expr}: {e}"))
            return
        if isinstance(msg, State):
            with self._states_lock:
                self._states[msg.uav] = msg
        else:
            self.inbox.put(("msg", msg))

    def take_states(self) -> list[State]:
        """The latest state of every peer heard since the last call."""
        with self._states_lock:
            out = list(self._states.values())
            self._states.clear()
        return out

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
        """Declare (or undeclare) the coordinator's submission queryable."""
        if on and self._queryable is None:
            self._queryable = self.session.declare_queryable(self.keys.submit, self._on_query)
        elif not on and self._queryable is not None:
            self._queryable.undeclare()
            self._queryable = None

    def _on_query(self, query: zenoh.Query) -> None:
        key = self.keys.submit

        def reply(answer: SubmitReply) -> None:
            query.reply(key, encode(answer))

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
        self.inbox.put(("submit", msg, reply))

    # -- outbound ---------------------------------------------------------------------

    def publish(self, msg: Message) -> None:
        """Broadcast on the message's key."""
        self.session.put(key_of(self.keys, msg), encode(msg))

    def send(self, uav: int, msg: Message) -> None:
        """Put on one UAV's inbox."""
        self.session.put(self.keys.inbox(uav), encode(msg))

    def close(self) -> None:
        """Undeclare everything and close the session."""
        try:
            self.session.close()
        except zenoh.ZError as e:  # closing twice, or a dead router
            log.debug("closing Zenoh session: %s", e)
