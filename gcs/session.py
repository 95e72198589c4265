"""The ground station's view of a swarm: its configuration file, read loosely, and a Zenoh session.

The ground station speaks the documented wire contract: the key expressions
(:mod:`agent.keys`), the message schemas (:mod:`agent.messages`, with
:mod:`agent.errors`) and the check that a message came on its sender's key
(:func:`agent.wire.check_sender`). It reads the swarm's TOML for what it
needs to reach and draw the swarm — name, origin, ranges, area, topology, the
agents' Zenoh endpoints, the ``[zenoh]`` settings — and validates nothing else
but those settings, which it reads as the agents do
(:func:`agent.config.parse_zenoh`) and opens its session with
(:func:`agent.security.session_config`): the same mode, routers, keys, mutual
TLS and access rules. On a secured swarm it speaks as one ground station of
the keys folder (``identity``), and its commands and submissions go out under
that name (``gcs/<name>/...``), stamped against replay.
"""

from __future__ import annotations

import contextlib
import queue
import secrets
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from agent.config import ZenohConfig, parse_zenoh
from agent.errors import ConfigError, LinkError, RemoteProtocolError
from agent.keys import Keys
from agent.messages import (
    Command,
    Message,
    Reconfigure,
    SubmitReply,
    TargetSubmit,
    decode,
    encode,
)
from agent.wire import check_sender
from agent.zenoh_bus import direct

__all__ = ["REPEAT_S", "GcsError", "Session", "SwarmInfo"]


REPEAT_S = 2.0
"""An unstamped command equal to the last one, sent within this, is a repeat of it."""


class GcsError(Exception):
    """Something the user should fix: an unreadable file, an unknown swarm, a bad target."""


@dataclass(frozen=True, slots=True)
class SwarmInfo:
    """What the ground station knows of a swarm from its configuration file."""

    name: str
    origin: tuple[float, float, float]
    r_c: float
    r_s: float
    area: tuple[tuple[float, float], ...]
    edges: tuple[tuple[int, int], ...]
    uavs: tuple[int, ...]
    endpoints: tuple[str, ...]
    addresses: dict[int, str]
    zenoh: ZenohConfig = field(default_factory=lambda: ZenohConfig(insecure=True))
    """The swarm's transport settings (built by hand: an open swarm)."""

    @classmethod
    def load(cls, path: str | Path) -> SwarmInfo:
        """Read the swarm TOML; :class:`GcsError` if it is unreadable or lacks a key."""
        try:
            doc = tomllib.loads(Path(path).read_text())
            s = doc["swarm"]
            o = s["origin"]
            uavs = doc["uav"]
            z = parse_zenoh(
                doc.get("zenoh", {}),
                [str(u["zenoh_listen"]) for u in uavs],
                base_dir=Path(path).parent,
            )
            return cls(
                name=str(s["name"]),
                origin=(float(o["lat"]), float(o["lon"]), float(o.get("alt", 0.0))),
                r_c=float(s["r_c"]),
                r_s=float(s["r_s"]),
                area=tuple((float(x), float(y)) for x, y in s["area"]),
                edges=tuple((int(a), int(b)) for a, b in s["edges"]),
                uavs=tuple(int(u["id"]) for u in uavs),
                endpoints=tuple(str(u["zenoh_listen"]) for u in uavs)
                + tuple(doc.get("zenoh", {}).get("connect", [])),
                addresses={
                    int(u["id"]): str(u.get("address", f"10.42.0.{int(u['id']) + 1}")) for u in uavs
                },
                zenoh=z,
            )
        except OSError as e:
            raise GcsError(f"{path}: cannot read: {e.strerror}") from None
        except tomllib.TOMLDecodeError as e:
            raise GcsError(f"{path}: not valid TOML: {e}") from None
        except ConfigError as e:
            raise GcsError(f"{path}: {e}") from None
        except (KeyError, TypeError, ValueError) as e:
            raise GcsError(f"{path}: not a swarm configuration (missing or bad {e})") from None


def _identity(z: ZenohConfig, identity: str | None) -> str:
    """Our ground-station name: the one asked for, or the only one in the keys folder."""
    if identity is not None or z.insecure or z.keys is None:
        return identity or "ops"
    names = sorted(p.name[4:-4] for p in Path(z.keys).glob("gcs-*.key"))
    if len(names) == 1:
        return names[0]
    if not names:
        raise GcsError(f"{z.keys}: no ground-station key (make one: tpmp keys add-gcs NAME)")
    raise GcsError(f"{z.keys} holds keys of {', '.join(names)}: choose one with --identity")


class Session:
    """A Zenoh session to one swarm; everything it hears goes to :attr:`inbox`.

    Items are ``(receive time, key, message)``, or ``(receive time, key, None)``
    with the raw payload for what does not decode.
    """

    def __init__(
        self, info: SwarmInfo, *, identity: str | None = None, connect_timeout_s: float = 5.0
    ) -> None:
        from agent.security import session_config

        self.info = info
        self.keys = Keys(info.name)
        self.identity = _identity(info.zenoh, identity)
        listens = [e for e in info.endpoints if e not in info.zenoh.connect]
        try:
            conf = session_config(
                info.zenoh,
                info.name,
                info.uavs,
                listen=None,
                connect=listens,
                identity=f"gcs-{self.identity}",
            )
            self.z = zenoh.open(conf)
        except LinkError as e:
            raise GcsError(str(e)) from None
        except zenoh.ZError as e:
            raise GcsError(f"cannot open a Zenoh session: {e}") from None
        self._last: tuple[Command | Reconfigure, Command | Reconfigure, float] | None = None
        self.inbox: queue.Queue[tuple[float, str, Message | None, bytes]] = queue.Queue()
        self.alive: set[int] = set()
        self._sub = self.z.declare_subscriber(self.keys.everything, direct(self._on_sample))
        self._live = self.z.liveliness().declare_subscriber(
            self.keys.alive(),
            direct(self._on_live),
            history=True,
        )
        self.connect_timeout_s = connect_timeout_s

    def _on_sample(self, sample: zenoh.Sample) -> None:
        raw = sample.payload.to_bytes()
        key = str(sample.key_expr)
        try:
            msg: Message | None = decode(raw)
        except RemoteProtocolError:
            msg = None
        if msg is not None and check_sender(key, self.keys.sender(key), msg, None):
            msg = None  # on a key not its kind's, or speaking for another: kept raw, not believed
        self.inbox.put((time.time(), key, msg, raw))

    def _on_live(self, sample: zenoh.Sample) -> None:
        try:
            uav = int(str(sample.key_expr).rsplit("/", 1)[-1])
        except ValueError:
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            self.alive.discard(uav)
        else:
            self.alive.add(uav)
        self.inbox.put(
            (time.time(), str(sample.key_expr), None, b"alive" if uav in self.alive else b"lost")
        )

    def wait_for_swarm(self) -> None:
        """Wait until at least one agent of the swarm is alive; :class:`GcsError` if none."""
        deadline = time.time() + self.connect_timeout_s
        while not self.alive:
            if time.time() > deadline:
                where = ", ".join(self.info.endpoints)
                why = (
                    ""
                    if self.info.zenoh.insecure
                    else " (TLS: are these keys the swarm's? RUST_LOG=zenoh=debug "
                    "shows each refused dial)"
                )
                raise GcsError(f"no agent of swarm {self.info.name!r} answers at {where}{why}")
            time.sleep(0.05)

    def submit(self, sub: TargetSubmit, timeout_s: float = 10.0) -> SubmitReply:
        """Hand a target to the coordinator; retries until one answers."""
        deadline = time.time() + timeout_s
        key = self.keys.submit(self.identity)
        while time.time() < deadline:
            replies = self.z.get(
                key,
                payload=encode(sub),
                timeout=2.0,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
                express=True,
            )
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    answer = decode(reply.ok.payload.to_bytes())
                except RemoteProtocolError:
                    continue
                if isinstance(answer, SubmitReply):
                    return answer
            time.sleep(0.2)
        raise GcsError("no coordinator answered the submission")

    @staticmethod
    def stamp(cmd: Command | Reconfigure) -> Command | Reconfigure:
        """``cmd`` with a timestamp and a fresh nonce (kept if it has them): agents refuse replays.

        Stamp once and put the stamped message as often as needed: repeats of
        one nonce are taken once.
        """
        if cmd.nonce:
            return cmd
        return msgspec.structs.replace(cmd, t=time.time(), nonce=secrets.token_hex(8))

    def command(self, cmd: Command | Reconfigure) -> Command | Reconfigure:
        """Publish a command (or a reconfiguration request), stamped; returns what was sent.

        The same unstamped message again within :data:`REPEAT_S` is a repeat
        (callers put each command a few times, as one put can be lost): it
        goes out with the first one's stamp, so agents take it once.
        """
        now = time.time()
        last = self._last
        if not cmd.nonce and last is not None and last[0] == cmd and now - last[2] < REPEAT_S:
            cmd = last[1]
        elif not cmd.nonce:
            stamped = self.stamp(cmd)
            self._last = (cmd, stamped, now)
            cmd = stamped
        key = (
            self.keys.command(self.identity)
            if isinstance(cmd, Command)
            else self.keys.reconfigure(self.identity)
        )
        self.z.put(
            key,
            encode(cmd),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
        )
        return cmd

    def drain(self, timeout_s: float = 0.0) -> list[tuple[float, str, Message | None, bytes]]:
        """Everything heard so far (waiting up to ``timeout_s`` for the first item)."""
        out = []
        try:
            out.append(
                self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
            )
        except queue.Empty:
            return out
        while True:
            try:
                out.append(self.inbox.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        """Close the session."""
        with contextlib.suppress(zenoh.ZError):
            self.z.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
