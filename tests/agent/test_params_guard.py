"""ParamGuard puts the owner's values back, and does not wait on an autopilot that is gone."""

from __future__ import annotations

from agent.errors import LinkError
from agent.params import ParamGuard


class FakeLink:
    """Parameters in a dict; ``gone`` makes every write time out and the heartbeat stop."""

    def __init__(self) -> None:
        self.values = {"A": 1.0, "B": 2.0, "C": 3.0}
        self.gone = False
        self.writes: list[str] = []

    def get_param(self, name: str, *, timeout_s: float = 3.0) -> float:
        return self.values[name]

    def set_param(self, name: str, value: float, *, timeout_s: float = 3.0) -> None:
        self.writes.append(name)
        if self.gone:
            raise LinkError(f"parameter {name} was not echoed")
        self.values[name] = value

    def alive(self) -> bool:
        return not self.gone


def test_values_come_back_in_full_while_the_autopilot_answers() -> None:
    link = FakeLink()
    guard = ParamGuard(link)
    guard.set("A", 10.0)
    guard.set("B", 20.0)
    guard.set("A", 11.0)  # the first value is the owner's
    assert guard.restore() == []
    assert link.values == {"A": 1.0, "B": 2.0, "C": 3.0}


def test_a_silent_autopilot_costs_one_timeout_not_one_per_parameter() -> None:
    link = FakeLink()
    guard = ParamGuard(link)
    for name in "ABC":
        guard.set(name, 0.0)
    link.writes.clear()
    link.gone = True
    assert guard.restore() == ["A", "B", "C"]  # all reported as not restored
    assert link.writes == ["A"]  # but only one waited for


def test_the_fences_parameters_wait_for_restore_fence_and_come_back_in_order() -> None:
    link = FakeLink()
    guard = ParamGuard(link)
    guard.set("A", 10.0, fence=True)  # FENCE_TYPE
    guard.set("B", 20.0)  # MPC_XY_VEL_MAX
    guard.remember("C", fence=True)  # FENCE_ENABLE, changed by a command
    link.values["C"] = 30.0
    link.writes.clear()
    assert guard.restore() == [] and link.writes == ["B"], "the fence's are held back"
    assert link.values == {"A": 10.0, "B": 2.0, "C": 30.0}
    assert guard.held() == ["A", "C"]
    link.writes.clear()
    assert guard.restore_fence() == []
    assert link.writes == ["A", "C"], "the type before the enable"
    assert link.values == {"A": 1.0, "B": 2.0, "C": 3.0} and guard.held() == []


def test_a_fence_parameter_not_restored_stops_the_rest() -> None:
    """FENCE_ENABLE back on over a FENCE_TYPE still the agent's would be half restored."""

    class RefusesA(FakeLink):
        def set_param(self, name: str, value: float, *, timeout_s: float = 3.0) -> None:
            if name == "A" and value == 1.0:
                self.writes.append(name)
                raise LinkError("parameter A was not echoed")
            super().set_param(name, value, timeout_s=timeout_s)

    link = RefusesA()
    guard = ParamGuard(link)
    guard.set("A", 10.0, fence=True)
    guard.set("C", 30.0, fence=True)
    link.writes.clear()
    assert guard.restore_fence() == ["A", "C"]
    assert link.writes == ["A"] and link.values["C"] == 30.0
