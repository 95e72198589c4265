"""``tpmp demo``: a whole swarm on the built-in mock autopilot, targets from a ground station.

Generates a scenario (or reads one), starts one ``tpmp sitl`` for the vehicles
and one ``tpmp agent`` per UAV, waits for the formation, streams the targets at
their appearance times, records everything (the swarm's traffic and the
mock's ground truth) and, once every target has an outcome, prints a summary
and draws the plot. Everything it started is stopped on the way out, on
success, failure or Ctrl-C.

When the swarm is larger than the machine carries one process per agent
(:func:`gcs.local.agents_per_process`: more than 5 agents per core), the
agents are hosted in groups, ``tpmp agent --ids A-B`` per group, and the demo
says so; ``--per-process N`` sets the group size (1: a process each).

When the swarm is larger than :data:`gcs.local.ROUTER_ABOVE` (10) UAVs, or
with ``--zenoh router``, the demo starts a ``tpmp router`` process and runs
the agents and its ground station as Zenoh clients of it (K links instead of
a K² peer mesh, which loses samples at K = 50 on a small machine), and says
so; ``--zenoh peer`` keeps the mesh. A router is simulation only: a deployed
swarm runs peer-to-peer (``docs/protocol.md``, "Routers").

With ``--web`` the live map (``tpmp gcs web``) is served from the demo's own
session on ``--web-port`` while it runs; its address is printed first.

With ``--kill UAV --kill-at SECONDS`` one agent is killed (SIGKILL) that long
after the first target: the swarm holds, re-links around it (Alg. 5) and
covers the rest; the summary says when it recovered, and the ground-truth
check follows the topology in force (the dead UAV's edges are not counted).

The summary's average coverage follows the paper's Definition 3.1, measured
in ground truth: for the i-th target to appear, ``n_i`` is the number of
earlier targets within ``r_s`` of some UAV at the moment target i was
reported covered (the end of its phase); average coverage is
``Σ n_i / |T|``. Coverage time is from submission to that report.

Besides that phase-end coverage, each UAV reports a target the moment its
telemetry has it within ``r_s`` (``in_view``, issue 15): the summary and
``summary.json`` also give ``mean_in_view_time_s``, from submission to the
first such report (0 for a target in view before it was submitted), over the
covered targets, and ``in_view``, how many targets were reported in view.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from agent.host import HOSTED_ENDS
from agent.messages import Decision, Event, Message, TargetStatus, TargetSubmit
from experiments.scenario import Scenario, ScenarioError, generate
from gcs.local import ROUTER_ABOVE, LocalSwarm, agents_per_process
from gcs.plot import plot
from gcs.record import Recorder
from gcs.session import GcsError, Session
from gcs.view import SwarmView, TopologyTimeline

__all__ = ["add_arguments", "run", "use_router"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options of ``tpmp demo``."""
    p.add_argument("--uavs", type=int, default=10)
    p.add_argument("--targets", type=int, default=20)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--flavour", choices=["ardupilot", "px4"], default="px4")
    p.add_argument("--scenario", help="use this scenario instead of generating one")
    p.add_argument("--out", default="out/demo", help="folder for the recording, plot and logs")
    p.add_argument("--size", type=float, default=500.0, help="side of the generated area, m")
    p.add_argument("--interval", type=float, default=3.0, help="mean gap between targets, s")
    p.add_argument("--v-max", type=float, default=12.0, help="cruise speed, m/s")
    p.add_argument("--timeout", type=float, default=600.0, help="give up after this long, s")
    p.add_argument("--kill", type=int, metavar="UAV", help="kill this UAV's agent mid-run")
    p.add_argument(
        "--kill-at", type=float, default=20.0, help="seconds after the first target (with --kill)"
    )
    p.add_argument(
        "--brake",
        action="store_true",
        help="fold targets in mid-flight by braking to rest first, as the paper does "
        "([swarm] blend = false; the default blends the plans, issue 15)",
    )
    p.add_argument(
        "--web", action="store_true", help="serve the live map (tpmp gcs web) while the demo runs"
    )
    p.add_argument("--web-port", type=int, default=8080, help="the map's port (with --web)")
    p.add_argument(
        "--per-process",
        type=int,
        default=0,
        metavar="N",
        help="agents hosted per process (default 0: decided from the swarm size and the cores)",
    )
    p.add_argument(
        "--zenoh",
        choices=["auto", "peer", "router"],
        default="auto",
        help=f"peer: every agent dials every other; router: all are clients of one tpmp router "
        f"(default auto: router above {ROUTER_ABOVE} UAVs)",
    )


def use_router(choice: str, k: int) -> bool:
    """Whether a demo of ``k`` UAVs meets through a router (``--zenoh auto|peer|router``)."""
    return choice == "router" or (choice == "auto" and k > ROUTER_ABOVE)


def _scenario(args: argparse.Namespace) -> Scenario:
    if args.scenario:
        from experiments._io import load_scenario

        return load_scenario(args.scenario)
    return generate(
        args.uavs, args.targets, args.seed, size_m=args.size, mean_interval_s=args.interval
    )


def run(args: argparse.Namespace) -> int:
    """Run the demo; exit status 0 only if every target was covered with no violation."""
    console = Console()
    try:
        sc = _scenario(args)
    except ScenarioError as e:
        console.print(f"[red]tpmp demo: error: {e}")
        return 2
    if args.kill is not None and args.kill not in {u.id for u in sc.uavs}:
        console.print(f"[red]tpmp demo: error: --kill {args.kill}: no such UAV")
        return 2
    if not 0 <= args.per_process <= 256:
        console.print(f"[red]tpmp demo: error: --per-process {args.per_process}: expected 0 … 256")
        return 2
    k, cores = len(sc.uavs), os.cpu_count() or 1
    per_process = args.per_process or agents_per_process(k, cores)
    if per_process > 1:
        n = math.ceil((k - (args.kill is not None)) / per_process) + (args.kill is not None)
        console.print(
            f"{k} UAVs on {cores} cores: hosting up to {per_process} agents per process "
            f"({n} agent processes; simulation only, an airframe runs one agent)"
            + (f"; UAV {args.kill}'s agent alone, to be killed" if args.kill is not None else "")
        )
    router = use_router(args.zenoh, k)
    if router:
        console.print(
            f"{k} UAVs: agents and ground station are Zenoh clients of one router process "
            f"({k} links instead of {k * (k - 1) // 2}; simulation only, a deployed swarm "
            "runs peer-to-peer)"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario.json").write_text(json.dumps(sc.to_dict(), indent=1))
    rec = Recorder(out / "recording.jsonl")
    started = time.time()
    try:
        with (
            LocalSwarm(
                sc,
                out / "swarm",
                flavour=args.flavour,
                name="demo",
                on_truth=rec.truth,
                v_max=args.v_max,
                a_max=2.0,
                area_half_m=args.size,
                per_process=per_process,
                solo=(args.kill,) if args.kill is not None else (),
                blend=not args.brake,
                router=router,
            ) as swarm,
            Session(swarm.info, connect_timeout_s=30.0) as session,
            _web_map(args, swarm, session, console) as on_message,
        ):
            kill = (args.kill, args.kill_at) if args.kill is not None else None
            result = _fly(sc, swarm, session, rec, console, args.timeout, kill, on_message)
    except KeyboardInterrupt:
        console.print("[yellow]interrupted: everything stopped")
        return 130
    except GcsError as e:
        console.print(f"[red]tpmp demo: error: {e}")
        return 1
    finally:
        rec.close()
    png = out / "demo.png"
    plot(out / "recording.jsonl", swarm.info, png)
    result["wall_s"] = time.time() - started
    _summary(console, sc, result, out, png)
    (out / "summary.json").write_text(json.dumps(result, indent=1))
    ok = result["covered"] == len(sc.targets) and result["violations"] == 0
    return 0 if ok else 1


@contextlib.contextmanager
def _web_map(
    args: argparse.Namespace, swarm: LocalSwarm, session: Session, console: Console
) -> Iterator[Callable[[float, Message], None] | None]:
    """With ``--web``, serve the live map for the demo's duration; yield what feeds it."""
    if not args.web:
        yield None
        return
    try:
        from gcs.web.live import LiveMap
        from gcs.web.server import ServerThread
    except ImportError:
        raise GcsError("--web needs the web extra: pip install 'tpmp[web]'") from None
    from gcs.web.mapinfo import MapInfo

    mapinfo = MapInfo.load(swarm.files.swarm)
    live = LiveMap(swarm.info, mapinfo.margin_m)
    server = ServerThread(live, mapinfo, session, port=args.web_port)
    url = server.start_and_wait()
    console.print(f"live map: {url}", soft_wrap=True)
    sys.stdout.flush()
    try:
        yield live.feed
    finally:
        server.stop()


def _fly(
    sc: Scenario,
    swarm: LocalSwarm,
    session: Session,
    rec: Recorder,
    console: Console,
    timeout_s: float,
    kill: tuple[int, float] | None = None,
    on_message: Callable[[float, Message], None] | None = None,
) -> dict[str, float]:
    info = swarm.info
    view = SwarmView(info.uavs, info.edges, info.r_c)
    timeline = TopologyTimeline(info.edges)
    deadline = time.time() + timeout_s
    killed: dict[str, float] = {}
    plans: dict[int, Decision] = {}  # committed decisions by round (they are repeated)

    def pump(wait: float) -> None:
        for t, key, msg, raw in session.drain(wait):
            rec.write(t, key, msg, raw)
            if isinstance(msg, Event) and msg.code in HOSTED_ENDS and msg.uav != killed.get("uav"):
                # a hosted agent ended inside a process that lives on: as bad as an exit
                raise GcsError(f"{msg.text}\n{swarm.log_tails()}")
            if msg is not None:
                view.add(t, msg)
                timeline.add(msg)
                if isinstance(msg, Decision) and msg.outcome == "committed":
                    plans.setdefault(msg.r, msg)
                if on_message is not None:
                    on_message(t, msg)
        victim = killed.get("uav")
        unexpected = [
            a for a in view.alarms if not (a.kind == "neighbour_lost" and a.peer == victim)
        ]
        if unexpected:
            a = unexpected[0]
            why = f"{a.kind} alarm from UAV {a.uav} ({a.length:.1f} m)"
            raise GcsError(f"the swarm holds: {why}\n{swarm.log_tails()}")
        dead = [u for u in swarm.dead_agents() if u != killed.get("uav")]
        if dead:
            raise GcsError(f"agent(s) {dead} exited\n{swarm.log_tails()}")
        if swarm.router is not None and swarm.router.poll() is not None:
            raise GcsError(f"the Zenoh router exited\n{swarm.log_tails()}")
        if time.time() > deadline:
            raise GcsError(f"the demo did not finish within {timeout_s:g} s\n{swarm.log_tails()}")

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        ready = bar.add_task("UAVs in formation", total=len(info.uavs))
        while sum(1 for s in view.states.values() if s.phase == "ready") < len(info.uavs):
            pump(0.2)
            bar.update(ready, completed=sum(1 for s in view.states.values() if s.phase == "ready"))
        bar.update(ready, completed=len(info.uavs))
        covered = bar.add_task("targets covered", total=len(sc.targets))
        specs = sorted(sc.targets, key=lambda t: (t.t, t.id))
        submitted: dict[int, float] = {}
        refused: list[str] = []
        t0 = time.time()

        def maybe_kill() -> None:
            if kill is not None and not killed and time.time() >= t0 + kill[1]:
                swarm.kill_agent(kill[0])
                killed.update(uav=kill[0], t=time.time())
                timeline.out(kill[0], killed["t"])
                console.print(f"killed UAV {kill[0]}'s agent at t = {kill[1]:g} s")

        for spec in specs:
            while time.time() < t0 + spec.t:
                pump(min(0.1, max(0.0, t0 + spec.t - time.time())))
                maybe_kill()
                bar.update(covered, completed=view.count("covered"))
            reply = session.submit(
                TargetSubmit(target_id=spec.id, x=spec.x, y=spec.y, source="demo")
            )
            if reply.accepted:
                submitted[spec.id] = time.time()
            else:
                refused.append(f"target {spec.id}: {reply.reason}")
        while sum(
            1
            for i in submitted
            if view.targets.get(i) and view.targets[i].status in ("covered", "given_up")
        ) < len(submitted) or (kill is not None and not _recovered(view, killed)):
            pump(0.2)
            maybe_kill()
            bar.update(covered, completed=view.count("covered"))
        bar.update(covered, completed=view.count("covered"))
        for _ in range(10):  # a last second of ground truth after the final arrival
            pump(0.1)
    result = _metrics(sc, swarm, view, timeline, submitted, refused)
    result |= _transitions(plans)
    if killed:
        result["killed_uav"] = killed["uav"]
        change = _change(view, killed)
        result["recovered_after_s"] = change.t_switch - killed["t"] if change else math.nan
    return result


def _transitions(plans: dict[int, Decision]) -> dict[str, float]:
    """How the plans took over mid-flight: blended, or braked to rest first (issue 15).

    A plan that replaces one still braking into its departure (``t_brake`` at
    its own ``t_dep``) is no new braking.
    """
    return {
        "blended_transitions": float(sum(1 for d in plans.values() if d.blend_s > 0)),
        "braked_transitions": float(sum(1 for d in plans.values() if 0 < d.t_brake < d.t_dep)),
    }


def _change(view: SwarmView, killed: dict[str, float]) -> Decision | None:
    """The topology decision that took the killed UAV out, if any yet."""
    if "uav" not in killed:
        return None
    text = f"UAV {killed['uav']:.0f} left"
    return next((d for d in view.changes if d.change == text), None)


def _recovered(view: SwarmView, killed: dict[str, float]) -> bool:
    d = _change(view, killed)
    return d is not None and time.time() >= d.t_switch


def _metrics(
    sc: Scenario,
    swarm: LocalSwarm,
    view: SwarmView,
    timeline: TopologyTimeline,
    submitted: dict[int, float],
    refused: list[str],
) -> dict[str, float]:
    truth = swarm.truth
    lengths = truth.edge_lengths(timeline.edges_at)
    r_c = swarm.info.r_c
    order = [t for t in sorted(sc.targets, key=lambda t: (t.t, t.id)) if t.id in submitted]
    n_sum, times, seen_times = 0, [], []
    for i, spec in enumerate(order):
        st: TargetStatus | None = view.targets.get(spec.id)
        if st is None or st.status != "covered":
            continue
        times.append(st.t - submitted[spec.id])
        seen = view.in_view.get(spec.id)
        if seen is not None:
            seen_times.append(max(0.0, seen.t - submitted[spec.id]))
        at = truth.positions_at(st.t)
        n_sum += sum(
            1 for e in order[:i] if any(math.dist((e.x, e.y), p) <= sc.r_s for p in at.values())
        )
    return {
        "targets": float(len(sc.targets)),
        "covered": float(view.count("covered")),
        "given_up": float(view.count("given_up")),
        "refused": float(len(refused)),
        "average_coverage": n_sum / len(sc.targets) if sc.targets else 0.0,
        "mean_coverage_time_s": sum(times) / len(times) if times else 0.0,
        "in_view": float(sum(1 for spec in order if spec.id in view.in_view)),
        "mean_in_view_time_s": sum(seen_times) / len(seen_times) if seen_times else 0.0,
        "longest_edge_m": max((length for _, length in lengths), default=0.0),
        "r_c": r_c,
        "violations": float(sum(1 for _, length in lengths if length > r_c)),
        "truth_samples": float(len(truth.samples)),
        "truth_rate_hz": truth.rate_hz(),
        "alarms": float(len(view.alarms)),
    }


def _summary(console: Console, sc: Scenario, r: dict[str, float], out: Path, png: Path) -> None:
    ok = r["covered"] == len(sc.targets) and r["violations"] == 0
    head = "demo done" if ok else "demo FAILED"
    lines = [
        f"\n[bold]{head}[/bold] in {r['wall_s']:.0f} s: "
        f"{len(sc.uavs)} UAVs, {int(r['targets'])} targets",
        f"  covered {int(r['covered'])}, given up {int(r['given_up'])}, "
        f"refused {int(r['refused'])}",
        f"  average coverage {r['average_coverage']:.2f}, "
        f"mean coverage time {r['mean_coverage_time_s']:.1f} s (phase end), "
        f"{r.get('mean_in_view_time_s', 0.0):.1f} s (in view; {int(r.get('in_view', 0))} "
        f"targets seen)",
        f"  transitions mid-flight: blended {int(r.get('blended_transitions', 0))}, "
        f"braked transitions {int(r.get('braked_transitions', 0))}",
        f"  longest Ẽ edge in ground truth {r['longest_edge_m']:.2f} m (r_c = {r['r_c']:g} m), "
        f"violations {int(r['violations'])} of {int(r['truth_samples'])} samples "
        f"({r['truth_rate_hz']:.0f} Hz per UAV), alarms {int(r['alarms'])}",
        f"  wrote {out / 'recording.jsonl'}, {png}, {out / 'summary.json'}",
    ]
    if "killed_uav" in r:
        lines.insert(
            -1,
            f"  UAV {int(r['killed_uav'])} killed; the topology recovered "
            f"{r['recovered_after_s']:.1f} s after the kill",
        )
    console.print("\n".join(lines), soft_wrap=True)
    sys.stdout.flush()
