"""Test-wide settings: the same hypothesis examples on every run, and the CPU phase's guard.

A gate that fails at random blocks work for nothing, so property tests are
derandomized by default (each test's examples come from its own name). Set
``TPMP_HYPOTHESIS=explore`` to search fresh examples, as when chasing a bug;
anything it finds belongs pinned with ``@example``.

``scripts/test`` runs the suite in two phases: the tests marked ``live``
(real processes, sockets, Zenoh sessions, wall-clock flight) one at a time,
and all the others, pure computation, on every core
(``TPMP_TEST_PHASE=cpu``, pytest-xdist). In the CPU phase a test that
reaches for a process, a socket or a Zenoh session fails at once with
:class:`NotLive`: it belongs in the live phase, where it cannot compete for
the cores with a flying swarm's timing.
"""

from __future__ import annotations

import os
import socket
import subprocess
from collections.abc import Iterator
from typing import Any, NoReturn

import pytest
from _pytest.doctest import DoctestItem
from hypothesis import settings

settings.register_profile("gate", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile("explore" if os.environ.get("TPMP_HYPOTHESIS") == "explore" else "gate")


class NotLive(BaseException):
    """A test of the CPU phase reached for a process, a socket or Zenoh: mark it ``live``.

    A BaseException, so that no ``except Exception`` in the code under test
    hides it.
    """


def _refuse(what: str) -> Any:
    def refuse(*args: object, **kwargs: object) -> NoReturn:
        raise NotLive(
            f"{what} in the CPU phase (TPMP_TEST_PHASE=cpu): "
            "mark the test module with pytest.mark.live"
        )

    return refuse


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A doctest is live when its module's ``pytestmark`` says so, as a test function is."""
    for item in items:
        if isinstance(item, DoctestItem) and item.dtest is not None:
            marks = item.dtest.globs.get("pytestmark", [])
            marks = marks if isinstance(marks, list) else [marks]
            if any(getattr(m, "name", None) == "live" for m in marks):
                item.add_marker(pytest.mark.live)


def _arm() -> list[tuple[object, str, object]]:
    """Refuse processes, sockets and Zenoh sessions; returns what to put back."""
    saved: list[tuple[object, str, object]] = []

    def swap(owner: object, name: str, what: str) -> None:
        saved.append((owner, name, getattr(owner, name)))
        setattr(owner, name, _refuse(what))

    swap(subprocess.Popen, "__init__", "a process")
    swap(os, "fork", "a fork")
    for name in ("bind", "connect", "connect_ex", "sendto"):
        swap(socket.socket, name, f"a socket ({name})")
    try:
        import zenoh
    except ImportError:  # pragma: no cover - zenoh is a dependency
        return saved
    swap(zenoh, "open", "a Zenoh session")
    return saved


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item) -> Iterator[None]:
    """In the CPU phase, each test runs (fixtures included) with the guard armed."""
    if os.environ.get("TPMP_TEST_PHASE") != "cpu":
        yield
        return
    saved = _arm()
    try:
        yield
    finally:
        for owner, name, value in reversed(saved):
            setattr(owner, name, value)
