"""The full ROS 2 message definitions a recording's schemas carry, from .msg files shipped as data.

An MCAP recording of ROS 2 messages names each channel's type and stores its complete definition
(schema encoding `ros2msg`): the type's .msg text, then each type it depends on, recursively, each
after a line of 80 '=' and a line `MSG: pkg/Name` (rosbag2's docs/message_definition_encoding.md;
the order is rosbag2's own: dependencies sorted by name, depth first, each once). Foxglove and
`ros2 bag` decode the messages from that text, so it must be the very text of the ROS 2 release's
files: `msg/<package>/<Name>.msg` beside this module are copies of ROS 2 Jazzy's, and
tests/test_record.py checks them against the installed ROS 2 packages' files. Reading them needs
no ROS 2 installed. A port type registered with a message outside these files
(`messages.register_mapping`) ships its files with `register_definition`.
"""
from __future__ import annotations

import re
from functools import cache
from pathlib import Path

from agentpkg.manifests.errors import ConfigError

FOLDER = Path(__file__).resolve().parent / "msg"
DELIMITER = "=" * 80
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
               "int64", "uint64", "string", "wstring"}
# a field's type at the start of a line, as rosbag2 finds dependencies ("foo_msgs/Bar" in "foo_msgs/Bar[] bar")
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_REGISTERED: dict[str, str] = {}  # "pkg/Name" -> .msg text, for messages of other packages


def short_name(type_name: str) -> str:
    """"pkg/msg/Name" (or "pkg/Name") as the package resource name "pkg/Name"."""
    package, *_, name = type_name.split("/")
    return f"{package}/{name}"


def register_definition(type_name: str, text: str) -> None:
    """Adds the .msg text of a message this package does not ship (each of its dependencies too)."""
    _REGISTERED[short_name(type_name)] = text
    full_definition.cache_clear()


def msg_text(type_name: str) -> str:
    """One type's .msg text; ConfigError naming it when no file is shipped or registered for it."""
    name = short_name(type_name)
    if name in _REGISTERED:
        return _REGISTERED[name]
    path = FOLDER / f"{name}.msg"
    if not path.is_file():
        raise ConfigError(f"no message definition for '{name}': a recording stores each message's definition",
                          hint="Register it with agentpkg.runtime.ros2.msgdefs.register_definition(type, text) "
                               "where the port type's mapping is registered.")
    return path.read_text(encoding="utf-8")


def dependencies(type_name: str, text: str) -> list[str]:
    """The message types `text` (the .msg of `type_name`) uses, as "pkg/Name", sorted (rosbag2's set)."""
    package = short_name(type_name).split("/")[0]
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        kind = match.group(1)
        if kind in _PRIMITIVES:
            continue
        found.add(kind if "/" in kind else f"{package}/{kind}")
    return sorted(found)


@cache
def full_definition(type_name: str) -> str:
    """The complete definition of `type_name` ("pkg/msg/Name"), in the convention rosbag2 writes."""
    seen: set[str] = set()

    def append(name: str) -> str:
        text = msg_text(name)
        for dependency in dependencies(name, text):
            if dependency not in seen:
                seen.add(dependency)
                text += f"\n{DELIMITER}\nMSG: {dependency}\n" + append(dependency)
        return text

    return append(type_name)


def shipped() -> list[str]:
    """Every shipped .msg as "pkg/Name" (what the drift test compares)."""
    return sorted(f"{path.parent.name}/{path.stem}" for path in FOLDER.glob("*/*.msg"))
