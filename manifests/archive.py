"""The agent package archive (`.agent`): a reproducible, data-only gzip tar with a digest index.

Layout: `agentpkg-index.json` first (format, and each file's path, size and sha256), then the
files in sorted order. Every header field that could vary (mtime, uid, gid, names, mode) is fixed
and the gzip header carries no timestamp or file name, so the same files always give the same bytes
and the archive's sha256 is its identity.

Reading is written for archives from strangers: absolute paths, `..`, links, devices, duplicate
names, members missing from the index, digest mismatches, oversize members and archives, and file
kinds outside the data-only allow-list are all refused before anything is used. This module works
on bytes in memory; putting files on disk is the client's job.
"""
from __future__ import annotations

import functools
import gzip
import hashlib
import io
import json
import posixpath
import tarfile
import zlib
from dataclasses import dataclass

from manifests.errors import ArchiveError, IntegrityError, PayloadTooLarge

INDEX_FILE = "agentpkg-index.json"
ARCHIVE_FORMAT = 1
ARCHIVE_SUFFIX = ".agent"

# Data only: nothing in a package is ever executed or unpickled.
ALLOWED_SUFFIXES = (".toml", ".onnx", ".md", ".json", ".png", ".gif", ".jpg", ".jpeg", ".txt", ".csv")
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
_TAR_OVERHEAD = 1024 * 1024  # headers and padding around the members


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def check_member_name(name: str, where: str = "archive") -> str:
    """A safe relative POSIX path of an allowed file kind, or a clear ArchiveError."""
    if not name or name.startswith("/") or (len(name) > 1 and name[1] == ":") or "\\" in name:
        raise ArchiveError(f"{where}: member '{name}' has an absolute or non-POSIX path; refused",
                           hint="Archives may only hold relative paths inside the agent folder.")
    parts = name.split("/")
    if any(p in ("", ".", "..") for p in parts) or posixpath.normpath(name) != name:
        raise ArchiveError(f"{where}: member '{name}' escapes or is not a plain path ('..', '.', '//'); refused",
                           hint="This archive may try to write outside its folder (path traversal).")
    check_file_kind(name, where)
    return name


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
    entries = [{"path": p, "size": len(files[p]), "sha256": sha256_hex(files[p])} for p in sorted(files)]
    return json.dumps({"format": ARCHIVE_FORMAT, "files": entries}, indent=2, sort_keys=True).encode() + b"\n"


def pack_files(files: dict[str, bytes]) -> bytes:
    """The archive bytes for `files` (relative path -> content). Same input, same bytes."""
    for name in files:
        check_member_name(name, "pack")
        if name == INDEX_FILE:
            raise ArchiveError(f"pack: '{INDEX_FILE}' is reserved for the archive index")
    members = [(INDEX_FILE, build_index(files))] + [(p, files[p]) for p in sorted(files)]
    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            tar.addfile(info, io.BytesIO(data))
    out = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=out, mtime=0, compresslevel=9) as gz:
        gz.write(raw.getvalue())
    return out.getvalue()


def read_archive(data: bytes, limits: Limits = DEFAULT_LIMITS, source: str = "archive") -> ArchiveContents:
    """Safely reads archive bytes; raises on anything unsafe, IntegrityError on digest mismatches."""
    if len(data) > limits.max_archive_bytes:
        raise PayloadTooLarge(f"{source}: archive is {len(data)} bytes, over the limit of {limits.max_archive_bytes}")
    files: dict[str, bytes] = {}
    total = 0
    try:
        # One-shot inflate (about twice as fast as tarfile's streaming reads), capped so a gzip
        # bomb stops at the unpacked-size limit instead of filling memory.
        inflater = zlib.decompressobj(wbits=31)
        raw = inflater.decompress(data, limits.max_total_bytes + _TAR_OVERHEAD)
        if inflater.unconsumed_tail:
            raise PayloadTooLarge(f"{source}: unpacked size over the limit of {limits.max_total_bytes} bytes")
        if not inflater.eof:
            raise ArchiveError(f"{source}: not a readable agent archive (the gzip stream is truncated)",
                               hint="The file may be truncated; download or pack it again.")
        with tarfile.open(fileobj=io.BytesIO(raw), mode="r:") as tar:
            for count, member in enumerate(tar, start=1):
                if count > limits.max_members:
                    raise ArchiveError(f"{source}: more than {limits.max_members} members; refused")
                name = member.name
                if member.issym() or member.islnk():
                    raise ArchiveError(f"{source}: member '{name}' is a {'symbolic' if member.issym() else 'hard'} "
                                       f"link (to '{member.linkname}'); links are refused",
                                       hint="Links can point outside the agent folder. Pack real files only.")
                if not member.isreg():
                    raise ArchiveError(f"{source}: member '{name}' is not a regular file (a directory, device or "
                                       "fifo); refused")
                check_member_name(name, source)
                if name in files:
                    raise ArchiveError(f"{source}: member '{name}' appears twice; refused",
                                       hint="A duplicate could hide different content behind one name.")
                if member.size > limits.max_member_bytes:
                    raise PayloadTooLarge(f"{source}: member '{name}' is {member.size} bytes, over the "
                                          f"per-file limit of {limits.max_member_bytes}")
                total += member.size
                if total > limits.max_total_bytes:
                    raise PayloadTooLarge(f"{source}: unpacked size over the limit of {limits.max_total_bytes} bytes")
                handle = tar.extractfile(member)
                files[name] = handle.read() if handle else b""
    except (tarfile.TarError, EOFError, zlib.error, OSError, ValueError) as error:
        raise ArchiveError(f"{source}: not a readable agent archive ({error})",
                           hint="The file may be truncated or not an .agent archive; pack it again.") from None
    if INDEX_FILE not in files:
        raise ArchiveError(f"{source}: no {INDEX_FILE}; this is not an agent archive made by `agentpkg pack`")
    index_bytes = files.pop(INDEX_FILE)
    try:
        index = json.loads(index_bytes)
        entries = {e["path"]: e for e in index["files"]}
    except (ValueError, KeyError, TypeError):
        raise ArchiveError(f"{source}: {INDEX_FILE} is malformed") from None
    problems = []
    for name in sorted(set(files) - set(entries)):
        problems.append(f"'{name}' is in the archive but not in its index")
    for name in sorted(set(entries) - set(files)):
        problems.append(f"'{name}' is in the index but missing from the archive")
    for name in sorted(set(files) & set(entries)):
        digest = sha256_hex(files[name])
        if digest != entries[name].get("sha256") or len(files[name]) != entries[name].get("size"):
            problems.append(f"'{name}': sha256 {digest[:12]}... does not match the index "
                            f"({str(entries[name].get('sha256'))[:12]}...): the file was changed after packing")
    if problems:
        raise IntegrityError(f"{source}: the archive's contents do not match its index:", problems=problems,
                             hint="Do not use this archive; get it again from its source or pack it again.")
    return ArchiveContents(files=files, index=index, data=data)
