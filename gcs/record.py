"""Recordings: all swarm traffic as JSON Lines, one ``{"t", "key", "msg"}`` object per line.

``msg`` is the message's own JSON (what went over the wire), so a recording
replays through :func:`agent.messages.decode`. Lines whose payload did not
decode keep it as ``raw`` (latin-1 text), so nothing heard is lost. The demo
adds ground truth lines with key ``truth`` and ``msg`` = ``{"uav", "x", "y"}``.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from agent.errors import RemoteProtocolError
from agent.messages import Message, decode, encode
from gcs.session import GcsError

__all__ = ["Recorder", "read"]


class Recorder:
    """Appends lines to a recording file; safe to call from several threads."""

    def __init__(self, path: str | Path) -> None:
        try:
            self.f: IO[str] = Path(path).open("w")  # noqa: SIM115 (closed by close())
        except OSError as e:
            raise GcsError(f"{path}: cannot write: {e.strerror}") from None
        self.lines = 0
        self._lock = threading.Lock()

    def _put(self, line: str) -> None:
        with self._lock:
            self.f.write(line + "\n")
            self.lines += 1

    def write(self, t: float, key: str, msg: Message | None, raw: bytes = b"") -> None:
        """Record one message (or an undecodable payload)."""
        if msg is not None:
            line = f'{{"t":{t!r},"key":{json.dumps(key)},"msg":{encode(msg).decode()}}}'
        else:
            line = json.dumps({"t": t, "key": key, "raw": raw.decode("latin-1")})
        self._put(line)

    def truth(self, t: float, uav: int, x: float, y: float) -> None:
        """Record one ground-truth position."""
        self._put(json.dumps({"t": t, "key": "truth", "msg": {"uav": uav, "x": x, "y": y}}))

    def close(self) -> None:
        """Flush and close."""
        with self._lock:
            self.f.close()


def read(path: str | Path) -> Iterator[tuple[float, str, Any]]:
    """Lines of a recording as ``(t, key, Message | dict | None)``; ground truth stays a dict."""
    try:
        f = Path(path).open()  # noqa: SIM115 (closed by the with below)
    except OSError as e:
        raise GcsError(f"{path}: cannot read: {e.strerror}") from None
    with f:
        n = 0
        while True:
            n += 1
            try:
                line = f.readline()
            except UnicodeDecodeError:
                raise GcsError(f"{path}:{n}: not UTF-8 text") from None
            if not line:
                return
            try:
                d = json.loads(line)
                t, key = float(d["t"]), str(d["key"])
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                raise GcsError(f"{path}:{n}: not a recording line") from None
            if key == "truth":
                yield t, key, d["msg"]
            elif "msg" in d:
                try:
                    yield t, key, decode(json.dumps(d["msg"]))
                except RemoteProtocolError:
                    yield t, key, None
            else:
                yield t, key, None
