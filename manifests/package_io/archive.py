"""The agent package archive (`.agent`): a reproducible, data-only gzip tar with a digest index.

Layout: `agentpkg-index.json` first (format, and each file's path, size and sha256), then the
files in sorted order. Every header field that could vary (mtime, uid, gid, names, mode) is fixed
and the gzip header carries no timestamp or file name, so the same files always give the same bytes
and the archive's sha256 is its identity.

Reading is written for archives from strangers: absolute paths, `..`, links, devices, duplicate
names, members missing from the index, digest mismatches, oversize members and archives, and file
kinds outside the data-only allow-list are all refused before anything is used, and so are two
names that would be one file on some file system (`README.md` and `readme.md` on macOS or
Windows, NFC and NFD forms of one name; a file that is also another's folder: `NameSpace`). So are bytes
after the gzip stream or after the tar's end-of-archive marker (anything there would be a second,
unchecked payload), member names outside `manifests.identifiers.check_file_path` (ASCII letters,
digits, `_ . -`, at most 255 characters and 8 parts: no control characters, no `..`), and an index
that is not exactly format 1 (bounded like every JSON document: `manifests.toml_safe.load_json`).
Every way reading can fail is an `ArchiveError` (or `IntegrityError` / `PayloadTooLarge`). This
module works on bytes in memory; `manifests.package_io.archive_stream` packs and reads the same format as a
stream (memory independent of the package's size) with the same checks; putting files on disk is
the client's job.
"""
from __future__ import annotations

import functools
import hashlib
import io
import json
import posixpath
import struct
import tarfile
import unicodedata
import zlib
from dataclasses import dataclass

from agentpkg.manifests.errors import AgentpkgError, ArchiveError, IntegrityError, PayloadTooLarge
from agentpkg.manifests.identifiers import check_file_path, show
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.toml_safe import load_json

INDEX_FILE = "agentpkg-index.json"
ARCHIVE_FORMAT = 1

# Data only: nothing in a package is ever executed or unpickled.
ALLOWED_SUFFIXES = (".toml", ".onnx", ".md", ".json", ".png", ".gif", ".jpg", ".jpeg", ".txt", ".csv", ".lock")  # .lock: a composite's stack.lock (TOML)
PICKLE_SUFFIXES = (".pkl", ".pickle", ".pt", ".pth", ".zip", ".ckpt", ".joblib", ".npy", ".npz", ".bin", ".h5")
CODE_SUFFIXES = (".py", ".pyc", ".so", ".dll", ".dylib", ".sh", ".exe", ".js", ".bat")


@dataclass(frozen=True)
class Limits:
    """Size limits for reading archives; generous for policies, tight for zip bombs."""

    max_archive_bytes: int = 64 * 1024 * 1024
    max_member_bytes: int = 32 * 1024 * 1024
    max_total_bytes: int = 128 * 1024 * 1024
    max_members: int = 256


DEFAULT_LIMITS = Limits()
# packing: level 6 is 2.4x faster than 9 on 100 MB for < 1% more bytes (measured on 2 cores); changing it
# changes every archive's digest, so it is fixed here for reproducibility
COMPRESS_LEVEL = 6
# what agentpkg packed with before: the same files gave other bytes, so a digest of then is honoured
LEGACY_COMPRESS_LEVELS = (9,)


def package_limits(max_package_bytes: int) -> Limits:
    """The reading limits for packages of up to `max_package_bytes` (the registry's one size limit).

    A member may be as large as the package; everything unpacked at most twice it (and never less
    than the defaults), so a gzip bomb stops there. What is held in memory is bounded separately by
    whoever reads (`archive_stream.read_stream`'s `keep`).
    """
    return Limits(max_archive_bytes=max_package_bytes,
                  max_member_bytes=max(DEFAULT_LIMITS.max_member_bytes, max_package_bytes),
                  max_total_bytes=max(DEFAULT_LIMITS.max_total_bytes, 2 * max_package_bytes))
_TAR_OVERHEAD = 1024 * 1024  # headers and padding around the members
MAX_INDEX_BYTES = 1024 * 1024
_INDEX_KEYS = {"format", "files"}
_ENTRY_KEYS = {"path", "size", "sha256"}
# what can go wrong inside tarfile / zlib on hostile bytes; all of it means "not a readable archive"
_READ_ERRORS = (tarfile.TarError, EOFError, zlib.error, OSError, ValueError, struct.error, OverflowError,
                RecursionError, MemoryError)


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def check_member_name(name: str, where: str = "archive") -> str:
    """A safe relative POSIX path of an allowed file kind, or a clear ArchiveError."""
    if not isinstance(name, str):
        raise ArchiveError(f"{where}: a member name is not text; refused")
    shown = show(name, 80)
    if not name or name.startswith("/") or (len(name) > 1 and name[1] == ":") or "\\" in name:
        raise ArchiveError(f"{where}: member '{shown}' has an absolute or non-POSIX path; refused",
                           hint="Archives may only hold relative paths inside the agent folder.")
    parts = name.split("/")
    if any(p in ("", ".", "..") for p in parts) or posixpath.normpath(name) != name:
        raise ArchiveError(f"{where}: member '{shown}' escapes or is not a plain path ('..', '.', '//'); refused",
                           hint="This archive may try to write outside its folder (path traversal).")
    try:
        check_file_path(name, "member name")
    except ValueError as error:
        raise ArchiveError(f"{where}: {error}; refused",
                           hint="Names in an archive are plain ASCII paths; control characters, spaces and "
                                "other characters could disguise what is installed.") from None
    check_file_kind(name, where)
    return name


@functools.lru_cache(maxsize=4096)
def folded_name(name: str) -> str:
    """A path as a case-insensitive, Unicode-normalising file system (macOS, Windows) compares it."""
    return unicodedata.normalize("NFD", unicodedata.normalize("NFD", name).casefold())


def _shown(name: str) -> str:
    return show(name, 80) if name.isascii() else ascii(name)[1:-1]  # NFC and NFD look alike: show the code points


class NameSpace:
    """The names of one package as every file system sees them: `add` refuses a second name for a file.

    Two names clash when they fold to the same path (`folded_name`), or when one is a file and the
    other puts something inside it as a folder; exact repeats are the callers' own check.
    """

    def __init__(self, where: str):
        self.where = where
        self.files: dict[str, str] = {}  # folded path -> the name as given
        self.folders: dict[str, str] = {}  # folded folder -> a name inside it

    def add(self, name: str) -> None:
        key = folded_name(name)
        other = self.files.get(key)
        if other is not None and other != name:
            raise self._clash(f"'{_shown(other)}' and '{_shown(name)}' are one file on a case-insensitive or "
                              "Unicode-normalising file system (macOS, Windows)")
        if key in self.folders:
            raise self._clash(f"'{_shown(name)}' is a file, and a folder of '{_shown(self.folders[key])}'")
        parts = key.split("/")
        for i in range(1, len(parts)):
            folder = "/".join(parts[:i])
            if folder in self.files:
                raise self._clash(f"'{_shown(self.files[folder])}' is a file, and a folder of '{_shown(name)}'")
            self.folders.setdefault(folder, name)
        self.files[key] = name

    def _clash(self, why: str) -> ArchiveError:
        return ArchiveError(f"{self.where}: {why}; refused",
                            hint="Rename one of them: installed there, one would overwrite the other or the "
                                 "install would fail.")


def check_file_kind(name: str, where: str) -> None:
    lower = name.lower()
    if name == INDEX_FILE:
        return
    if lower.endswith(PICKLE_SUFFIXES):
        raise ArchiveError(
            f"{where}: '{name}' is a pickle-based or opaque model file; packages are data only",
            hint="Loading a pickle (an SB3 .zip, a torch .pt) runs its author's code. Export the policy to "
                 "ONNX (torch.onnx.export(..., dynamo=False)) and declare it as policy.file.",
        )
    if lower.endswith(CODE_SUFFIXES):
        raise ArchiveError(f"{where}: '{name}' is code; packages are data only and never run anything",
                           hint="Keep training code in the agent's source folder; it is not packed.")
    if not lower.endswith(ALLOWED_SUFFIXES):
        raise ArchiveError(f"{where}: '{name}' is not an allowed file kind",
                           hint=f"Allowed: {', '.join(ALLOWED_SUFFIXES)}.")


@dataclass
class ArchiveContents:
    files: dict[str, bytes]
    index: dict
    data: bytes  # the archive itself

    @property
    def size(self) -> int:
        return len(self.data)

    @functools.cached_property
    def sha256(self) -> str:
        # hashed on first use only: an install has checked the digest already while downloading
        return sha256_hex(self.data)


def build_index(files: dict[str, bytes]) -> bytes:
    return index_json([(p, len(files[p]), sha256_hex(files[p])) for p in files])


def index_json(entries: list[tuple[str, int, str]]) -> bytes:
    """`agentpkg-index.json` for (path, size, sha256) entries, in its one reproducible form."""
    rows = [{"path": p, "size": size, "sha256": sha} for p, size, sha in sorted(entries)]
    return json.dumps({"format": ARCHIVE_FORMAT, "files": rows}, indent=2, sort_keys=True).encode() + b"\n"


def read_archive(data: bytes, limits: Limits = DEFAULT_LIMITS, source: str = "archive") -> ArchiveContents:
    """Safely reads archive bytes; raises on anything unsafe, IntegrityError on digest mismatches."""
    if len(data) > limits.max_archive_bytes:
        raise PayloadTooLarge(f"{source}: archive is {len(data)} bytes, over the limit of {limits.max_archive_bytes}")
    try:
        files = _read_members(_inflate(data, limits, source), limits, source)
    except AgentpkgError:
        raise
    except _READ_ERRORS as error:
        raise ArchiveError(f"{source}: not a readable agent archive ({type(error).__name__}: {show(error, 200)})",
                           hint="The file may be truncated or not an .agent archive; pack it again.") from None
    if INDEX_FILE not in files:
        raise ArchiveError(f"{source}: no {INDEX_FILE}; this is not an agent archive made by `agentpkg pack`")
    index = parse_index(files.pop(INDEX_FILE), source)
    check_against_index(index, {name: (sha256_hex(content), len(content)) for name, content in files.items()},
                        source)
    return ArchiveContents(files=files, index=index, data=data)


def check_against_index(index: dict, found: dict[str, tuple[str, int]], source: str) -> None:
    """Refuses members (name -> (sha256, size), as read) that are not exactly what the index lists."""
    entries = {e["path"]: e for e in index["files"]}
    problems = []
    for name in sorted(set(found) - set(entries)):
        problems.append(Problem(Where(file=name), f"'{name}' is in the archive but not in its index"))
    for name in sorted(set(entries) - set(found)):
        problems.append(Problem(Where(file=name), f"'{name}' is in the index but missing from the archive"))
    for name in sorted(set(found) & set(entries)):
        digest, size = found[name]
        if digest != entries[name]["sha256"] or size != entries[name]["size"]:
            problems.append(Problem(Where(file=name), f"'{name}': sha256 {digest[:12]}... does not match the index "
                                    f"({entries[name]['sha256'][:12]}...): the file was changed after packing"))
    if problems:
        raise IntegrityError(f"{source}: the archive's contents do not match its index:", problems=problems,
                             hint="Do not use this archive; get it again from its source or pack it again.")


def _inflate(data: bytes, limits: Limits, source: str) -> bytes:
    # One-shot inflate (about twice as fast as tarfile's streaming reads), capped so a gzip bomb
    # stops at the unpacked-size limit instead of filling memory.
    inflater = zlib.decompressobj(wbits=31)
    raw = inflater.decompress(data, limits.max_total_bytes + _TAR_OVERHEAD)
    if inflater.unconsumed_tail:
        raise PayloadTooLarge(f"{source}: unpacked size over the limit of {limits.max_total_bytes} bytes")
    if not inflater.eof:
        raise ArchiveError(f"{source}: not a readable agent archive (the gzip stream is truncated)",
                           hint="The file may be truncated; download or pack it again.")
    if inflater.unused_data:
        raise ArchiveError(f"{source}: {len(inflater.unused_data)} bytes follow the end of the gzip stream; refused",
                           hint="`agentpkg pack` writes one gzip stream and nothing after it: something was "
                                "appended to this archive.")
    return raw


def _read_members(raw: bytes, limits: Limits, source: str) -> dict[str, bytes]:
    files: dict[str, bytes] = {}
    names = NameSpace(source)
    total = 0
    with tarfile.open(fileobj=io.BytesIO(raw), mode="r:") as tar:
        for count, member in enumerate(tar, start=1):
            total = check_member(member, count, files, total, limits, source)
            names.add(member.name)
            handle = tar.extractfile(member)
            content = handle.read() if handle else b""
            if len(content) != member.size:
                raise ArchiveError(f"{source}: member '{member.name}' is truncated ({len(content)} of {member.size} "
                                   "bytes)")
            files[member.name] = content
        end = tar.offset  # where the end-of-archive marker (or whatever stopped the reader) starts
    if raw.count(0, end) != len(raw) - end:
        raise trailing_tar_bytes(source)
    return files


def trailing_tar_bytes(source: str) -> ArchiveError:
    return ArchiveError(f"{source}: bytes follow the tar end-of-archive marker (or an unreadable header); refused",
                        hint="`agentpkg pack` pads the tar with zeros only: something was hidden in this archive.")


def check_member(member: tarfile.TarInfo, count: int, seen, total: int, limits: Limits, source: str) -> int:
    """Refuses a member that is not a plain, allowed, bounded file seen once; returns the new unpacked total."""
    if count > limits.max_members:
        raise ArchiveError(f"{source}: more than {limits.max_members} members; refused")
    name = member.name
    if member.issym() or member.islnk():
        raise ArchiveError(f"{source}: member '{show(name, 80)}' is a "
                           f"{'symbolic' if member.issym() else 'hard'} link (to '{show(member.linkname, 80)}'); "
                           "links are refused",
                           hint="Links can point outside the agent folder. Pack real files only.")
    if member.type not in (tarfile.REGTYPE, tarfile.AREGTYPE):
        raise ArchiveError(f"{source}: member '{show(name, 80)}' is not a regular file (a directory, device, "
                           "fifo or sparse file); refused")
    check_member_name(name, source)
    if name in seen:
        raise ArchiveError(f"{source}: member '{name}' appears twice; refused",
                           hint="A duplicate could hide different content behind one name.")
    if member.size > limits.max_member_bytes:
        raise PayloadTooLarge(f"{source}: member '{name}' is {member.size} bytes, over the "
                              f"per-file limit of {limits.max_member_bytes}")
    total += member.size
    if total > limits.max_total_bytes:
        raise PayloadTooLarge(f"{source}: unpacked size over the limit of {limits.max_total_bytes} bytes")
    return total


def parse_index(data: bytes, source: str = "archive") -> dict:
    """`agentpkg-index.json` as `{"format": 1, "files": [{path, size, sha256}, ...]}`, or a clear ArchiveError."""
    index = load_json(data, f"{source}: {INDEX_FILE}", "archive index", ArchiveError, max_bytes=MAX_INDEX_BYTES)
    if not isinstance(index, dict) or set(index) != _INDEX_KEYS:
        keys = ", ".join(sorted(map(str, index))) if isinstance(index, dict) else type(index).__name__
        raise ArchiveError(f"{source}: {INDEX_FILE} is malformed: it holds {show(keys, 80)}, not exactly "
                           "format and files")
    found = index["format"]
    if type(found) is not int or found != ARCHIVE_FORMAT:
        raise ArchiveError(f"{source}: unknown archive format {show(found, 20)} (this agentpkg reads format "
                           f"{ARCHIVE_FORMAT})", hint="The archive was made by another tool or a newer agentpkg; "
                                                      "pack it again with this one.")
    if not isinstance(index["files"], list):
        raise ArchiveError(f"{source}: {INDEX_FILE} is malformed: files is not a list")
    seen = set()
    names = NameSpace(f"{source}: {INDEX_FILE}")
    for i, entry in enumerate(index["files"]):
        if not (isinstance(entry, dict) and set(entry) == _ENTRY_KEYS and isinstance(entry["path"], str)
                and type(entry["size"]) is int and entry["size"] >= 0 and isinstance(entry["sha256"], str)
                and len(entry["sha256"]) == 64 and all(c in "0123456789abcdef" for c in entry["sha256"])):
            raise ArchiveError(f"{source}: {INDEX_FILE} is malformed: files[{i}] is not "
                               "{path, size, sha256 (64 hex digits)}")
        check_member_name(entry["path"], f"{source}: {INDEX_FILE}")
        if entry["path"] in seen:
            raise ArchiveError(f"{source}: {INDEX_FILE} lists '{entry['path']}' twice; refused")
        seen.add(entry["path"])
        names.add(entry["path"])
    return index
