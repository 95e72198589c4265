"""The Zenoh session settings of a swarm node: endpoints, mutual TLS, access control.

Agents and ground stations build their sessions here, from the swarm's
``[zenoh]`` section, so that both honour the same mode, endpoints, routers,
keys and rules. Secure (the default): only TLS links (``transport/link/
protocols``), each end presents its own certificate from the swarm's CA and
checks the other's (``enable_mtls``), a connecting end checks that the
certificate names the host it dialled (``verify_name_on_connect``), and the
access rules of :mod:`agent.acl` filter every message by the authenticated
common name. ``insecure = true``: plain endpoints, no checks (the demo).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from agent.acl import access_control
from agent.config import ZenohConfig
from agent.errors import ConfigError, LinkError
from agent.pki import read_roster

__all__ = ["ZENOH_LOG", "identity_files", "init_zenoh_log", "session_config"]

log = logging.getLogger("tpmp.security")

ZENOH_LOG = "error,zenoh_link_tls=warn,zenoh_link_quic=warn"
"""Zenoh's own log unless ``RUST_LOG`` says otherwise: its errors, and each TLS link it refuses.

Zenoh 1.10.2 logs a refused handshake on the listening side at ``warn``
(``zenoh_link_tls::unicast``: "peer sent no certificates", "invalid peer
certificate: ...", "received corrupt message ..." for plain TCP), once per
dial: a stranger redialling costs a line every 1 to 4 s. An access-control
drop is logged only at ``trace``, beside every message it lets through, so it
is not in this default (``docs/security.md``, "What is logged").
"""


def init_zenoh_log(default: str | None = ZENOH_LOG) -> None:
    """Start Zenoh's log on stdout at ``RUST_LOG``, else ``default`` (None: no log), uncoloured.

    A secured agent must leave a trace of the links it refuses, and only
    Zenoh sees those. Its lines are Rust's, on stdout, not Python's records
    (so not in ``--log-file``). ``NO_COLOR`` is set unless given: log files
    get no escape codes. The first call of a process decides.
    """
    os.environ.setdefault("NO_COLOR", "1")
    if default is None:
        zenoh.try_init_log_from_env()  # type: ignore[no-untyped-call]
    else:
        zenoh.init_log_from_env_or(default)


def identity_files(keys: str, identity: str) -> dict[str, str]:
    """The CA, certificate and key paths of ``identity`` (``uav-3``, ``gcs-ops``) in a keys folder.

    :class:`LinkError` saying how to make them if one is missing.
    """
    folder = Path(keys)
    files = {
        "ca": folder / "ca.pem",
        "cert": folder / f"{identity}.pem",
        "key": folder / f"{identity}.key",
    }
    for what, p in files.items():
        if not p.is_file():
            raise LinkError(
                f"{p}: no {what} for {identity} (make it with `tpmp keys init` or "
                f"`tpmp keys add-{identity.split('-', 1)[0]}`, and copy it to this machine)"
            )
    return {k: str(v) for k, v in files.items()}


def _put(conf: zenoh.Config, key: str, value: Any) -> None:
    conf.insert_json5(key, json.dumps(value))


def session_config(
    z: ZenohConfig,
    swarm: str,
    uavs: Sequence[int],
    *,
    listen: str | None,
    connect: Sequence[str],
    identity: str,
) -> zenoh.Config:
    """A Zenoh configuration for node ``identity`` of ``swarm``.

    ``listen``: our endpoint (agents), or None (ground stations listen
    nowhere). ``connect``: the peers' endpoints; ``z.connect`` (routers) is
    added. A client (``z.mode == "client"``) listens nowhere and dials only
    the routers: every other node is a client too, behind them. Raises
    :class:`LinkError` for missing or unreadable keys.
    """
    try:
        conf = zenoh.Config.from_file(z.config_file) if z.config_file else zenoh.Config()
    except zenoh.ZError as e:
        raise LinkError(f"{z.config_file}: not a usable Zenoh configuration: {e}") from e
    _put(conf, "mode", z.mode)
    _put(conf, "connect/endpoints", [*z.connect, *(connect if z.mode == "peer" else ())])
    if z.mode == "peer":
        _put(conf, "listen/endpoints", [listen] if listen is not None else [])
    _put(conf, "scouting/multicast/enabled", z.multicast_scouting)
    _put(conf, "transport/link/tx/lease", z.lease_ms)
    if z.insecure:
        return conf
    if z.keys is None:  # agent.config refuses this; a hand-built ZenohConfig may not
        raise LinkError("no keys folder and not insecure: refusing an unauthenticated session")
    files = identity_files(z.keys, identity)
    if (Path(z.keys) / "ca.key").exists():
        log.warning(
            "%s holds the swarm CA's private key: whoever reads it can mint certificates; "
            "keep it with the operator, not on airframes or ground stations",
            z.keys,
        )
    try:
        roster = read_roster(Path(z.keys))
    except ConfigError as e:  # a certificate the CA did not sign, say
        raise LinkError(str(e)) from e
    if roster.swarm != swarm:
        raise LinkError(f"{z.keys}: the keys of swarm {roster.swarm!r}, not of {swarm!r}")
    _put(conf, "transport/link/protocols", ["tls", "quic"])
    _put(
        conf,
        "transport/link/tls",
        {
            "root_ca_certificate": files["ca"],
            "listen_private_key": files["key"],
            "listen_certificate": files["cert"],
            "connect_private_key": files["key"],
            "connect_certificate": files["cert"],
            "enable_mtls": True,
            "verify_name_on_connect": z.verify_name,
        },
    )
    _put(conf, "access_control", access_control(swarm, uavs, roster.ground_stations))
    return conf
