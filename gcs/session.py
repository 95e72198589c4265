"""The ground station's view of a swarm: its configuration file, read loosely, and a Zenoh session.

The ground station speaks only the documented wire contract: the key
expressions (:mod:`agent.keys`), the message schemas (:mod:`agent.messages`)
and the local frame (:mod:`agent.geo`). It reads the swarm's TOML for what it
needs to reach and draw the swarm — name, origin, ranges, area, topology, the
agents' Zenoh endpoints — and validates nothing else.
"""

from __future__ import annotations

import contextlib
import json
import queue
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from agent.errors import RemoteProtocolError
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

__all__ = ["GcsError", "Session", "SwarmInfo"]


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

    @classmethod
    def load(cls, path: str | Path) -> SwarmInfo:
        """Read the swarm TOML; :class:`GcsError` if it is unreadable or lacks a key."""
        try:
            doc = tomllib.loads(Path(path).read_text())
            s = doc["swarm"]
            o = s["origin"]
            uavs = doc["uav"]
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
            )
        except OSError as e:
            raise GcsError(f"{path}: cannot read: {e.strerror}") from None
        except tomllib.TOMLDecodeError as e:
            raise GcsError(f"{path}: not valid TOML: {e}") from None
        except (KeyError, TypeError, ValueError) as e:
            raise GcsError(f"{path}: not a swarm configuration (missing or bad {e})") from None


class Session:
    """A Zenoh session to one swarm; everything it hears goes to :attr:`inbox`.

    Items are ``(receive time, key, message)``, or ``(receive time, key, None)``
    with the raw payload for what does not decode.
    """

    def __init__(self, info: SwarmInfo, *, connect_timeout_s: float = 5.0) -> None:
        self.info = info
        self.keys = Keys(info.name)
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("connect/endpoints", json.dumps(list(info.endpoints)))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/link/tx/lease", "1000")
        try:
            self.z = zenoh.open(conf)
        except zenoh.ZError as e:
            raise GcsError(f"cannot open a Zenoh session: {e}") from None
        self.inbox: queue.Queue[tuple[float, str, Message | None, bytes]] = queue.Queue()
        self.alive: set[int] = set()
        self._sub = self.z.declare_subscriber(self.keys.everything, self._on_sample)
        self._live = self.z.liveliness().declare_subscriber(
            self.keys.alive(), self._on_live, history=True
        )
        self.connect_timeout_s = connect_timeout_s

    def _on_sample(self, sample: zenoh.Sample) -> None:
        raw = sample.payload.to_bytes()
        try:
            msg: Message | None = decode(raw)
        except RemoteProtocolError:
            msg = None
        self.inbox.put((time.time(), str(sample.key_expr), msg, raw))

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
                raise GcsError(f"no agent of swarm {self.info.name!r} answers at {where}")
            time.sleep(0.05)

    def submit(self, sub: TargetSubmit, timeout_s: float = 10.0) -> SubmitReply:
        """Hand a target to the coordinator; retries until one answers."""
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            for reply in self.z.get(self.keys.submit, payload=encode(sub), timeout=2.0):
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

    def command(self, cmd: Command | Reconfigure) -> None:
        """Publish a swarm command (or a reconfiguration request)."""
        self.z.put(self.keys.command, encode(cmd))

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
