"""Do samples keep their keys when peers' sessions come and go?  Zenoh's key-id mapping, counted.

    python -m benchmarks.zenoh_flaps [--k 8] [--seconds 30] [--flap-s 1.0] [--churn] [--seed 1]

The clue of the hosted K = 50 runs (``docs/results.md``, issue 16): a sample
delivered on ``uav/16/state`` carrying UAV 8's state, refused by the sender
check. Zenoh sends a key as a numeric id plus a suffix once the receiver (or
the sender) declared that id for it, so a stale or reused id delivers a
sample under another key, or drops it. This puts the ingredients of a large
swarm's start-up into one process, cheaply: K :class:`~agent.zenoh_bus.ZenohBus`
sessions on loopback (every one dialling every other, as agents do), each
putting its state every 0.1 s; with ``--churn`` each changes whose full-rate
state it follows every 0.3 s (:meth:`~agent.zenoh_bus.ZenohBus.follow`, as a
changing topology or coordinator does); every ``--flap-s`` one bus is closed
and a new one opened on the same endpoint 0–1.5 s later (an agent that
restarts, a lease that lapses under load). It prints the refusals the buses
reported (a key that is not its sample's sender), the states heard, and the
errors Zenoh itself logged about key ids it could not resolve, counted from
its log (a child process runs the swarm; its stderr is read here).

No assertions: figures only.
"""

from __future__ import annotations

import argparse
import queue
import random
import re
import socket
import subprocess
import sys
import threading
import time
from typing import Any

from agent.messages import State
from agent.zenoh_bus import ZenohBus
from gcs.local import free_port_base

ZENOH_KEY_ERRORS = re.compile(r"Received Data for unknown (expr_id|key_expr)")
"""What Zenoh's session logs when a sample's key id names nothing it knows."""


def swarm(k: int, seconds: float, flap_s: float, churn: bool, seed: int) -> None:
    """Run the K buses (in this process) and print the buses' counts as ``key=value`` lines."""
    import zenoh

    from planner import Topology
    from tests.agent.harness import swarm_config

    zenoh.init_log_from_env_or("error")
    topo = Topology(range(k), [(i, i + 1) for i in range(k - 1)])
    pos = {i: (10.0 * i, 0.0) for i in range(k)}
    port = free_port_base(k, socket.SOCK_STREAM)
    cfg = swarm_config(topo, pos, zenoh_base=port, name=f"flaps{k}")
    inboxes: list[queue.Queue[tuple[Any, ...]]] = [queue.Queue() for _ in range(k)]
    buses: list[ZenohBus | None] = [None] * k

    def up(u: int) -> None:
        buses[u] = ZenohBus(cfg, u, inboxes[u])

    openers = [threading.Thread(target=up, args=(u,)) for u in range(k)]
    for t in openers:  # all at once, as a swarm starts
        t.start()
    for t in openers:
        t.join()
    rng = random.Random(seed)
    refused: list[str] = []
    heard = flaps = 0
    end = time.time() + seconds
    next_flap = time.time() + flap_s
    next_churn = time.time()
    while time.time() < end:
        now = time.time()
        for u, b in enumerate(buses):
            if b is not None:
                b.publish(State(uav=u, t=now, phase="ready"), summary=rng.random() < 0.2)
        if churn and now >= next_churn:
            next_churn = now + 0.3
            for b in buses:
                if b is not None:
                    b.follow(set(rng.sample(range(k), 2)) if rng.random() < 0.8 else None)
        if flap_s > 0 and now >= next_flap:
            next_flap = now + flap_s
            u = rng.randrange(k)
            b = buses[u]
            if b is not None:
                buses[u] = None
                b.close()
                flaps += 1
                threading.Timer(rng.uniform(0.0, 1.5), up, args=(u,)).start()  # the rest go on
        for u, b in enumerate(buses):
            if b is not None:
                heard += len(b.take_states())
            while True:
                try:
                    item = inboxes[u].get_nowait()
                except queue.Empty:
                    break
                if item[0] == "bad":
                    refused.append(f"UAV {u}: {item[1]}")
        time.sleep(0.1)
    for b in buses:
        if b is not None:
            b.close()
    print(f"flaps={flaps}", f"heard={heard}", f"refused={len(refused)}", sep="\n", flush=True)
    for line in refused[:10]:
        print(f"refusal={line}", flush=True)


def main() -> None:
    """Run the swarm in a child process and print its counts and Zenoh's key-id errors."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument(
        "--flap-s", type=float, default=1.0, help="a bus restarts this often, s (0: never)"
    )
    ap.add_argument("--churn", action="store_true", help="change the followed peers every 0.3 s")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        swarm(args.k, args.seconds, args.flap_s, args.churn, args.seed)
        return
    cmd = [sys.executable, "-m", "benchmarks.zenoh_flaps", "--child", *sys.argv[1:]]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=args.seconds + 120)
    errors: dict[str, int] = {}
    for m in ZENOH_KEY_ERRORS.finditer(done.stdout + done.stderr):  # Zenoh logs to stdout
        errors[m.group(1)] = errors.get(m.group(1), 0) + 1
    print(f"K={args.k} {args.seconds:g} s, flap every {args.flap_s:g} s, churn={args.churn}")
    for line in done.stdout.splitlines():
        if line.startswith(("flaps=", "heard=", "refused=", "refusal=")):
            print(line)
    print(f"zenoh: unknown expr_id {errors.get('expr_id', 0)}, unknown key_expr "
          f"{errors.get('key_expr', 0)}")  # fmt: skip
    if done.returncode != 0:
        print(f"the swarm exited with {done.returncode}:\n{done.stderr[-2000:]}")


if __name__ == "__main__":
    main()
