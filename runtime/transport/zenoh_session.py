"""Zenoh configured explicitly, so a run works on a loopback-only machine and across hosts alike.

No multicast or gossip scouting (both off unless asked): every process says where it listens and
where it connects. A process that listens is a router (the coordinator always is), so the node
processes connected to it, as clients, reach each other through it; routers connected to each other
route between their hosts. On a loopback-only machine the first messages after connecting are lost
until a subscription has propagated: callers handshake before relying on delivery.
"""
from __future__ import annotations

import json
import socket

import zenoh

from agentpkg.manifests.errors import ConfigError, RuntimeFailure

DEFAULT_PORT = 7447


def config(listen: list[str] | None = None, connect: list[str] | None = None, scouting: bool = False) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router" if listen else "client"))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(scouting))
    conf.insert_json5("scouting/gossip/enabled", json.dumps(scouting))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen or [])))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    # a client whose router is not up yet keeps trying instead of failing at once
    conf.insert_json5("connect/timeout_ms", json.dumps(-1 if connect and not listen else 0))
    conf.insert_json5("adminspace/enabled", "false")
    # without scouting there is nothing to wait for: the default 500 ms delay made every router's open 0.5 s
    conf.insert_json5("scouting/delay", "0")
    return conf


def check_endpoint(endpoint: str) -> str:
    proto, _, address = endpoint.partition("/")
    if proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream") or not address:
        raise ConfigError(f"'{endpoint}' is not a Zenoh endpoint", hint="Write it as tcp/HOST:PORT, e.g. tcp/10.0.0.5:7447.")
    return endpoint


def open_session(listen: list[str] | None = None, connect: list[str] | None = None) -> zenoh.Session:
    for endpoint in [*(listen or []), *(connect or [])]:
        check_endpoint(endpoint)
    if not listen and not connect:
        raise ConfigError("a node process needs --connect tcp/HOST:PORT (its coordinator) or --listen")
    try:
        return zenoh.open(config(listen, connect))
    except zenoh.ZError as error:
        raise RuntimeFailure(f"could not open a Zenoh session (listen {listen or []}, connect {connect or []}): {error}",
                             hint="Is the port already in use by another run? Give another with --listen.") from None


def free_loopback_endpoint() -> str:
    """A TCP endpoint on 127.0.0.1 with a port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"
