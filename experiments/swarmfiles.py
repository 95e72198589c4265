"""Turn a scenario into a runnable swarm: the agents' TOML and the mock fleet's TOML.

The mock's home is the swarm's origin and each mock vehicle starts at its UAV's
formation position, so the swarm takes off in formation. Ports are laid out
from three bases: MAVLink (vehicle i streams to ``mavlink_base + i``),
ground-truth observers (``observer_base + i``) and Zenoh (agent i listens on
``zenoh_base + i``).

With ``signing`` (a keys folder from ``tpmp keys init``), every UAV's link is
signed with its own ``uav-<id>.mavlink.key``: the swarm file names that file
for the UAV, and the fleet file gives its mock vehicle the same key, so each
pair shares a key no other vehicle accepts.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from experiments.scenario import Scenario, UavSpec

__all__ = ["SwarmFiles", "signing_key_path", "write_swarm_files"]

ORIGIN = (47.397742, 8.545594, 488.0)
"""Default origin: PX4 SITL's home."""


@dataclass(frozen=True, slots=True)
class SwarmFiles:
    """Where the generated files are, and the ports they use."""

    swarm: Path
    sitl: Path
    mavlink_base: int
    observer_base: int
    zenoh_base: int


def signing_key_path(folder: Path, uav: int) -> Path:
    """UAV ``uav``'s MAVLink signing key in a keys folder (``tpmp keys init`` writes it)."""
    return folder / f"uav-{uav}.mavlink.key"


def _key_hex(path: Path) -> str:
    try:
        text = path.read_text().strip()
        if len(bytes.fromhex(text)) == 32:
            return text
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: no MAVLink signing key: {e}") from None
    raise ValueError(f"{path}: not a 32-byte key in hex")


def write_swarm_files(
    scenario: Scenario,
    out_dir: Path,
    *,
    name: str = "demo",
    mavlink_base: int = 14540,
    observer_base: int = 24540,
    zenoh_base: int = 7450,
    flavour: str = "px4",
    v_max: float = 8.0,
    a_max: float = 1.5,
    margin_m: float = 5.0,
    altitude_m: float = 20.0,
    area_half_m: float = 700.0,
    ekf_delay_s: float = 2.0,
    telemetry_hz: float = 20.0,
    reserves: Sequence[UavSpec] = (),
    keys: Path | None = None,
    signing: Path | None = None,
    blend: bool = True,
    router: str | None = None,
) -> SwarmFiles:
    """Write ``swarm.toml`` and ``sitl.toml`` for ``scenario`` into ``out_dir``.

    ``reserves`` are extra airframes outside Ẽ (they join with ``--join``),
    listed after the members, with their own mock vehicles. ``keys``: a keys
    folder (``tpmp keys init``) for mutual TLS and access control; without it
    the swarm is plain TCP on loopback (``insecure = true``). ``signing``: a keys
    folder holding ``uav-<id>.mavlink.key`` for every UAV (``keys`` itself will
    do): each UAV and its mock vehicle sign with that key; ``sitl.toml`` then
    holds the keys and is written ``0600``. ``blend``: ``[swarm] blend`` (issue 15's
    transitions without stopping, the agent's default; False brakes to rest first).
    ``router``: a router's endpoint (``tpmp router``): every node is a Zenoh client of
    it (``mode = "client"``) instead of a peer of every other (simulation only).
    """
    proto = "tls" if keys is not None else "tcp"
    out_dir.mkdir(parents=True, exist_ok=True)
    lat, lon, alt = ORIGIN
    a = area_half_m
    lines = [
        "[swarm]",
        f'name = "{name}"',
        f"origin = {{ lat = {lat}, lon = {lon}, alt = {alt} }}",
        f"altitude_m = {altitude_m}",
        "altitude_step_m = 3.0",
        "layers = 3",
        f"r_c = {scenario.r_c}",
        f"r_s = {scenario.r_s}",
        f"v_max = {v_max}",
        f"a_max = {a_max}",
        f"margin_m = {margin_m}",
        "guard_m = 1.0",
        "autostart = true",
        f"blend = {str(blend).lower()}",
        f"area = [[{-a}, {-a}], [{a}, {-a}], [{a}, {a}], [{-a}, {a}]]",
        f"edges = {[list(e) for e in scenario.edges]}",
        "",
        "[zenoh]",
        *(
            ['mode = "peer"']
            if router is None
            else ['mode = "client"', f"connect = {json.dumps([router])}"]
        ),
        "multicast_scouting = false",
        "lease_ms = 1000",
        f'keys = "{keys}"' if keys is not None else "insecure = true",
        "",
    ]
    sitl = [
        f"home = [{lat}, {lon}, {alt}]",
        f'flavour = "{flavour}"',
        f"ekf_delay_s = {ekf_delay_s}",
        f"telemetry_hz = {telemetry_hz}",
        f"count = {len(scenario.uavs) + len(reserves)}",
        "",
    ]
    fleet = [(u, False) for u in sorted(scenario.uavs, key=lambda u: u.id)]
    fleet += [(u, True) for u in reserves]
    for i, (u, reserve) in enumerate(fleet):
        key = signing_key_path(signing.resolve(), u.id) if signing is not None else None
        lines += [
            "[[uav]]",
            f"id = {u.id}",
            f"sysid = {i + 1}",
            f'mavlink = "udpin:127.0.0.1:{mavlink_base + i}"',
            f"x = {u.x}",
            f"y = {u.y}",
            f'zenoh_listen = "{proto}/127.0.0.1:{zenoh_base + i}"',
            *(["reserve = true"] if reserve else []),
            *([f"signing_key_file = {json.dumps(str(key))}"] if key is not None else []),
            "",
        ]
        sitl += ["[[vehicle]]", f"north_m = {u.y}", f"east_m = {u.x}"]
        sitl += [f'signing_key = "{_key_hex(key)}"', ""] if key is not None else [""]
    swarm_path = out_dir / "swarm.toml"
    sitl_path = out_dir / "sitl.toml"
    swarm_path.write_text("\n".join(lines))
    if signing is not None:  # the vehicles' keys: for this user only, from the first byte
        sitl_path.unlink(missing_ok=True)
        fd = os.open(sitl_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write("\n".join(sitl))
    else:
        sitl_path.write_text("\n".join(sitl))
    return SwarmFiles(swarm_path, sitl_path, mavlink_base, observer_base, zenoh_base)
