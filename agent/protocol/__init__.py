"""One agent's swarm protocol, sans-IO: :class:`SwarmProtocol` and the values it trades in.

Modules: :mod:`.states` (the state enums and the one transition table),
:mod:`.actions` (what the protocol asks its adapters to do), :mod:`.view`
(the shared view of the swarm and its snapshot), :mod:`.decisions` (the
decision builder and the check before flying), :mod:`.topology` (§5),
:mod:`.coordinator` (and how its rounds end, :mod:`.rounds`; the motions it
plans, :mod:`.motions`), :mod:`.participant`, :mod:`.inbox` (messages and
commands), :mod:`.inputs` (the flight layer's reports) and :mod:`.core`
(the timers, and the class itself).
"""

from __future__ import annotations

from agent.protocol.actions import (
    Action,
    Compute,
    Depart,
    Fly,
    Hold,
    Land,
    Launch,
    Leg,
    Log,
    Publish,
    Release,
    Send,
    Stop,
)
from agent.protocol.core import SwarmProtocol
from agent.protocol.inbox import Sender
from agent.protocol.records import Snapshot
from agent.protocol.states import HoldCause, Membership, Motion, Phase, RoundPhase

__all__ = [
    "Action",
    "Compute",
    "Depart",
    "Fly",
    "Hold",
    "HoldCause",
    "Land",
    "Launch",
    "Leg",
    "Log",
    "Membership",
    "Motion",
    "Phase",
    "Publish",
    "Release",
    "RoundPhase",
    "Send",
    "Sender",
    "Snapshot",
    "Stop",
    "SwarmProtocol",
]
