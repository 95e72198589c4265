"""A userspace TCP relay on loopback that a test can freeze: a network partition without iptables.

Each route listens on a free port of 127.0.0.1 and forwards every connection
it accepts to its target, bytes both ways, on one selector thread.
:meth:`Relay.freeze` blackholes every route at once: the relay stops
accepting, reading and writing, but closes nothing, so the TCP connections
stay open and simply stop carrying bytes — what a radio link that fades out
does, and unlike a closed socket, which peers notice at once. The kernel
buffers fill and the senders' writes eventually stall, as they would on the
air. :meth:`Relay.thaw` lets the bytes held meanwhile go on, in order; a peer
that gave the link up in between has closed its end, and the relay passes
the close on.
"""

from __future__ import annotations

import contextlib
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field

import pytest

pytestmark = pytest.mark.live

__all__ = ["Relay"]

_CHUNK = 65536
_HIGH_WATER = 1 << 20
"""Stop reading from one side while this much is waiting to be written to the other."""


@dataclass(eq=False)
class _Half:
    """One direction of one connection: bytes read from ``src`` wait here for ``dst``."""

    src: socket.socket
    dst: socket.socket
    pending: bytearray = field(default_factory=bytearray)
    eof: bool = False


@dataclass(eq=False)
class _Pair:
    """One relayed connection: the accepted client and our connection to the target."""

    client: socket.socket
    upstream: socket.socket
    halves: tuple[_Half, _Half] = field(init=False)

    def __post_init__(self) -> None:
        self.halves = (_Half(self.client, self.upstream), _Half(self.upstream, self.client))


class Relay:
    """TCP routes ``127.0.0.1:port -> target`` on one thread; :meth:`freeze` blackholes them all.

    Examples
    --------
    >>> import socket
    >>> server = socket.create_server(("127.0.0.1", 0))
    >>> with Relay() as relay:
    ...     port = relay.route(("127.0.0.1", server.getsockname()[1]))
    ...     client = socket.create_connection(("127.0.0.1", port))
    ...     conn, _ = server.accept()
    ...     client.sendall(b"ping")
    ...     conn.recv(4)
    b'ping'
    >>> client.close(); conn.close(); server.close()
    """

    def __init__(self) -> None:
        self._sel = selectors.DefaultSelector()
        self._lock = threading.Lock()
        self._listeners: dict[socket.socket, tuple[str, int]] = {}
        self._buffers: dict[socket.socket, int | None] = {}
        self._pairs: list[_Pair] = []
        self._frozen = threading.Event()
        self._busy = threading.Lock()  # held while the thread moves bytes
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)
        self.frozen_at: float | None = None
        self.forwarded = 0
        """Bytes written onwards so far (both directions, every route)."""
        self.accepted = 0
        """Connections accepted so far (every route)."""
        self.forwarded_while_frozen = 0
        """Bytes written onwards while frozen: zero, or the relay leaks."""

    def route(
        self, target: tuple[str, int], port: int = 0, *, buffer_bytes: int | None = None
    ) -> int:
        """Listen on ``127.0.0.1:port`` (0: any free port) for ``target``; return the port.

        ``buffer_bytes``: the relay's socket buffers on this route (default: the
        kernel's), small for a narrow link that congests within a few puts.
        """
        lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if buffer_bytes is not None:  # set before listen(): accepted sockets inherit it
            lsock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, buffer_bytes)
            lsock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, buffer_bytes)
        lsock.bind(("127.0.0.1", port))
        lsock.listen(64)
        lsock.setblocking(False)
        with self._lock:
            self._listeners[lsock] = target
            self._buffers[lsock] = buffer_bytes
        return int(lsock.getsockname()[1])

    def freeze(self) -> None:
        """Stop carrying bytes on every route (connections stay open); not one byte after this."""
        with self._busy:  # the batch being pumped ends first
            self.frozen_at = time.time()
            self._frozen.set()

    def thaw(self) -> None:
        """Carry bytes again: what waited in the buffers goes on first."""
        self._frozen.clear()
        self.frozen_at = None

    @property
    def frozen(self) -> bool:
        """True between :meth:`freeze` and :meth:`thaw`."""
        return self._frozen.is_set()

    @property
    def connections(self) -> int:
        """Relayed connections open now."""
        with self._lock:
            return len(self._pairs)

    def upstream_ports(self) -> set[int]:
        """The local ports of the relay's own connections to the targets."""
        with self._lock:
            pairs = list(self._pairs)
        out = set()
        for p in pairs:
            try:
                out.add(int(p.upstream.getsockname()[1]))
            except OSError:
                continue  # closed meanwhile
        return out

    def __enter__(self) -> Relay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the thread and close every socket."""
        self._halt.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        with self._lock:
            socks = list(self._listeners) + [s for p in self._pairs for s in (p.client, p.upstream)]
            self._listeners.clear()
            self._buffers.clear()
            self._pairs.clear()
        for s in socks:
            with contextlib.suppress(OSError):
                s.close()
        self._sel.close()

    # -- the thread ------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._halt.is_set():
            idle = False
            with self._busy:
                frozen = self._frozen.is_set()
                if not frozen:
                    self._register()
                    idle = not self._sel.get_map()
                    if not idle:
                        self._batch()
            if frozen or idle:
                self._halt.wait(0.01)  # frozen: touch nothing, the bytes stay where they are

    def _batch(self) -> None:
        """One select and what it found to do."""
        for key, events in self._sel.select(timeout=0.01):
            sock = key.fileobj
            assert isinstance(sock, socket.socket)
            if key.data is None:
                self._accept(sock)
            else:
                self._pump(key.data, sock, events)

    def _register(self) -> None:
        """What to wait for now: new clients, readable sources, writable destinations."""
        wanted: dict[socket.socket, tuple[int, object]] = {}
        with self._lock:
            for lsock in self._listeners:
                wanted[lsock] = (selectors.EVENT_READ, None)
            pairs = list(self._pairs)
        for p in pairs:
            for h in p.halves:
                if not h.eof and len(h.pending) < _HIGH_WATER:
                    ev, _ = wanted.get(h.src, (0, p))
                    wanted[h.src] = (ev | selectors.EVENT_READ, p)
                if h.pending:
                    ev, _ = wanted.get(h.dst, (0, p))
                    wanted[h.dst] = (ev | selectors.EVENT_WRITE, p)
        current = self._sel.get_map()
        for fobj in list(current):
            if fobj not in wanted:
                self._sel.unregister(fobj)
        for sock, (ev, data) in wanted.items():
            if sock.fileno() < 0:
                continue
            if sock in current:
                if current[sock].events != ev:
                    self._sel.modify(sock, ev, data)
            else:
                self._sel.register(sock, ev, data)

    def _accept(self, lsock: socket.socket) -> None:
        try:
            client, _ = lsock.accept()
        except (BlockingIOError, OSError):
            return
        target = self._listeners.get(lsock)
        size = self._buffers.get(lsock)
        upstream = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            if target is None:
                raise OSError("route closed")
            if size is not None:
                upstream.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
                upstream.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, size)
            upstream.settimeout(1.0)
            upstream.connect(target)
        except OSError:
            upstream.close()
            client.close()  # the target is down: the client sees a closed connection
            return
        for s in (client, upstream):
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            self._pairs.append(_Pair(client, upstream))
        self.accepted += 1

    def _pump(self, p: _Pair, sock: socket.socket, events: int) -> None:
        try:
            for h in p.halves:
                if sock is h.src and events & selectors.EVENT_READ and not h.eof:
                    data = h.src.recv(_CHUNK)
                    if data:
                        h.pending += data
                    else:
                        h.eof = True
                if sock is h.dst and events & selectors.EVENT_WRITE and h.pending:
                    n = h.dst.send(h.pending)
                    del h.pending[:n]
                    self.forwarded += n
                    if self._frozen.is_set():
                        self.forwarded_while_frozen += n
                if h.eof and not h.pending:
                    with contextlib.suppress(OSError):
                        h.dst.shutdown(socket.SHUT_WR)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(p)
            return
        if all(h.eof and not h.pending for h in p.halves):
            self._drop(p)

    def _drop(self, p: _Pair) -> None:
        with self._lock:
            if p in self._pairs:
                self._pairs.remove(p)
        for s in (p.client, p.upstream):
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(s)
            with contextlib.suppress(OSError):
                s.close()
