"""Reading ns-3's routing-table printouts and the route checks of Fig. 18, without ns-3."""

from __future__ import annotations

import pytest

from experiments.network.analysis import table_stats
from experiments.network.sim import Channel, NetworkRun, parse_tables

# Verbatim ns-3 3.44 printouts (PrintRoutingTableAllAt) of one node per protocol.
STATIC = """\
Node: 0, Time: +12s, Local time: +12s, Ipv4StaticRouting table
Destination     Gateway         Genmask         Flags Metric Ref    Use Iface
127.0.0.0       0.0.0.0         255.0.0.0       U     0      -      -   0
10.1.0.0        0.0.0.0         255.255.0.0     U     0      -      -   1
10.1.0.2        10.1.0.2        255.255.255.255 UHS   0      -      -   1
10.1.0.3        10.1.0.2        255.255.255.255 UHS   0      -      -   1

"""
OLSR = """\
Node: 1, Time: +12s, Local time: +12s, OLSR Routing table
Destination     NextHop         Interface       Distance
10.1.0.1        10.1.0.1        1               1
10.1.0.3        10.1.0.3        1               1

HNA Routing Table: empty

"""
AODV = """\
Node: 2; Time: +14s, Local time: +14s, AODV Routing table

AODV Routing table
Destination     Gateway         Interface       Flag            Expire          Hops
10.1.0.1        10.1.0.2        10.1.0.3        UP              +2.1s           2
10.1.0.2        10.1.0.2        10.1.0.3        IN_SEARCH       +2s             1
10.1.255.255    10.1.255.255    10.1.0.3        UP              +9.2e+09s       1
127.0.0.1       127.0.0.1       127.0.0.1       UP              +9.2e+09s       1

"""
IDS = [10, 20, 30]


def test_parse_tables_reads_each_protocols_printout() -> None:
    snaps = parse_tables(STATIC + OLSR + AODV, IDS, offset_s=10.0)
    assert snaps == [
        (2.0, {10: {20: 20, 30: 20}, 20: {10: 10, 30: 30}}),
        (4.0, {30: {10: 20}}),
    ]


def test_parse_tables_of_nothing() -> None:
    assert parse_tables("", IDS) == []


WP = {0: [(0.0, 0.0, 0.0)], 1: [(0.0, 60.0, 0.0)], 2: [(0.0, 120.0, 0.0)]}


def test_table_stats_counts_loops_and_holes() -> None:
    tables = {0: {1: 1, 2: 1}, 1: {0: 0, 2: 0}, 2: {}}
    st = table_stats([(0.0, tables)], WP, on_demand=False)
    # 0->2 and 1->2 loop, 2->0 and 2->1 have no entry, 0->1 and 1->0 are fine.
    assert (st.checked, st.cyclic, st.missing) == (6, 2, 2)
    assert st.entries == 4 and st.max_distance_m == 60.0


def test_on_demand_checks_only_pairs_in_an_endpoints_table() -> None:
    tables = {0: {1: 1}, 1: {}, 2: {}}
    st = table_stats([(0.0, tables)], WP, on_demand=True)
    assert (st.checked, st.missing) == (2, 1)  # 0->1 ok, 1->0 missing; pairs with 2 unchecked
    assert (st.checked_at_source, st.missing_at_source) == (1, 0)  # only 0->1


def test_distances_follow_the_motion() -> None:
    moving = {0: [(0.0, 0.0, 0.0), (10.0, 0.0, 0.0)], 1: [(0.0, 50.0, 0.0), (10.0, 150.0, 0.0)]}
    st = table_stats([(0.0, {0: {1: 1}}), (10.0, {0: {1: 1}})], moving, on_demand=False)
    assert st.distance_sum_m == pytest.approx(200.0)
    assert st.beyond == {80.0: 1, 90.0: 1, 100.0: 1}
    assert st.histogram == {10: 1, 30: 1}


def test_matched_channels_equalize_the_loss_at_80_m() -> None:
    base = Channel()
    assert base.matched("log3-friis") == base
    assert base.matched("nlos").tx_power_dbm > base.matched("log-distance").tx_power_dbm
    slow = Channel(tx_power_dbm=-15.0, frame_retry_limit=2)
    assert slow.matched("nlos").frame_retry_limit == 2
    assert slow.matched("nlos").tx_power_dbm - base.matched("nlos").tx_power_dbm == pytest.approx(
        6.1
    )
    with pytest.raises(ValueError, match="unknown channel"):
        Channel(model="fog")


def test_static_run_needs_tables() -> None:
    with pytest.raises(ValueError, match="tables"):
        NetworkRun("static", {0: [(0.0, 0.0, 0.0)]}, [])
    with pytest.raises(ValueError, match="unknown protocol"):
        NetworkRun("dsdv", {0: [(0.0, 0.0, 0.0)]}, [])
