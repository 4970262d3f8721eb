"""ROS 2 topic names for a stack's wires: `/<stack>/<node>/<port>`, one per wired output.

Stack, node and port names may hold what ROS 2 names may not ('.', '-', a token starting with a
digit, '__'): each token is made valid (every other character becomes '_', repeated '_' one, a
leading digit gets a '_' before it), and two outputs whose names meet on one topic are refused,
naming both. A recording (`runtime.recording`) names its channels this way, and so does every
other place that puts a stack's wires on ROS 2 topics, so that both name a wire alike.
"""
from __future__ import annotations

import re

from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.stack import StackFile

_INVALID = re.compile(r"[^A-Za-z0-9_]")
_REPEATED = re.compile(r"_{2,}")


def token(name: str) -> str:
    """One valid ROS 2 name token for `name` (never empty)."""
    text = _REPEATED.sub("_", _INVALID.sub("_", name)) or "_"
    return f"_{text}" if text[0].isdigit() else text


def topic(stack: str, node: str, port: str) -> str:
    return f"/{token(stack)}/{token(node)}/{token(port)}"


def wire_topics(stack: StackFile) -> dict[tuple[str, str], str]:
    """Every wired output (node, port), in wire order, with its topic; ConfigError where two meet."""
    found: dict[tuple[str, str], str] = {}
    owner: dict[str, tuple[str, str]] = {}
    for wire in stack.wires:
        if wire.src in found:
            continue
        name = topic(stack.name, *wire.src)
        if name in owner:
            first = ".".join(owner[name])
            raise ConfigError(f"outputs {first} and {'.'.join(wire.src)} would both be the ROS 2 topic {name}",
                              hint="ROS 2 names hold only letters, digits and single '_': rename one of the "
                                   "nodes or ports so that they differ in those.")
        found[wire.src], owner[name] = name, wire.src
    return found
