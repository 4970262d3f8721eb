"""Loading untrusted TOML and JSON documents: the one safe way every part of agentpkg parses them.

Everything in a package, manifest, stack, trials, lock or config file comes from someone else, so
`load_toml` (and `load_json`, for the archive index) bound what the parsers see before they see it:

- size: at most `MAX_DOCUMENT_BYTES` (1 MiB) of text;
- nesting: arrays and inline tables (`[`, `{`) nested at most `MAX_DEPTH` (32) deep. A cheap
  lexer counts brackets outside strings and comments *before* the recursive parser runs, so 5000
  nested arrays never reach `tomllib`; the parsed tree is then walked (iteratively) to bound the
  depth that table headers and dotted keys can build without brackets;
- numbers: every float must be finite (`nan`, `inf`, `-inf` are refused, naming the key path:
  `ports[2].range[0]: nan is not a finite number`) and every integer must fit in 64 bits (the TOML
  spec's own rule, which tomllib does not enforce);
- syntax errors become the caller's error type (`ManifestError` by default) naming the file, line
  and column.

No I/O beyond `read_bounded` (and `load_toml_file`, which uses it): a regular file only (a
device such as /dev/zero, a FIFO or a folder is refused without reading it or waiting for a
writer), at most the size limit (plus one byte) read from it.
"""
from __future__ import annotations

import json
import math
import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any

from agentpkg.manifests.errors import AgentpkgError, ManifestError
from agentpkg.manifests.identifiers import show

MAX_DOCUMENT_BYTES = 1024 * 1024
MAX_DEPTH = 32
MAX_INT = 2**63 - 1
MIN_INT = -(2**63)

__all__ = ["MAX_DOCUMENT_BYTES", "MAX_DEPTH", "load_toml", "load_toml_file", "load_json", "check_tree",
           "read_bounded"]


def load_toml(text: str | bytes, source: str, what: str = "TOML file",
              error_type: type[AgentpkgError] = ManifestError, *, max_bytes: int = MAX_DOCUMENT_BYTES,
              max_depth: int = MAX_DEPTH) -> dict:
    """The parsed document, or `error_type` saying what is wrong and where (file, line, key path)."""
    text = _bounded_text(text, source, what, error_type, max_bytes)
    line = _too_deep(text, max_depth, toml=True)
    if line:
        raise error_type(f"{source}: {what} nests arrays or tables more than {max_depth} deep (line {line}); refused",
                         hint=f"Flatten the structure: agentpkg files never need more than {max_depth} levels.")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise error_type(f"{source}: not valid TOML{_at(str(error))}: {_reason(str(error))}",
                         hint="Fix the TOML syntax and try again.") from None
    except (RecursionError, MemoryError, ValueError) as error:
        # ValueError: an integer over Python's digit limit; the others are belts to the braces above
        raise error_type(f"{source}: {what} cannot be read safely ({type(error).__name__}: {str(error)[:200]})",
                         hint="Keep numbers to 64 bits and nesting shallow.") from None
    check_tree(data, source, error_type, max_depth)
    return data


def load_toml_file(path: str | Path, what: str = "TOML file", error_type: type[AgentpkgError] = ManifestError,
                   *, max_bytes: int = MAX_DOCUMENT_BYTES) -> tuple[dict, str]:
    """(parsed document, its text) from a file, reading no more than the size limit allows."""
    path = Path(path)
    text = _bounded_text(read_bounded(path, what, error_type, max_bytes=max_bytes), str(path), what, error_type,
                         max_bytes)
    return load_toml(text, str(path), what, error_type, max_bytes=max_bytes), text


def read_bounded(path: str | Path, what: str, error_type: type[AgentpkgError] = ManifestError,
                 *, max_bytes: int = MAX_DOCUMENT_BYTES) -> bytes:
    """The bytes of a regular file of at most `max_bytes`; anything else is `error_type`, said at once.

    Opened without blocking (a FIFO opened for reading waits for a writer otherwise), then checked
    on the open file: a folder, a device or a FIFO is refused unread, a file whose size is over the
    limit unread too; and no more than `max_bytes + 1` bytes are ever read (a file growing, or one
    whose size the kernel does not know, such as /proc's)."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as error:
        raise error_type(f"{path}: cannot read the {what} ({error.strerror or error})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = "a folder" if stat.S_ISDIR(info.st_mode) else "a device, a FIFO or a socket"
            raise error_type(f"{path}: not a regular file ({kind}); the {what} must be an ordinary file")
        if info.st_size > max_bytes:
            raise error_type(f"{path}: the {what} is {info.st_size:,} bytes, over the size limit of {max_bytes} "
                             "bytes; refused")
        chunks, left = [], max_bytes + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    except OSError as error:
        raise error_type(f"{path}: cannot read the {what} ({error.strerror or error})") from None
    finally:
        os.close(fd)


def load_json(data: str | bytes, source: str, what: str = "JSON file",
              error_type: type[AgentpkgError] = ManifestError, *, max_bytes: int = MAX_DOCUMENT_BYTES,
              max_depth: int = MAX_DEPTH) -> Any:
    """Like `load_toml` for JSON: bounded size and nesting, no NaN/Infinity, 64-bit integers."""
    text = _bounded_text(data, source, what, error_type, max_bytes)
    line = _too_deep(text, max_depth, toml=False)
    if line:
        raise error_type(f"{source}: {what} nests more than {max_depth} deep (line {line}); refused")

    def constant(name: str) -> Any:
        raise ValueError(f"{name} is not a finite number")

    try:
        parsed = json.loads(text, parse_constant=constant)
    except (ValueError, RecursionError, MemoryError) as error:
        raise error_type(f"{source}: {what} is not valid JSON ({str(error)[:200]})") from None
    check_tree(parsed, source, error_type, max_depth)
    return parsed


def check_tree(data: Any, source: str, error_type: type[AgentpkgError] = ManifestError,
               max_depth: int = MAX_DEPTH) -> None:
    """Refuses a parsed tree that is too deep, holds a non-finite float or an integer over 64 bits.

    Iterative (an explicit stack), so it cannot itself overflow Python's recursion limit.
    """
    stack: list[tuple[Any, tuple, int]] = [(data, (), 1)]
    while stack:
        node, path, depth = stack.pop()
        if isinstance(node, dict):
            if depth > max_depth:
                raise error_type(f"{source}: {key_path(path) or 'document'}: nested more than {max_depth} deep; refused")
            stack.extend((value, (path, str(key)), depth + 1) for key, value in node.items())
        elif isinstance(node, list):
            if depth > max_depth:
                raise error_type(f"{source}: {key_path(path) or 'document'}: nested more than {max_depth} deep; refused")
            stack.extend((value, (path, index), depth + 1) for index, value in enumerate(node))
        elif isinstance(node, float) and not math.isfinite(node):
            raise error_type(f"{source}: {key_path(path)}: {node} is not a finite number",
                             hint="Use finite numbers only (no nan, inf or -inf).")
        elif isinstance(node, int) and not isinstance(node, bool) and not MIN_INT <= node <= MAX_INT:
            raise error_type(f"{source}: {key_path(path)}: {show(node, 24)} does not fit in 64 bits",
                             hint="Integers are 64-bit (TOML 1.0).")


def key_path(path: tuple) -> str:
    """`ports[2].range[0]` from the linked (parent, key) tuples that `check_tree` builds."""
    keys = []
    while path:
        path, key = path
        keys.append(key)
    text = ""
    for key in reversed(keys):
        text += f"[{key}]" if isinstance(key, int) else (f".{key}" if text else key)
    return text


def _bounded_text(data: str | bytes, source: str, what: str, error_type: type[AgentpkgError], max_bytes: int) -> str:
    if isinstance(data, bytes):
        if len(data) > max_bytes:
            raise error_type(f"{source}: the {what} is over the size limit of {max_bytes} bytes; refused")
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as error:
            raise error_type(f"{source}: the {what} is not UTF-8 text (byte {error.start})") from None
    if not isinstance(data, str):
        raise error_type(f"{source}: the {what} is not text")
    if len(data) > max_bytes or len(data.encode("utf-8", "surrogatepass")) > max_bytes:
        raise error_type(f"{source}: the {what} is over the size limit of {max_bytes} bytes; refused")
    return data


def _too_deep(text: str, max_depth: int, *, toml: bool) -> int:
    """The line where nesting (outside strings and comments) first exceeds `max_depth`, or 0.

    Counts `[`/`{` and, for TOML, the dots of a dotted key (`a.b.c = 1` nests three tables, and
    tomllib's cost grows with the square of a key's length). Over-counting is harmless (a
    refusal), under-counting is not: table headers (`[[ports]]`) count too, and a string the lexer
    misreads can at worst end at its line's end. `tomllib`'s own recursion is the belt to this brace.
    """
    depth = dots = 0
    line = 1
    i = 0
    special = _TOML_SPECIAL if toml else _JSON_SPECIAL
    while True:
        found = special.search(text, i)
        if found is None:
            return 0
        i = found.start()
        ch = text[i]
        if ch == "\n":
            line += 1
            dots = 0
        elif ch in "[{":
            depth += 1
            dots = 0 if ch == "{" else dots
            if depth + dots > max_depth:
                return line
        elif ch in "]}":
            depth = max(depth - 1, 0)
        elif ch == ".":
            dots += 1
            if depth + dots > max_depth:
                return line
        elif ch in "=,":
            dots = 0
        elif ch == "#":
            end = text.find("\n", i)
            if end < 0:
                return 0
            i = end
            continue
        else:  # a quote
            i, line = _skip_string(text, i, line, toml)
            continue
        i += 1


_TOML_SPECIAL = re.compile(r"[\n\[\]{}#\"'.=,]")
_JSON_SPECIAL = re.compile(r"[\n\[\]{}\"]")


def _skip_string(text: str, i: int, line: int, toml: bool) -> tuple[int, int]:
    """Index just after the string starting at `i`, and the line it ends on."""
    quote = text[i]
    n = len(text)
    if toml and text.startswith(quote * 3, i):
        # multi-line: ends at the first run of 3+ quotes (a run of 4 or 5 keeps 1 or 2 as content)
        j = i + 3
        while j < n:
            ch = text[j]
            if ch == "\\" and quote == '"':
                j += 2
                continue
            if ch == quote and text.startswith(quote * 3, j):
                run = 3
                while run < 5 and j + run < n and text[j + run] == quote:
                    run += 1
                return j + run, line + text.count("\n", i, j)
            j += 1
        return n, line + text.count("\n", i, n)
    j = i + 1
    escapes = quote == '"'
    while j < n:
        ch = text[j]
        if ch == "\\" and escapes:
            j += 2
            continue
        if ch == quote:
            return j + 1, line
        if ch == "\n":
            return j, line  # single-line strings end with their line, whatever the parser thinks
        j += 1
    return n, line


_POSITION = re.compile(r"\s*\(at (line \d+, column \d+|end of document)\)\s*$")


def _at(message: str) -> str:
    found = _POSITION.search(message)
    return f" at {found.group(1)}" if found else ""


def _reason(message: str) -> str:
    return _POSITION.sub("", message)
