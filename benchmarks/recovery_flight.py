"""Recovery in the flying swarm: from a failure to the recovered topology, on the mock.

    python -m benchmarks.recovery_flight [--uavs 10] [--runs 3] [--fault agent|vehicle]

Each run starts ``tpmp sitl`` and one ``tpmp agent`` per UAV (the full stack,
as ``tpmp demo``), sends one far target, and three seconds into its plan kills
an inner UAV: ``agent`` is a SIGKILL of its agent process (its liveliness token
drops after the Zenoh lease), ``vehicle`` kills its mock vehicle (its agent
notices the silent autopilot after ``autopilot_fail_s`` and announces its
departure). Printed per run, in seconds after the kill: every other UAV holding
(detection), the recovery decision (the swarm at rest, Alg. 5 planned), and the
switch to the new topology (the recovery move flown), with the links formed
and the longest edge in force in the mock's ground truth.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

from agent.messages import Decision, State, TargetSubmit
from experiments.scenario import generate
from gcs.local import LocalSwarm
from gcs.session import Session

Row = dict[str, float]


def one_run(k: int, seed: int, fault: str, workdir: Path) -> Row:
    """One swarm, one failure; the milestones in seconds after the kill."""
    sc = generate(k, 0, seed, size_m=400.0)
    topo = sc.topology
    victim = max(u for u in topo.ids if topo.degree(u) >= 2 and u != min(topo.ids))
    with LocalSwarm(sc, workdir) as swarm, Session(swarm.info) as gcs:
        heard: list[tuple[float, object]] = []

        def pump(seconds: float) -> None:
            for t, _, msg, _ in gcs.drain(seconds):
                if msg is not None:
                    heard.append((t, msg))

        def wait(pred: object, timeout_s: float, what: str) -> None:
            end = time.time() + timeout_s
            while not pred():  # type: ignore[operator]
                if time.time() > end:
                    raise RuntimeError(f"timed out waiting for {what}\n{swarm.log_tails()}")
                pump(0.1)

        def states() -> dict[int, State]:
            return {m.uav: m for _, m in heard if isinstance(m, State)}

        members = set(topo.ids)
        wait(
            lambda: members <= set(states()) and all(states()[u].phase == "ready" for u in members),
            180,
            "formation",
        )
        far = max(sc.positions.values(), key=lambda p: math.hypot(*p))
        reply = gcs.submit(TargetSubmit(x=far[0] + 250.0, y=far[1] + 150.0))
        decided: list[Decision] = []

        def plan_running() -> bool:
            decided[:] = [
                m
                for _, m in heard
                if isinstance(m, Decision)
                and m.target_id == reply.target_id
                and m.outcome == "committed"
            ]
            return bool(decided) and time.time() > decided[0].t_dep + 3.0

        wait(plan_running, 120, "the plan under way")
        t_kill = time.time()
        if fault == "agent":
            swarm.kill_agent(victim)
        else:
            swarm.fault(victim, "kill")

        def change() -> Decision | None:
            return next(
                (m for _, m in heard if isinstance(m, Decision) and m.outcome == "topology"), None
            )

        def holding() -> bool:
            return all(
                s.phase == "hold" and s.t > t_kill
                for u, s in states().items()
                if u in members - {victim}
            )

        wait(lambda: holding() or change() is not None, 60, "everyone holding")
        t_hold = time.time()
        wait(lambda: change() is not None, 90, "the recovery decision")
        d = change()
        assert d is not None
        t_decided = next(t for t, m in heard if m is d)
        wait(lambda: time.time() > d.t_switch + 1.0, 60, "the switch")
        latest: dict[int, tuple[float, float]] = {}
        longest = 0.0
        old = [e for e in topo.edges if victim not in e]
        for t, u, x, y in sorted(swarm.truth.samples):
            latest[u] = (x, y)
            edges = old if t < d.t_switch else [tuple(e) for e in d.edges]
            for a, b in edges:
                if a in latest and b in latest and t >= t_kill - 5:
                    longest = max(longest, math.dist(latest[a], latest[b]))
        return {
            "victim": victim,
            "hold_s": t_hold - t_kill,
            "decision_s": t_decided - t_kill,
            "recovered_s": d.t_switch - t_kill,
            "move_s": d.t_switch - d.t_dep,
            "links": len(d.edges) - len(old),
            "longest_m": longest,
        }


def main() -> None:
    """Run and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--fault", choices=["agent", "vehicle"], default="agent")
    args = ap.parse_args()
    rows = []
    print(f"K = {args.uavs}, failure = {args.fault} (times in s after the kill)")
    print(
        f"{'run':>3} {'UAV':>4} {'hold':>6} {'decided':>8} {'recovered':>10} {'move':>6} "
        f"{'links':>6} {'longest m':>10}"
    )
    for run in range(args.runs):
        with tempfile.TemporaryDirectory() as tmp:
            r = one_run(args.uavs, 100 + run, args.fault, Path(tmp))
        rows.append(r)
        print(
            f"{run:>3} {int(r['victim']):>4} {r['hold_s']:6.1f} {r['decision_s']:8.1f} "
            f"{r['recovered_s']:10.1f} {r['move_s']:6.1f} {int(r['links']):>6} "
            f"{r['longest_m']:10.2f}",
            flush=True,
        )
    for key in ("hold_s", "decision_s", "recovered_s"):
        print(f"median {key}: {statistics.median(r[key] for r in rows):.1f}")


if __name__ == "__main__":
    main()
