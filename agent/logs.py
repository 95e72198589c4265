"""The agent's log handlers: stderr always, a rotating file on request, text or JSON lines.

An operator keeps an airframe's log for the flight review: ``--log-file``
writes it through :class:`logging.handlers.RotatingFileHandler` (so a long
deployment cannot fill the companion computer's disk), and ``--log-format
json`` makes every record one JSON object per line — ``time`` (ISO 8601,
UTC), ``level``, ``logger``, ``message``, ``uav`` and, for an exception,
``exc`` — which ``jq`` and log shippers read without a parser of our own.

Several agents in one process (``tpmp agent --id 0 --id 1 …``, for
simulation: :mod:`agent.host`) share the root logger, so the UAV is not a
constant of the format: :class:`AgentFilter` stamps every record with the
agent of the thread that logged it. :func:`bind_agent` marks a thread as one
agent's, and :func:`inherit_agent_threads` makes the threads it starts (the
setpoint stream, the MAVLink reader, the startup sequence) carry the same
mark. Records from threads of no agent (the host itself, Zenoh's callbacks)
name the process default: the one UAV of a single-agent process, else
``host``.
"""

from __future__ import annotations

import json
import logging
import logging.handlers
import sys
import threading
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from agent.errors import ConfigError

__all__ = [
    "DEFAULT_BACKUPS",
    "DEFAULT_MAX_BYTES",
    "AgentFilter",
    "JsonFormatter",
    "agent_of_thread",
    "bind_agent",
    "configure",
    "inherit_agent_threads",
    "text_formatter",
]

DEFAULT_MAX_BYTES = 10 * 1024 * 1024
"""A log file rotates when it would pass this size."""
DEFAULT_BACKUPS = 5
"""Rotated files kept beside the live one (``agent.log.1`` … ``agent.log.5``)."""

LogFormat = Literal["text", "json"]

_AGENT_ATTR = "tpmp_uav"
"""The attribute of a :class:`threading.Thread` naming the agent it works for."""


def bind_agent(uav: int | None, thread: threading.Thread | None = None) -> None:
    """Mark ``thread`` (default: the calling one) as working for UAV ``uav`` (None: no agent,
    the pump between two agents' calls)."""
    setattr(thread or threading.current_thread(), _AGENT_ATTR, uav)


def agent_of_thread(thread: threading.Thread | None = None) -> int | None:
    """The UAV ``thread`` (default: the calling one) works for, None if no agent's."""
    uav = getattr(thread or threading.current_thread(), _AGENT_ATTR, None)
    return uav if isinstance(uav, int) else None


def inherit_agent_threads() -> None:
    """From now on, a thread started by an agent's thread is that agent's too (idempotent).

    Process-global: it wraps :meth:`threading.Thread.__init__`, which is
    where a new thread still runs in its creator. Python 3.11 has no other
    hook that knows a thread's parent; only the multi-agent host calls this.
    """
    original: Callable[..., None] = threading.Thread.__init__
    if getattr(original, "tpmp_inherits", False):
        return

    def init(self: threading.Thread, *args: object, **kwargs: object) -> None:
        original(self, *args, **kwargs)
        uav = agent_of_thread()
        if uav is not None:
            bind_agent(uav, self)

    init.tpmp_inherits = True  # type: ignore[attr-defined]
    threading.Thread.__init__ = init  # type: ignore[method-assign]


class AgentFilter(logging.Filter):
    """Stamps ``record.uav`` with the logging thread's agent, else ``default``."""

    def __init__(self, default: int | None) -> None:
        super().__init__()
        self.default = default

    def filter(self, record: logging.LogRecord) -> bool:
        """Add ``uav`` (kept if the caller passed one in ``extra``); never drops a record."""
        if not hasattr(record, "uav"):
            uav = agent_of_thread()
            record.uav = self.default if uav is None else uav
        return True


class JsonFormatter(logging.Formatter):
    """One JSON object per record: time, level, logger, message, uav (and exc)."""

    def __init__(self, uav: int | None) -> None:
        super().__init__()
        self.uav = uav

    def format(self, record: logging.LogRecord) -> str:
        """The record as one line of JSON (newlines in the message are escaped)."""
        out: dict[str, object] = {
            "time": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
            "uav": getattr(record, "uav", self.uav),
        }
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, ensure_ascii=False)


class _TextFormatter(logging.Formatter):
    """The text layout, with the record's agent (``uav3``) or ``host``."""

    def __init__(self, uav: int | None) -> None:
        super().__init__("%(asctime)s %(agent)s %(name)s %(levelname)s %(message)s")
        self.uav = uav

    def format(self, record: logging.LogRecord) -> str:
        """The record as one line of text."""
        uav = getattr(record, "uav", self.uav)
        record.agent = "host" if uav is None else f"uav{uav}"
        return super().format(record)


def text_formatter(uav: int | None) -> logging.Formatter:
    """The plain-text layout: time, UAV (``uav3``, or ``host``), logger, level, message."""
    return _TextFormatter(uav)


def configure(
    uav: int | None,
    *,
    level: str = "INFO",
    fmt: LogFormat = "text",
    file: str | Path | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
    backups: int = DEFAULT_BACKUPS,
) -> list[logging.Handler]:
    """Replace the root logger's handlers with stderr (and ``file``, rotating); return them.

    ``uav`` names the records of threads that are no agent's (None: ``host``).

    :class:`~agent.errors.ConfigError` if the file cannot be opened or the
    rotation limits are out of range, before anything is flown.
    """
    if not 1024 <= max_bytes <= 1 << 40:
        raise ConfigError(f"--log-max-bytes {max_bytes}: expected 1024 … 2**40")
    if not 0 <= backups <= 1000:
        raise ConfigError(f"--log-backups {backups}: expected 0 … 1000")
    formatter = JsonFormatter(uav) if fmt == "json" else text_formatter(uav)
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if file is not None:
        try:
            handlers.append(
                logging.handlers.RotatingFileHandler(
                    file, maxBytes=max_bytes, backupCount=backups, encoding="utf-8"
                )
            )
        except OSError as e:
            raise ConfigError(f"--log-file {file}: cannot open: {e.strerror}") from None
    root = logging.getLogger()
    for h in root.handlers[:]:
        root.removeHandler(h)
        h.close()
    for h in handlers:
        h.setFormatter(formatter)
        h.addFilter(AgentFilter(uav))
        root.addHandler(h)
    root.setLevel(level)
    return handlers
