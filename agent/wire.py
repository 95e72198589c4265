"""Which key each message travels on, and whether a message fits the key it came on.

Pure functions beside :mod:`agent.keys`. Every message's key names its
sender; :func:`check_sender` refuses a message whose kind does not belong on
its key, or whose own ids (``uav``, ``src``, ``root``, ``dst``) contradict the
key's sender — so with access control on (only UAV ``i`` may put under
``uav/i/``), no UAV can speak for another. Whether the coordinator's
messages come from the current coordinator is the protocol's check: the
sender travels with the message (and whether a ``tp3_done``'s ``root`` is
its round's root).
"""

from __future__ import annotations

from agent.keys import Keys, Sender
from agent.messages import (
    Alarm,
    Command,
    Decision,
    Event,
    HelpReply,
    HelpRequest,
    InView,
    JoinRequest,
    Leaving,
    Message,
    Reconfigure,
    RoundStart,
    Routes,
    State,
    TargetStatus,
    Tp3Done,
)

__all__ = ["check_sender", "key_of"]

_PLAN = (RoundStart, Tp3Done, Decision, Leaving, JoinRequest)

_LEAF: dict[str, tuple[type, ...]] = {
    "state": (State,),
    "summary": (State,),
    "routes": (Routes,),
    "plan": _PLAN,
    "targets": (TargetStatus,),
    "events": (Event, Alarm),
    "inbox": (HelpRequest, HelpReply),
    "command": (Command,),
    "reconfigure": (Reconfigure,),
    "in_view": (InView,),
}
"""The message kinds each key leaf carries."""


def key_of(keys: Keys, msg: Message, me: int) -> tuple[str, bool]:
    """The key UAV ``me`` broadcasts ``msg`` on, and whether it is bulk (may be dropped).

    Examples
    --------
    >>> from agent.messages import Tp3Done
    >>> key_of(Keys("demo"), Tp3Done(r=1, root=4, ok=True), 2)
    ('tpmp/demo/uav/2/plan', False)
    """
    if isinstance(msg, State):
        return keys.state(me), True
    if isinstance(msg, Routes):
        return keys.routes(me), True
    if isinstance(msg, _PLAN):
        return keys.plan(me), False
    if isinstance(msg, TargetStatus):
        return keys.targets(me), False
    if isinstance(msg, Alarm):
        return keys.events(me), False  # an alarm holds the swarm: never dropped
    if isinstance(msg, Event):
        return keys.events(me), True
    if isinstance(msg, InView):
        return keys.in_view(me), False  # once per UAV and target: rare, and never dropped
    raise ValueError(f"{type(msg).__name__} is not broadcast by a UAV")


def _own_ids(msg: Message) -> list[int]:
    """The UAV ids a message claims as its sender's."""
    if isinstance(msg, State | Routes | Leaving | JoinRequest | Alarm | InView):
        return [msg.uav]
    if isinstance(msg, Event):
        return [] if msg.uav is None else [msg.uav]
    if isinstance(msg, HelpRequest | HelpReply):
        return [msg.src]
    if isinstance(msg, Tp3Done):
        return [msg.root]  # only its root sends it (nobody repeats it for another)
    return []


def check_sender(key: str, sender: Sender, msg: Message, me: int | None) -> str | None:
    """Why ``msg`` may not arrive on ``key`` from ``sender`` (to ``me``), or None if it may.

    Examples
    --------
    >>> from agent.messages import JoinRequest, Command
    >>> k = Keys("demo")
    >>> join = JoinRequest(t=1.0, uav=3, x=0.0, y=0.0)
    >>> check_sender(k.plan(3), 3, join, 0) is None
    True
    >>> check_sender(k.plan(2), 2, join, 0)
    'join names UAV 3 but came from UAV 2'
    >>> check_sender(k.plan(2), 2, Command(cmd="hold"), 0)
    'a command does not belong on .../plan'
    >>> check_sender(k.plan(3), 3, join, 3)
    "join under UAV 3's own key from another session: someone else holds its certificate"
    """
    leaf = key.rsplit("/", 2)[-2] if "/inbox/" in key else key.rsplit("/", 1)[-1]
    name = type(msg).__name__
    tag = type(msg).__struct_config__.tag
    if not isinstance(msg, _LEAF.get(leaf, ())):
        return f"a {tag} does not belong on .../{leaf}"
    if sender is None:
        return f"{name} on a key of no one"
    if isinstance(msg, Command | Reconfigure):
        ok = isinstance(sender, str)
        return None if ok else f"a {tag} from UAV {sender}, not a ground station"
    if not isinstance(sender, int):
        return f"a {tag} from {sender}, not a UAV"
    if sender == me:  # the bus hears other sessions only: this is not our own put
        return (
            f"{tag} under UAV {me}'s own key from another session: "
            "someone else holds its certificate"
        )
    for uav in _own_ids(msg):
        if uav != sender:
            return f"{tag} names UAV {uav} but came from UAV {sender}"
    if isinstance(msg, HelpRequest | HelpReply) and me is not None and msg.dst != me:
        return f"{tag} for UAV {msg.dst} in the inbox of UAV {me}"
    return None
