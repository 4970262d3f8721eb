"""The `.agent` archive as a stream: pack into a file and read from one, in memory independent of its size.

`write_archive(sink, members)` writes exactly the bytes `pack_files` (below) gives for the same
files (it is what `pack_files` calls), reading each member from its own file object, so a 200 MB
package is packed in a few MB of memory. `read_stream(handle, limits, source, ...)` reads an
archive once, front to back, with every check `archive.read_archive` makes (names, kinds, links,
duplicates, member count and sizes, a gzip bomb stopped at the unpacked limit, bytes after the
gzip stream or after the tar's end marker, the index's format, every member's sha256 and size
against the index); each member is hashed as it passes and written to the sink the caller gives
for it (a file in an install's staging folder; none for the registry, which only verifies), and
only the members `keep` asks for (the manifest, the policy) are held in memory.

The archive's own sha256 is not computed here: whoever streamed the bytes to disk hashed them
on the way (`client.cache.fill`, `registry_server.blobs.BlobStore.receive`), so nothing is read twice.
"""
from __future__ import annotations

import gzip
import hashlib
import io
import tarfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Callable, Protocol

from agentpkg.manifests.errors import AgentpkgError, ArchiveError, PayloadTooLarge, VerificationError
from agentpkg.manifests.identifiers import show
from agentpkg.manifests.package_io.archive import (
    _READ_ERRORS,
    _TAR_OVERHEAD,
    COMPRESS_LEVEL,
    INDEX_FILE,
    LEGACY_COMPRESS_LEVELS,
    MAX_INDEX_BYTES,
    Limits,
    NameSpace,
    check_against_index,
    check_member,
    check_member_name,
    index_json,
    parse_index,
    sha256_hex,
    trailing_tar_bytes,
)

CHUNK = 1024 * 1024

# ISA-L's inflate is about twice zlib's here (inflating was half of an install's CPU; docs/registry.md):
# the same gzip format and the same checks (CRC, length, one stream); zlib where it is not installed
_decompressobj: Callable[..., isal_zlib.Decompress | zlib._Decompress]
_inflate_error: type[Exception]
try:
    from isal import isal_zlib
    _decompressobj = isal_zlib.decompressobj
    _inflate_error = isal_zlib.error  # type: ignore[assignment]  # isal's stub says `error: Exception`; it is the class
except ImportError:  # pragma: no cover - isal is a dependency, but a platform without its wheel still installs
    _decompressobj, _inflate_error = zlib.decompressobj, zlib.error
_INFLATE_ERRORS = (*_READ_ERRORS, _inflate_error)


class ByteSink(Protocol):
    """Where `write_archive` writes: a file, or a wrapper that hashes on the way."""

    def write(self, data: bytes, /) -> object: ...

    def flush(self) -> object: ...


class ByteSource(Protocol):
    """What `read_stream` reads: a file, or a wrapper that hashes on the way."""

    def read(self, size: int, /) -> bytes: ...


@dataclass(frozen=True)
class Member:
    """One file to pack: its name, size and sha256 (for the index) and how to open its content."""

    name: str
    size: int
    sha256: str
    open: Callable[[], BinaryIO]


def member_from_bytes(name: str, data: bytes) -> Member:
    return Member(name, len(data), hashlib.sha256(data).hexdigest(), lambda: io.BytesIO(data))


def member_from_file(name: str, path: Path) -> Member:
    """A member read from `path`, hashed now in chunks (the file is read again when packed)."""
    digest, size = hashlib.sha256(), 0
    with open(path, "rb") as handle:
        while chunk := handle.read(CHUNK):
            digest.update(chunk)
            size += len(chunk)
    return Member(name, size, digest.hexdigest(), lambda: open(path, "rb"))


def write_archive(sink: ByteSink, members: list[Member], level: int = COMPRESS_LEVEL) -> None:
    """Writes the archive of `members` into `sink`: the index first, then the files in sorted order,
    every varying header field fixed, gzip without a timestamp or name. Same members, same bytes."""
    clashes = NameSpace("pack")
    for member in members:  # first, so that two forms of one name are named together
        if member.name != INDEX_FILE:
            clashes.add(member.name)
    names = set()
    for member in members:
        check_member_name(member.name, "pack")
        if member.name == INDEX_FILE:
            raise ArchiveError(f"pack: '{INDEX_FILE}' is reserved for the archive index")
        if member.name in names:
            raise ArchiveError(f"pack: '{member.name}' is given twice")
        names.add(member.name)
    ordered = sorted(members, key=lambda m: m.name)
    index = index_json([(m.name, m.size, m.sha256) for m in ordered])
    with gzip.GzipFile(filename="", mode="wb", fileobj=sink, mtime=0, compresslevel=level) as gz:
        with tarfile.open(fileobj=gz, mode="w", format=tarfile.USTAR_FORMAT) as tar:
            _add(tar, INDEX_FILE, len(index), io.BytesIO(index))
            for member in ordered:
                with member.open() as handle:
                    _add(tar, member.name, member.size, handle)


def _add(tar: tarfile.TarFile, name: str, size: int, handle: BinaryIO) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = size, 0, 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    try:
        tar.addfile(info, handle)
    except OSError as error:  # tarfile copies exactly `size` bytes and raises if the file got shorter
        raise ArchiveError(f"pack: '{name}' changed while it was packed ({error})",
                           hint="Pack again once nothing writes to the agent folder.") from None


class _Inflater(io.RawIOBase):
    """The inflated bytes of a gzip file object, bounded, noting where the last non-zero byte was.

    The tar after the end-of-archive marker must be zeros only; knowing the position of the last
    non-zero byte handed out is enough to check that without keeping anything.
    """

    def __init__(self, raw: ByteSource, limit: int, source: str):
        self.raw, self.limit, self.source = raw, limit, source
        self.inflater = _decompressobj(wbits=31)
        self.pending, self.offset = memoryview(b""), 0  # inflated bytes not handed out yet: pending[offset:]
        self.position = 0  # bytes handed out so far
        self.last_nonzero = -1  # the position of the last non-zero byte handed out

    def readable(self) -> bool:
        return True

    # tarfile's seekable mode reads headers and members straight from here (its stream mode copies
    # every byte through a buffer of its own, a third of the read); it only ever seeks forward
    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self.position

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        if whence == io.SEEK_CUR:
            offset += self.position
        if whence == io.SEEK_END or offset < self.position:
            raise ArchiveError(f"{self.source}: not a readable agent archive (its tar headers point backwards)")
        while self.position < offset and self.read(min(offset - self.position, CHUNK)):
            pass
        return self.position

    def readinto(self, buffer) -> int:
        """Fills `buffer` whole unless the stream ends (tarfile takes a short read for the end)."""
        view = memoryview(buffer).cast("B")
        filled = 0
        while filled < len(view):
            if self.offset == len(self.pending):
                if self.inflater.eof:
                    break
                data = self.inflater.unconsumed_tail or self.raw.read(CHUNK)
                if not data:
                    raise ArchiveError(f"{self.source}: not a readable agent archive (the gzip stream is truncated)",
                                       hint="The file may be truncated; download or pack it again.")
                self.pending, self.offset = memoryview(self.inflater.decompress(data, CHUNK)), 0
                continue
            size = min(len(view) - filled, len(self.pending) - self.offset)
            piece = self.pending[self.offset:self.offset + size]
            view[filled:filled + size] = piece
            # (the common case, a last byte that is not zero, needs no copy)
            kept = size if piece[-1] != 0 else len(bytes(piece).rstrip(b"\0"))
            if kept:
                self.last_nonzero = self.position + filled + kept - 1
            self.offset += size
            filled += size
        self.position += filled
        if self.position > self.limit:
            raise PayloadTooLarge(f"{self.source}: unpacked size over the limit of {self.limit - _TAR_OVERHEAD} "
                                  "bytes")
        return filled

    def finish(self, tar_end: int) -> None:
        """Reads what is left; refuses anything but zeros after `tar_end` and anything after the gzip stream."""
        while self.read(CHUNK):
            pass
        if self.last_nonzero >= tar_end:
            raise trailing_tar_bytes(self.source)
        extra = len(self.inflater.unused_data) + len(self.raw.read(CHUNK))
        if extra:
            raise ArchiveError(f"{self.source}: {extra if extra < CHUNK else 'more than %d' % CHUNK} bytes follow the "
                               "end of the gzip stream; refused",
                               hint="`agentpkg pack` writes one gzip stream and nothing after it: something was "
                                    "appended to this archive.")


@dataclass
class StreamedArchive:
    """What `read_stream` found: the index, every member's (sha256, size), the members it kept."""

    index: dict
    members: dict[str, tuple[str, int]]
    kept: dict[str, bytes] = field(default_factory=dict)


Keep = Callable[[str, int], bool]
SinkFor = Callable[[str], BinaryIO]


def read_stream(handle: ByteSource, limits: Limits, source: str = "archive", *, keep: Keep | None = None,
                sink_for: SinkFor | None = None) -> StreamedArchive:
    """Reads and checks the archive in `handle` front to back (see the module docstring).

    `keep(name, size)`: hold that member in memory (`kept`); `sink_for(name)`: a writable file
    object for that member's bytes, closed after its last byte (the index is never written out).
    Raises like `read_archive`.
    """
    try:
        return _read(handle, limits, source, keep, sink_for)
    except AgentpkgError:
        raise
    except _INFLATE_ERRORS as error:
        raise ArchiveError(f"{source}: not a readable agent archive ({type(error).__name__}: {show(error, 200)})",
                           hint="The file may be truncated or not an .agent archive; pack it again.") from None


def _read(handle: ByteSource, limits: Limits, source: str, keep: Keep | None, sink_for: SinkFor | None):
    inflated = _Inflater(handle, limits.max_total_bytes + _TAR_OVERHEAD, source)
    members: dict[str, tuple[str, int]] = {}
    kept: dict[str, bytes] = {}
    seen: set[str] = set()
    names = NameSpace(source)
    index = None
    total = 0
    tar = tarfile.open(fileobj=inflated, mode="r:")
    for count, member in enumerate(tar, start=1):
        total = check_member(member, count, seen, total, limits, source)
        name = member.name
        seen.add(name)
        names.add(name)
        if name == INDEX_FILE and member.size > MAX_INDEX_BYTES:
            raise ArchiveError(f"{source}: {INDEX_FILE} is {member.size:,} bytes, over the limit of "
                               f"{MAX_INDEX_BYTES:,}; refused")
        hold = name == INDEX_FILE or (keep is not None and keep(name, member.size))
        sink = sink_for(name) if sink_for is not None and name != INDEX_FILE else None
        digest, got, parts = hashlib.sha256(), 0, []
        reader = tar.extractfile(member)
        if reader is None:  # cannot happen: check_member lets only regular files through
            raise ArchiveError(f"{source}: member '{show(name, 80)}' is not a regular file; refused")
        while chunk := reader.read(CHUNK):
            digest.update(chunk)
            got += len(chunk)
            if hold:
                parts.append(chunk)
            if sink is not None:
                sink.write(chunk)
        if sink is not None:
            sink.close()
        if got != member.size:
            raise ArchiveError(f"{source}: member '{name}' is truncated ({got} of {member.size} bytes)")
        if name == INDEX_FILE:
            index = b"".join(parts)
            continue
        members[name] = (digest.hexdigest(), got)
        if hold:
            kept[name] = b"".join(parts)
    inflated.finish(tar.offset)  # where the end-of-archive marker (or whatever stopped the reader) starts
    if index is None:
        raise ArchiveError(f"{source}: no {INDEX_FILE}; this is not an agent archive made by `agentpkg pack`")
    parsed = parse_index(index, source)
    check_against_index(parsed, members, source)
    return StreamedArchive(index=parsed, members=members, kept=kept)


# Verifying from a stream ------------------------------------------------------------------------
# `verify_files` reads the manifest and the policy; nothing else of a package is held in memory.
# The ONNX rules refuse more than 64 MB of float32 weights anyway (manifests.onnx_rules), so twice
# that is enough for any policy that could pass.
MAX_POLICY_BYTES = 128 * 1024 * 1024
MAX_MANIFEST_BYTES = 4 * 1024 * 1024  # manifests.toml_safe refuses documents long before this


# every kind's root files that verification reads whole (manifests/kinds.py, manifests/composite.py)
MANIFEST_NAMES = frozenset({"agent.toml", "composite.toml", "stack.toml", "stack.lock"})


def keep_for_verify() -> Keep:
    """Keeps the manifests (an agent's; a composite's three small files) and `.onnx` members, these up
    to `MAX_POLICY_BYTES` in all."""
    held = [0]

    def keep(name: str, size: int) -> bool:
        if name in MANIFEST_NAMES:
            return size <= MAX_MANIFEST_BYTES
        if name.endswith(".onnx") and held[0] + size <= MAX_POLICY_BYTES:
            held[0] += size
            return True
        return False
    return keep


class VerifiableFiles(Mapping):
    """A streamed archive's members as `verify_files` sees them: every name, the kept contents.

    Asking for a member that was not kept (a policy over `MAX_POLICY_BYTES`) is a clear refusal.
    """

    def __init__(self, streamed: StreamedArchive, source: str):
        self.streamed, self.source = streamed, source

    def __getitem__(self, name: str) -> bytes:
        if name in self.streamed.kept:
            return self.streamed.kept[name]
        if name in self.streamed.members:
            size = self.streamed.members[name][1]
            raise VerificationError(f"{self.source}: '{name}' is {size:,} bytes; verification reads at most "
                                    f"{MAX_POLICY_BYTES:,} bytes of ONNX policy (and 64 MB of weights pass the "
                                    "ONNX rules)", hint="Make the policy smaller.")
        raise KeyError(name)

    def __contains__(self, name: object) -> bool:  # Mapping's would read the member
        return name in self.streamed.members

    def __iter__(self):
        return iter(self.streamed.members)

    def __len__(self) -> int:
        return len(self.streamed.members)


def pack_files(files: dict[str, bytes], level: int = COMPRESS_LEVEL) -> bytes:
    """The archive bytes for `files` (relative path -> content). Same input, same bytes."""
    out = io.BytesIO()
    write_archive(out, [member_from_bytes(name, data) for name, data in files.items()], level)
    return out.getvalue()


def packs_to(files: dict[str, bytes], sha256: str) -> bool:
    """Whether `files` are exactly the archive `sha256`: packed now, or as an earlier agentpkg packed
    them (gzip level 9, before level 6), so an archive published then still matches its files."""
    return any(sha256_hex(pack_files(files, level)) == sha256 for level in (COMPRESS_LEVEL, *LEGACY_COMPRESS_LEVELS))
