"""One agent's swarm protocol, sans-IO: :class:`SwarmProtocol` and the values it trades in.

Modules: :mod:`.states` (the state enums and the one transition table),
:mod:`.actions` (what the protocol asks its adapters to do), :mod:`.records`
(plain records and the :class:`Snapshot`), :mod:`.view` (the shared view of
the swarm), :mod:`.decisions` (the decision builder), :mod:`.checks` (the check
before flying), and the parts composed over the view: :mod:`.backing`,
:mod:`.targets`, :mod:`.topology` (§5), :mod:`.membership` (this UAV's own
leave and join), :mod:`.rounds` and :mod:`.coordinator` (the motions it
plans, :mod:`.motions`), :mod:`.commands` (the ground station's),
:mod:`.participant`, :mod:`.inbox` (messages), :mod:`.inputs` (the flight
layer's reports); :mod:`.core` holds the facade and the timers.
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
