"""The files a long command will write (`--report`, `--gif`, `--write-doc`, export's folder), checked first.

A run that takes minutes must not end with "cannot write the report": `check_outputs` refuses,
before anything runs, every output path that could not be written, each in one `ConfigError`
naming the option, the path and what to do:

- a path that is a folder, or a device, FIFO or socket (outputs are written to a temporary file
  beside them and renamed over them: `manifests.package_io.files.write_atomic`, so a special file would
  be replaced, not written to);
- a path under a file (`notes.txt/run.json`), or in a folder this process cannot create files in
  (tried, with a temporary file it removes at once);
- two options naming one file, or an output that is one of the command's inputs (the stack file,
  the trials file, the report being run again).

A missing folder on the way is not a refusal: `Outputs.create_folders` makes it when the command
starts its work (after its own checks, so a refused stack leaves nothing behind) and says so on
stderr, one line per folder. docs/runtime.md ("Output files") documents this behaviour.
"""
from __future__ import annotations

import os
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from agentpkg.manifests.errors import ConfigError

NOTHING_RAN = "Nothing was run."


@dataclass
class Outputs:
    """The checked outputs' missing folders (option -> the folder to make for it)."""

    missing: dict[str, Path] = field(default_factory=dict)

    def create_folders(self, say: Callable[[str], object]) -> None:
        for option, folder in self.missing.items():
            if folder.is_dir():  # made for an earlier option already
                continue
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as error:  # made impossible since the check (a race): still before the work
                raise ConfigError(f"{option} {folder}: cannot create the folder ({error.strerror or error})",
                                  hint=NOTHING_RAN) from None
            say(f"created the folder {folder} for {option}")


def check_outputs(outputs: dict[str, Path | None], inputs: Iterable[Path | None] = (),
                  folders: dict[str, Path | None] | None = None) -> Outputs:
    """Every given output path (option -> path; None: not given) checked, or a `ConfigError`.

    `folders` are outputs that are folders (`agentpkg export MODEL FOLDER`): an existing one must be
    a folder, a missing one must be possible to create."""
    checked = Outputs()
    for option, folder in (folders or {}).items():
        if folder is None:
            continue
        folder = Path(folder)
        if os.path.lexists(folder) and not folder.is_dir():
            raise ConfigError(f"{option} {folder}: is a file, not a folder", hint=f"Give a folder. {NOTHING_RAN}")
        missing = _check_folder(option, Path(os.path.abspath(folder)))
        if missing is not None:
            checked.missing[option] = folder
    seen: dict[str, str] = {}  # absolute path -> the option that named it
    given_inputs = [Path(p) for p in inputs if p is not None]
    for option, path in outputs.items():
        if path is None:
            continue
        path = Path(path)
        where = os.path.abspath(path)
        if where in seen:
            raise ConfigError(f"{seen[where]} and {option} are the same file ({path}): each would replace the other",
                              hint=f"Give each its own file. {NOTHING_RAN}")
        seen[where] = option
        for source in given_inputs:
            if _same_file(source, path):
                raise ConfigError(f"{option} {path}: {option} would replace an input of this command ({source})",
                                  hint=f"Write it to another file. {NOTHING_RAN}")
        _check_target(option, path)
        folder = _check_folder(option, Path(where).parent)
        if folder is not None:
            checked.missing[option] = folder
    return checked


def _check_target(option: str, path: Path) -> None:
    try:
        info = path.stat()  # through a link: what a link points at is what would be replaced
    except FileNotFoundError:
        return
    except OSError as error:  # a path under a file, a loop of links: the folder check says which
        if isinstance(error, NotADirectoryError):
            return
        raise ConfigError(f"{option} {path}: cannot be written ({error.strerror or error})", hint=NOTHING_RAN) from None
    if stat.S_ISDIR(info.st_mode):
        raise ConfigError(f"{option} {path}: is a folder, not a file",
                          hint=f"Give a file name in it, e.g. {path / ('run' + _suffix(option))}. {NOTHING_RAN}")
    if not stat.S_ISREG(info.st_mode):
        raise ConfigError(f"{option} {path}: not a regular file (a device, a FIFO or a socket); outputs are written "
                          "whole to a new file that then replaces the old one, so it would be replaced",
                          hint=f"Give the path of an ordinary file. {NOTHING_RAN}")


def _check_folder(option: str, folder: Path) -> Path | None:
    """None when `folder` exists and takes new files; `folder` when it is missing but can be made."""
    existing = folder
    while not os.path.lexists(existing):
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{option}: {existing} is a file, not a folder, so nothing can be written under it",
                          hint=f"Give a path in a folder. {NOTHING_RAN}")
    try:  # the one reliable test: access() says yes to root on a read-only file system
        handle, probe = tempfile.mkstemp(dir=existing, prefix=".agentpkg-probe-")
    except OSError as error:
        raise ConfigError(f"{option}: cannot write in {existing} ({error.strerror or error})",
                          hint=f"Give a path in a folder you may write to. {NOTHING_RAN}") from None
    os.close(handle)
    os.unlink(probe)
    return None if existing == folder else folder


def _same_file(one: Path, other: Path) -> bool:
    try:
        return os.path.samefile(one, other)
    except OSError:  # one of them does not exist (yet)
        return os.path.abspath(one) == os.path.abspath(other)


def _suffix(option: str) -> str:
    return {"--gif": ".gif", "--write-doc": ".md", "--record": ".mcap"}.get(option, ".json")
