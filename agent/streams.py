"""Which telemetry the agent asks the autopilot for, and making sure it comes.

Stock ArduCopter streams nothing but HEARTBEAT until asked, so the agent
never relies on defaults. :class:`StreamKeeper` is sans-IO: it is told what
arrived (:meth:`~StreamKeeper.seen`) and when the link restarted
(:meth:`~StreamKeeper.restart`: connect, a link gap, a reboot) and answers
which requests to send now (:meth:`~StreamKeeper.requests`). Each message is
asked for with SET_MESSAGE_INTERVAL (what MAVSDK does) every
:data:`RETRY_S` until it arrives; from the second try on, also with
REQUEST_DATA_STREAM for its stream group (what MAVProxy does), which covers
an autopilot that refuses the interval command or ignores it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = [
    "OPTIONAL_TRIES",
    "RETRY_S",
    "STALE_S",
    "DataStream",
    "Interval",
    "Stream",
    "StreamKeeper",
    "streams_for",
]

log = logging.getLogger("tpmp.mavlink")

RETRY_S = 2.0
"""A requested message that has not arrived is asked for again this often."""

STALE_S = 3.0
"""A required message that arrived once and then stopped for this long (while heartbeats
come: a quick reboot, a ground station changing rates) is asked for again."""

OPTIONAL_TRIES = 5
"""An optional message is asked for this many times, then done without (the autopilot
may not have it: SYSTEM_TIME without GPS time, an EKF report of another firmware)."""


@dataclass(frozen=True, slots=True)
class Stream:
    """One message the agent wants, how often, and whether start-up needs it."""

    msg_id: int
    hz: float
    required: bool
    group: int
    """MAV_DATA_STREAM group for REQUEST_DATA_STREAM (ArduPilot's grouping)."""

    @property
    def name(self) -> str:
        """The message's name."""
        return str(mav.mavlink_map[self.msg_id].msgname)


@dataclass(frozen=True, slots=True)
class Interval:
    """Send SET_MESSAGE_INTERVAL(msg_id, 1e6 / hz)."""

    msg_id: int
    hz: float


@dataclass(frozen=True, slots=True)
class DataStream:
    """Send REQUEST_DATA_STREAM(stream, hz, start)."""

    stream: int
    hz: int


_POS, _EXT = mav.MAV_DATA_STREAM_POSITION, mav.MAV_DATA_STREAM_EXTENDED_STATUS
_EXTRA3 = mav.MAV_DATA_STREAM_EXTRA3


def streams_for(position_hz: float, estimator_msg: int | None) -> tuple[Stream, ...]:
    """The messages the agent relies on; ``estimator_msg`` is the flavour's EKF report."""
    out = [
        Stream(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, position_hz, True, _POS),
        Stream(mav.MAVLINK_MSG_ID_SYS_STATUS, 2.0, True, _EXT),
        Stream(mav.MAVLINK_MSG_ID_GPS_RAW_INT, 2.0, True, _EXT),
        Stream(mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0, False, _EXT),
        Stream(mav.MAVLINK_MSG_ID_HOME_POSITION, 0.5, False, _EXT),
        Stream(mav.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0, False, _EXTRA3),
    ]
    if estimator_msg is not None:
        out.append(Stream(estimator_msg, 2.0, False, _EXTRA3))
    return tuple(out)


class StreamKeeper:
    """Track requested messages until each arrives; restart after gaps and reboots."""

    def __init__(self, streams: tuple[Stream, ...]) -> None:
        self.streams = streams
        self._by_id = {s.msg_id: s for s in streams}
        self.ids = frozenset(self._by_id)
        """The ids of the messages asked for."""
        self._seen: dict[int, float] = {}
        self._tries: dict[int, int] = {}
        self._next: float | None = None
        self._force = False
        self.restarts = 0
        """How often the requests started over (connect counts as the first)."""

    def restart(self, now: float) -> None:
        """The link (re)started: ask for everything again, now."""
        self._seen.clear()
        self._tries.clear()
        self._next = now
        self._force = True  # one full round even if some arrive first (rates may have reset)
        self.restarts += 1

    def seen(self, msg_id: int, now: float) -> None:
        """A message arrived."""
        if msg_id in self._by_id:
            self._seen[msg_id] = now

    def missing(self, *, required_only: bool = False) -> list[Stream]:
        """Requested messages that have not arrived since the last restart."""
        return [
            s
            for s in self.streams
            if s.msg_id not in self._seen and (s.required or not required_only)
        ]

    def requests(self, now: float, *, messages_only: bool = False) -> list[Interval | DataStream]:
        """The requests due now (empty between retries or when everything arrived).

        ``messages_only``: no commands (the vehicle was taken over), REQUEST_DATA_STREAM only.
        """
        if self._next is None:
            return []
        stale = [
            s.name
            for s in self.streams
            if s.required and s.msg_id in self._seen and now - self._seen[s.msg_id] > STALE_S
        ]
        if stale:
            log.warning("%s stopped arriving: asking for telemetry again", ", ".join(stale))
            self.restart(now)
        if now < self._next:
            return []
        self._next = now + RETRY_S
        out: list[Interval | DataStream] = []
        groups: dict[int, float] = {}
        wanted = list(self.streams) if self._force else self.missing()
        self._force = False
        for s in wanted:
            tries = self._tries.get(s.msg_id, 0)
            if not s.required and tries >= OPTIONAL_TRIES:
                continue
            self._tries[s.msg_id] = tries + 1
            if not messages_only:
                out.append(Interval(s.msg_id, s.hz))
            if tries >= 1 or messages_only:
                groups[s.group] = max(groups.get(s.group, 0.0), s.hz)
        out += [DataStream(g, max(1, round(hz))) for g, hz in sorted(groups.items())]
        return out
