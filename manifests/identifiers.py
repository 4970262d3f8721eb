"""Names, identifiers, file paths and free text: the one place their rules and length limits live.

Every string in a manifest, stack or trials file comes from a stranger and ends up in messages,
terminals, database rows, file names and search filters. So each kind of string is matched whole
(`re.fullmatch`: a `$` would let `"low_reach_ur5e\\n"` pass), is ASCII where it names something,
carries no control characters, and has a length limit:

| kind | rule | limit |
|---|---|---|
| agent name | `[a-z][a-z0-9_]*` | 1-64 |
| identifier (port, joint, frame, ONNX input/output, channel, tag, key) | `[A-Za-z0-9_][A-Za-z0-9_.:/-]*` | 1-128 |
| reference name (a robot, metric or logic node that is looked up by name) | `[a-z0-9][a-z0-9_-]*` | 1-64 |
| node name (stack) | `[A-Za-z_][A-Za-z0-9_-]*` (no `.`: wires read `node.port`) | 1-64 |
| label (discrete action) | `[A-Za-z0-9_.:/()+,=<>*-]+` | 1-128 |
| file path (`files`, `policy.file`, archive members) | `/`-separated parts of `[A-Za-z0-9_][A-Za-z0-9_.-]*` | 255, 8 parts |
| short text (license, authors, hardware, where...) | printable, no control characters | 256 |
| free text (description, notes) | no control characters except newline and tab | 4096 |

A reference name is what a package or stack names to have it looked up (`[embodiment] robot`, an
`[[evaluation]]` metric, a stack's `logic` node): a plain name, never a path. It has no `/`, `\\`
or `.`, so it can never become `../registry.toml` or `robot.toml` where a lookup builds a path
(robots are folders `<name>/robot.toml`), and no capitals, so that no two names differ only by
case on a case-insensitive filesystem. Paths are only for the local user's own commands
(`runtime robot check FILE`, `--robot FILE`).

Free text may hold non-ASCII letters, but never control, format (bidi overrides, zero-width),
surrogate, private-use or line/paragraph-separator characters, which can disguise what a terminal
shows. The checks raise ValueError (pydantic turns it into a located problem); the `Annotated`
types below apply them as model fields.
"""
from __future__ import annotations

import re
import unicodedata
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, TypeAlias

AGENT_NAME_MAX = 64
IDENTIFIER_MAX = 128
NODE_NAME_MAX = 64
REFERENCE_MAX = 64
LABEL_MAX = 128
PATH_MAX = 255
PATH_DEPTH_MAX = 8
SHORT_TEXT_MAX = 256
TEXT_MAX = 4096

NAME_RE = re.compile(rf"[a-z][a-z0-9_]{{0,{AGENT_NAME_MAX - 1}}}\Z")
IDENTIFIER_RE = re.compile(rf"[A-Za-z0-9_][A-Za-z0-9_.:/-]{{0,{IDENTIFIER_MAX - 1}}}\Z")
REFERENCE_RE = re.compile(rf"[a-z0-9][a-z0-9_-]{{0,{REFERENCE_MAX - 1}}}\Z")
NODE_NAME_RE = re.compile(rf"[A-Za-z_][A-Za-z0-9_-]{{0,{NODE_NAME_MAX - 1}}}\Z")
LABEL_RE = re.compile(rf"[A-Za-z0-9_.:/()+,=<>*-]{{1,{LABEL_MAX}}}\Z")
PATH_PART_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*\Z")
SHA256_RE = re.compile(r"[0-9a-f]{64}\Z")  # a digest as the project writes it: 64 lowercase hex digits

# control, format (bidi overrides, zero-width), surrogates, private use, line/paragraph separators
_HIDDEN_CATEGORIES = {"Cc", "Cf", "Cs", "Co", "Zl", "Zp"}


def show(value: object, limit: int = 40) -> str:
    """A string as it is safe to print in a message: escaped, and cut after `limit` characters."""
    text = str(value)
    cut = text[:limit]
    return repr(cut)[1:-1] + (f"... ({len(text)} characters)" if len(text) > limit else "")


def _match(pattern: re.Pattern, value: str, what: str, rule: str, limit: int) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a string")
    if len(value) > limit:
        raise ValueError(f"{what} '{show(value)}' is longer than {limit} characters")
    if not pattern.match(value):
        raise ValueError(f"'{show(value)}' is not a valid {what}: use {rule}, at most {limit} characters")
    return value


def check_agent_name(value: str, what: str = "name") -> str:
    return _match(NAME_RE, value, what, "lowercase letters, digits and underscores, starting with a letter",
                  AGENT_NAME_MAX)


def check_identifier(value: str, what: str = "identifier") -> str:
    return _match(IDENTIFIER_RE, value, what, "ASCII letters, digits and _ . : / - (not first: . : / -)",
                  IDENTIFIER_MAX)


def check_reference(value: str, what: str = "name", hint: str = "") -> str:
    """A name that is looked up (a robot, a metric, a logic node): plain, never a path."""
    if isinstance(value, str) and any(c in value for c in "/\\."):
        raise ValueError(f"'{show(value)}' is not a valid {what}: it is a name that is looked up, never a path or a "
                         f"file name; use lowercase letters, digits, _ and -{hint}")
    return _match(REFERENCE_RE, value, what, "lowercase ASCII letters, digits, _ and -, starting with a letter or "
                  "digit", REFERENCE_MAX)


ROBOT_NAME_HINT = " (a robot of your own is a folder <name>/robot.toml in a robot folder, found by that name: docs/robots.md)"


def check_robot_name(value: str, what: str = "robot name") -> str:
    return check_reference(value, what, ROBOT_NAME_HINT)


def check_node_name(value: str, what: str = "node name") -> str:
    return _match(NODE_NAME_RE, value, what, "ASCII letters, digits, _ and -, starting with a letter or _",
                  NODE_NAME_MAX)


def check_label(value: str, what: str = "label") -> str:
    return _match(LABEL_RE, value, what, "ASCII letters, digits and _ . : / ( ) + , = < > * -", LABEL_MAX)


def check_file_path(value: str, what: str = "file path") -> str:
    """A relative POSIX path inside the agent folder: no `..`, no absolute paths, no odd characters."""
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a string")
    if len(value) > PATH_MAX:
        raise ValueError(f"{what} '{show(value)}' is longer than {PATH_MAX} characters")
    parts = value.split("/")
    if len(parts) > PATH_DEPTH_MAX:
        raise ValueError(f"{what} '{show(value)}' is more than {PATH_DEPTH_MAX} folders deep")
    if any(p in (".", "..") or not PATH_PART_RE.match(p) for p in parts):
        raise ValueError(f"'{show(value)}' is not a valid {what}: use a relative path of ASCII letters, digits "
                         "and _ . - separated by /, no '..', no leading '.' or '/'")
    return value


def check_text(value: str, what: str = "text", limit: int = TEXT_MAX, multiline: bool = True) -> str:
    """Free text: bounded, no control characters (newline and tab only where `multiline`)."""
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a string")
    if len(value) > limit:
        raise ValueError(f"{what} is {len(value)} characters, over the limit of {limit}")
    allowed = "\n\t" if multiline else ""
    for i, ch in enumerate(value):
        if ch in allowed or (" " <= ch <= "~"):
            continue
        if ch < " " or ch == "\x7f" or unicodedata.category(ch) in _HIDDEN_CATEGORIES:
            raise ValueError(f"{what} holds a control or invisible character ({ch!r} at {i}): remove it")
    return value


def check_short_text(value: str, what: str = "text") -> str:
    return check_text(value, what, SHORT_TEXT_MAX, multiline=False)


# The model field types: str with its check. Built on first use (PEP 562), so that the checks above
# import without pydantic: `manifests.semver` and the start-up path of an installed agent use them.
_FIELD_CHECKS: dict[str, Callable[[str], str]] = {
    "AgentName": lambda v: check_agent_name(v, "name"),
    "Identifier": check_identifier,
    "NodeName": check_node_name,
    "RobotName": check_robot_name,
    "MetricName": lambda v: check_reference(v, "metric name"),
    "LogicName": lambda v: check_reference(v, "logic node name"),
    "Label": check_label,
    "FilePath": check_file_path,
    "Text": lambda v: check_text(v, "text"),
    "ShortText": lambda v: check_short_text(v, "text"),
}

if TYPE_CHECKING:  # what mypy sees: Annotated[str, AfterValidator(check)] is a str
    AgentName: TypeAlias = str
    Identifier: TypeAlias = str
    NodeName: TypeAlias = str
    RobotName: TypeAlias = str
    MetricName: TypeAlias = str
    LogicName: TypeAlias = str
    Label: TypeAlias = str
    FilePath: TypeAlias = str
    Text: TypeAlias = str
    ShortText: TypeAlias = str
else:
    def __getattr__(name: str) -> object:
        if name not in _FIELD_CHECKS:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        from pydantic import AfterValidator

        field_type = Annotated[str, AfterValidator(_FIELD_CHECKS[name])]
        globals()[name] = field_type
        return field_type
