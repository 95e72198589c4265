"""The recovery's backing: one coordinator per topology version, a majority needed (session 10).

A quorum counted from one's own view is no majority's agreement when views
differ (a swarm healing link by link after a total partition): two
coordinators could each hear "a majority" sharing one member and decide
conflicting recoveries. Each member therefore backs one coordinator per
topology version (``State.backs``), and a coordinator decides a recovery
only with a majority of Ẽ backing it (``docs/interpretations.md``, "One
backing per version").
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

from agent.messages import State
from agent.protocol.states import Membership
from agent.protocol.view import SwarmView

__all__ = ["Backing"]


@dataclass(eq=False, repr=False)
class Backing:
    """The backing this UAV gives, the backing a coordinator holds, and who moved on."""

    view: SwarmView

    def __post_init__(self) -> None:
        self.backs = -1
        """Whom this UAV backs for the recovery from ``version`` (-1: nobody; :meth:`back`)."""
        self.backs_version = 0
        self._backing_idle_since: float | None = None
        self._unbacked_until = -math.inf  # a backing released: no other until then
        self.backed_here: set[int] = set()
        """Every coordinator this UAV backed at ``backs_version``: any may have decided on it."""

    def voters(self) -> int:
        """Members of Ẽ whose backing counts: all but those that announced their leave."""
        return sum(1 for u in self.view.topo.ids if u not in self.view.gone or u in self.view.lost)

    def back(self, now: float) -> None:
        """Bring ``backs`` up to date: set once per topology version, kept, released late.

        Set to the coordinator our view names when a recovery is first needed
        here (a member gone at our version) and we hear a quorum; alone in a
        partition we back nobody (a backing given there would be kept, and no
        coordinator could ever gather a majority). Kept until a decision
        changes our version: a UAV backs one coordinator per version, so two
        coordinators can never both hold a majority's backing. Released only
        after ``leave_timeout_s`` in which no recovery by the UAV backed is
        pending in our view (nothing gone, or another coordinator named: the
        one backed is unheard, or a lower id is heard again); then nobody is
        backed for twice ``neighbor_timeout_s``, so that the coordinator
        released can no longer count a fresh state of ours backing it when we
        back another. A decision it made on our backing is accepted meanwhile
        and after (:attr:`backed_here`); what stays open is the decision of a
        coordinator we lost for that long just after it decided
        (``docs/interpretations.md``, "One backing per version").
        """
        if self.backs_version != self.view.version:
            self.backs, self.backs_version, self._backing_idle_since = -1, self.view.version, None
            self._unbacked_until = -math.inf
            self.backed_here.clear()
        if self.backs >= 0:
            if self.view.gone and self.view.coordinator == self.backs:
                self._backing_idle_since = None
            elif self._backing_idle_since is None:
                self._backing_idle_since = now
            elif now - self._backing_idle_since > self.view.cfg.timing.leave_timeout_s:
                self.backs, self._backing_idle_since = -1, None
                self._unbacked_until = now + 2 * self.view.cfg.timing.neighbor_timeout_s
        if (
            self.backs < 0
            and now >= self._unbacked_until
            and self.view.gone
            and self.view.st.membership is Membership.MEMBER
            and self.view.me not in self.view.gone
            and self.view.quorum()
        ):
            self.backs = self.view.coordinator
            self.backed_here.add(self.backs)

    def backed(self, now: float) -> bool:
        """True while we back ourselves and, with the members whose fresh state backs us, are
        more than half of :meth:`voters`: a recovery needs a majority's explicit backing.

        A fresh state is one heard within ``neighbor_timeout_s``, at our topology
        version. This implies :meth:`.view.SwarmView.quorum`: a partition's minority
        decides nothing.
        """
        if self.backs != self.view.me:
            return False
        n = 1 + sum(
            1
            for u, st in self._fresh(now)
            if u not in self.view.gone
            and st.backs == self.view.me
            and st.version == self.view.version
        )
        return 2 * n > self.voters()

    def ahead(self) -> list[int]:
        """Members whose latest state reports a later topology version than ours.

        We missed a decision (a partition's other side recovered, maybe without
        us): until it reaches us we resume nothing, or we would decide under a
        topology the swarm has left.
        """
        v = self.view.version
        return [u for u, st in self.view.states.items() if st.version > v and u in self.view.topo]

    def moved_on(self, version: int, now: float) -> bool:
        """True if more than half of :meth:`voters` report, fresh, topology ``version`` or later.

        A decision we missed, taken by a coordinator that is not ours (one that
        removed us, say): the majority flies it, so we take it too.
        """
        n = sum(1 for _, st in self._fresh(now) if st.version >= version)
        return 2 * n > self.voters()

    def _fresh(self, now: float) -> Iterator[tuple[int, State]]:
        """The other members of Ẽ and their latest states, heard within ``neighbor_timeout_s``."""
        fresh = self.view.cfg.timing.neighbor_timeout_s
        for u in self.view.topo.ids:
            st = self.view.states.get(u)
            if (
                u != self.view.me
                and st is not None
                and now - self.view.heard.get(u, -math.inf) <= fresh
            ):
                yield u, st
