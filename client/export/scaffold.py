"""Writing an `agent.toml` as text an author can read and edit, and the agent's card (README.md).

`init` and `export` build the manifest as plain data, then write it here with a TOML comment on
every line that is the author's choice (`# TODO: choose the unit`). Keys and strings are written by
tomli_w (a real TOML writer: every quote, backslash and control character escaped); the layout
and the comments are this module's, with any control character or line break in a comment
escaped. The text must read back as exactly the data (no key more, none less) and as a valid
manifest before anything is written. No torch here: `init` uses it too.
"""
from __future__ import annotations

import getpass
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.manifest import AgentManifest, parse_manifest
from agentpkg.manifests.semver import NAME_RE, check_name

# (path, comment): a path is a tuple of keys and list indices, e.g. ("ports", 0, "unit").
Comments = dict[tuple, str]

_COMMENT_UNSAFE = re.compile(r"[\x00-\x08\x0a-\x1f\x7f\x85\u2028\u2029]")  # TOML forbids these in comments
# tables in the order a reader expects them; anything else follows
_TABLE_ORDER = ("rate", "environment", "embodiment", "policy", "ports", "training", "evaluation")


def agent_name(folder_name: str) -> str:
    """A valid agent name from a folder name: `My-Pendulum` -> `my_pendulum`."""
    name = re.sub(r"[^a-z0-9_]+", "_", folder_name.strip().lower()).strip("_")
    if name and not name[0].isalpha():
        name = f"agent_{name}"
    if not NAME_RE.match(name or "-"):
        raise ManifestError(f"cannot derive an agent name from the folder '{folder_name}'",
                            hint="Give one with --name (lowercase letters, digits and underscores).")
    return name


def chosen_name(folder: Path, name: str | None) -> str:
    """`--name` checked as an agent name, or one derived from the folder's name."""
    return check_name(name, "--name") if name is not None else agent_name(Path(folder).resolve().name)


def default_author() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):  # no passwd entry (containers): the author fills it in
        return "unknown"


def toml_value(value: Any) -> str:
    """One inline TOML value (strings, numbers, booleans, lists, inline tables)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ManifestError(f"cannot write {value} in agent.toml: TOML numbers here must be finite")
        return repr(value)
    if isinstance(value, str):
        return tomli_w.dumps({"v": value})[len("v = "):-1]
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise ManifestError(f"cannot write a {type(value).__name__} in agent.toml")


def toml_key(key: str) -> str:
    return tomli_w.dumps({key: 0})[:-len(" = 0\n")]


def toml_comment(text: str) -> str:
    """`# text`, with what TOML does not allow in a comment (line breaks, controls) escaped."""
    return "# " + _COMMENT_UNSAFE.sub(lambda m: f"\\u{ord(m.group()):04x}", text)


def _plain_data(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain_data(v) for v in value]
    return value


def _is_table(value: Any) -> bool:
    return isinstance(value, dict)


def _is_table_array(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _emit(lines: list[str], data: dict, path: tuple, header: str | None, comments: Comments) -> None:
    if header is not None:
        lines.append("")
        if path in comments:
            lines.append(toml_comment(comments[path]))
        lines.append(header)
    for key, value in data.items():
        if _is_table(value) or _is_table_array(value):
            continue
        line = f"{toml_key(key)} = {toml_value(value)}"
        note = comments.get((*path, key))
        lines.append(f"{line}  {toml_comment(note)}" if note else line)
    ordered = sorted((k for k in data if _is_table(data[k]) or _is_table_array(data[k])),
                     key=lambda k: _TABLE_ORDER.index(k) if k in _TABLE_ORDER else len(_TABLE_ORDER))
    for key in ordered:
        value = data[key]
        name = ".".join(toml_key(str(p)) for p in (*[p for p in path if isinstance(p, str)], key))
        if _is_table(value):
            _emit(lines, value, (*path, key), f"[{name}]", comments)
        else:
            for i, item in enumerate(value):
                _emit(lines, item, (*path, key, i), f"[[{name}]]", comments)


def toml_text(data: dict, comments: Comments | None = None, header: list[str] | None = None,
              source: str = "agent.toml") -> str:
    """`data` as commented TOML that reads back as exactly `data` (checked here)."""
    lines = [toml_comment(line) if line else "#" for line in (header or [])]
    _emit(lines, data, (), None, comments or {})
    text = "\n".join(lines).lstrip("\n") + "\n"
    try:
        same = tomllib.loads(text) == _plain_data(data)
    except tomllib.TOMLDecodeError:
        same = False
    if not same:  # the writer's guarantee, checked: nothing in a value or a comment became TOML of its own
        raise ManifestError(f"{source}: the manifest text written does not read back as its data; not written",
                            hint="This is a bug in agentpkg's TOML writer: report it with the command line.")
    return text


def manifest_text(data: dict, comments: Comments | None = None, header: list[str] | None = None,
                  source: str = "agent.toml") -> tuple[str, AgentManifest]:
    """The manifest as commented TOML, and the manifest it parses back to (checked here)."""
    text = toml_text(data, comments, header, source)
    return text, parse_manifest(text, source)


# --- the card -------------------------------------------------------------------------------------

def ports_table(manifest: AgentManifest) -> str:
    rows = ["| port | role | type | shape | dtype | unit | range |", "|---|---|---|---|---|---|---|"]
    for p in manifest.ports:
        extra = f" (n = {p.n})" if p.n else ""
        rng = "" if p.range is None else f"{list(p.range)}"
        rows.append(f"| `{p.name}` | {p.role} | {p.type}{extra} | {list(p.shape)} | {p.dtype} | {p.unit} | {rng} |")
    return "\n".join(rows)


def card_text(manifest: AgentManifest, *, sections: dict[str, str]) -> str:
    """README.md: title, description, where it acts, the ports, then the given sections in order."""
    where = ""
    if manifest.environment is not None:
        env = manifest.environment
        where = f"Acts in the Gymnasium environment `{env.id}`" + (f" (version {env.version})" if env.version else "")
        where += (f", registered by the module `{env.module}`" if env.module else
                  f", made by the class `{env.entry_point}`" if env.entry_point else "")
        where += f" at {manifest.rate.hz:g} Hz.\n\n"
    if manifest.embodiment is not None:
        e = manifest.embodiment
        where += f"Drives a {e.robot} ({e.dof} joints: {', '.join(e.joints)}).\n\n"
    body = [f"# {manifest.name} {manifest.version}", "", manifest.description, "", where.rstrip("\n"), "",
            "## Ports", "", f"The ONNX policy `{manifest.policy.file}` takes "
            + ", ".join(f"`{i.name}` (ports {', '.join(i.ports)})" for i in manifest.policy.inputs)
            + f" and returns `{manifest.policy.output}`, turned into the action port "
            f"`{manifest.policy.action}` by the transform `{manifest.policy.transform}`.", "",
            ports_table(manifest), ""]
    for title, text in sections.items():
        body += [f"## {title}", "", text.strip(), ""]
    return "\n".join(body)
