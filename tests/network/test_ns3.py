"""A tiny §7.4 configuration in real ns-3 (K = 5, 10 s, each protocol); skipped without the extra.

One ``tpmp experiment network`` call in a spawned worker: the calibration at
three distances, then static, OLSR and AODV on the same motion and traffic.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import pytest

from experiments import network
from experiments.network.motion import Flow
from experiments.network.sim import (
    CHANNEL_MODELS,
    Channel,
    NetworkRun,
    run_calibration,
    run_network,
)
from planner import Topology

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        importlib.util.find_spec("ns") is None,
        reason="ns-3 bindings not installed (pip install -e '.[ns3]')",
    ),
]


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("network")
    p = argparse.ArgumentParser()
    network.add_arguments(p)
    args = p.parse_args(
        ["--sizes", "5", "--duration", "10", "--motions", "tpmp-fixed", "--workers", "1",
         "--calibration-s", "20", "--calibration-step", "50", "--out", str(d)]
    )  # fmt: skip
    assert network.run(args) == 0
    return d


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_every_protocol_ran_on_the_same_traffic(out: Path) -> None:
    rows = {r["protocol"]: r for r in _rows(out / "runs.csv")}
    assert set(rows) == {"static", "olsr", "aodv"}
    assert len({r["offered"] for r in rows.values()}) == 1
    assert int(rows["static"]["tx"]) == int(rows["static"]["offered"]) > 0  # no source blocked
    assert all(int(r["tx"]) <= int(r["offered"]) for r in rows.values())
    assert all(int(r["rx"]) > 0 for r in rows.values())


def test_static_routes_are_the_trees_and_lose_nothing(out: Path) -> None:
    st = next(r for r in _rows(out / "runs.csv") if r["protocol"] == "static")
    snapshots = 10 // 2 + 1
    assert int(st["entries"]) == 5 * 4 * snapshots  # every UAV has a route to every other
    assert int(st["cyclic"]) == int(st["missing"]) == 0
    assert float(st["max_next_hop_m"]) <= 70.0 + 1e-6  # next hops are Ẽ neighbours
    assert float(st["loss"]) == 0.0


def test_calibration_loses_more_with_distance(out: Path) -> None:
    cal = _rows(out / "calibration.csv")
    assert [float(r["distance_m"]) for r in cal] == [50.0, 100.0, 150.0]
    loss = [float(r["loss"]) for r in cal]
    assert loss[0] < 0.01 and loss[1] > loss[0] and loss[2] > 0.9


def test_outputs_written(out: Path) -> None:
    for name in (
        "calibration.png",
        "network.png",
        "distances.png",
        "summary.csv",
        "comparison.csv",
    ):
        assert (out / name).stat().st_size > 0


def test_replot_merges_earlier_folders(out: Path, tmp_path: Path) -> None:
    p = argparse.ArgumentParser()
    network.add_arguments(p)
    args = p.parse_args(["--replot", str(out), str(out), "--out", str(tmp_path)])
    assert network.run(args) == 0
    once = {r["protocol"]: r for r in _rows(out / "summary.csv")}
    twice = {r["protocol"]: r for r in _rows(tmp_path / "summary.csv")}
    for proto, r in twice.items():
        assert int(r["runs"]) == 2 * int(once[proto]["runs"])
        assert float(r["loss"]) == pytest.approx(float(once[proto]["loss"]))
    counts = sum(int(r["count"]) for r in _rows(tmp_path / "distances.csv"))
    assert counts == 2 * sum(int(r["count"]) for r in _rows(out / "distances.csv"))


@pytest.fixture(scope="module")
def pool() -> Iterator[ProcessPoolExecutor]:
    """One spawned ns-3 worker for the direct simulations below."""
    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as ex:
        yield ex


def test_static_routes_follow_a_topology_switch(pool: ProcessPoolExecutor) -> None:
    """TPMP-recfg's switch: Ẽ = 0-1-2 until 5 s, then 0-2-1; 0 -> 1 goes direct, then via 2."""
    still = {0: [(0.0, 0.0, 0.0)], 1: [(0.0, 50.0, 0.0)], 2: [(0.0, 25.0, 40.0)]}
    before = Topology([0, 1, 2], [(0, 1), (1, 2)]).routing_tables()
    after = Topology([0, 1, 2], [(0, 2), (2, 1)]).routing_tables()
    spec = NetworkRun(
        "static", still, [Flow(0, 1, 0.0, 10.0)], [(0.0, before), (5.0, after)], duration_s=10.0
    )
    st = pool.submit(run_network, spec).result()
    assert st.rx_packets == st.tx_packets == 68
    assert 30 <= st.forwarded <= 38  # about the half sent after the switch, one relay each
    tables = dict(st.snapshots)
    assert tables[4.0][0][1] == 1 and tables[6.0][0][1] == 2


@pytest.mark.parametrize("model", CHANNEL_MODELS)
def test_every_channel_model_carries_a_short_link_and_not_a_long_one(
    pool: ProcessPoolExecutor, model: str
) -> None:
    """Figs. 16-17's models, matched at 80 m: a 60 m link works, a 200 m one does not."""
    ch = Channel().matched(model)
    tx, rx = pool.submit(run_calibration, 60.0, 20.0, ch).result()
    assert rx >= 0.9 * tx > 0
    tx, rx = pool.submit(run_calibration, 200.0, 20.0, ch).result()
    assert rx <= 0.1 * tx
