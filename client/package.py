"""Agent packages on disk: read an agent folder or `.agent` archive, pack, and extract safely.

A folder contributes only the files its manifest declares (agent.toml, the policy, `files`), so
training code and logs beside them are never packed. Writes are atomic: a temp file or folder in
the same parent, then a rename.

Publishing, packing and installing stream (`manifests.package_io.archive_stream`): `packed` verifies a folder
or an archive file holding only its manifest and policy in memory and gives an archive file to
upload; `pack_folder` writes the archive in chunks; `extract_archive` unpacks a verified archive
file member by member into the store. Memory does not grow with the package.

An installed agent is verified in full the first time it is loaded (`load_installed`) and the
verification recorded beside it, so that running it again imports neither `onnx` nor the sandbox.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable, Iterator

from agentpkg.client.verified_record import VERIFIED_RECORD, plan_holds, read_record, record_facts, record_warnings
from agentpkg.manifests.composite import COMPOSITE_FILE, CompositeManifest
from agentpkg.manifests.errors import ArchiveError, ManifestError, NotFound, PayloadTooLarge
from agentpkg.manifests.manifest import MANIFEST_FILE, AgentManifest, load_manifest
from agentpkg.manifests.package_io import ARCHIVE_SUFFIX
from agentpkg.manifests.package_io.archive import DEFAULT_LIMITS, Limits, read_archive, sha256_hex
from agentpkg.manifests.package_io.archive_stream import (
    MAX_MANIFEST_BYTES,
    ByteSink,
    Member,
    VerifiableFiles,
    keep_for_verify,
    member_from_file,
    read_stream,
    write_archive,
)
from agentpkg.manifests.package_io.files import write_atomic, write_atomic_stream
from agentpkg.manifests.runner_plan import RunnerPlan
from agentpkg.manifests.verify import VerifiedPackage, verify_files, verify_package

ROOT_MANIFESTS = (MANIFEST_FILE, COMPOSITE_FILE)  # what install checks the identity of (an agent's, a composite's)


@dataclass
class LoadedPackage:
    """A package's files in memory, where they came from and, for archives, the archive digest."""

    files: Mapping[str, bytes]
    source: str
    archive_sha256: str | None = None
    archive_size: int | None = None


def read_folder(folder: Path) -> LoadedPackage:
    folder = Path(folder)
    manifest = load_manifest(folder)
    files = {name: path.read_bytes() for name, path in _declared_paths(folder, manifest).items()}
    return LoadedPackage(files=files, source=str(folder))


def _declared_paths(folder: Path, manifest: AgentManifest) -> dict[str, Path]:
    """The declared files that exist, each a real file inside the folder (missing ones verify reports)."""
    found = {}
    root = folder.resolve()
    for name in manifest.packed_files():
        path = folder / name
        if path.is_symlink():
            raise ArchiveError(f"{path}: is a symbolic link; packages hold real files only",
                               hint="Copy the file into the agent folder instead of linking it.")
        if not path.resolve().is_relative_to(root):
            raise ArchiveError(f"{path}: lies outside the agent folder {folder}")
        if path.is_file():
            found[name] = path
    return found


class _FolderFiles(Mapping):
    """A folder's declared files as `verify_files` sees them: every name, each read only when asked
    for (verification reads the manifest and the policy)."""

    def __init__(self, paths: dict[str, Path]):
        self.paths = paths
        self.read: dict[str, bytes] = {}  # what was asked for (the manifest and the policy), read once

    def __getitem__(self, name: str) -> bytes:
        if name not in self.read:
            self.read[name] = self.paths[name].read_bytes()
        return self.read[name]

    def __contains__(self, name: object) -> bool:  # Mapping's would read the file
        return name in self.paths

    def __iter__(self):
        return iter(self.paths)

    def __len__(self) -> int:
        return len(self.paths)


def verify_folder(folder: Path) -> tuple[VerifiedPackage, list[Member]]:
    """Verifies an agent folder and lists its members for packing, holding only the manifest and policy."""
    folder = Path(folder)
    paths = _declared_paths(folder, load_manifest(folder))
    verified = verify_files(_FolderFiles(paths), str(folder))
    return verified, [member_from_file(name, path) for name, path in paths.items()]


def read_archive_file(path: Path, limits: Limits = DEFAULT_LIMITS) -> LoadedPackage:
    data = Path(path).read_bytes()
    contents = read_archive(data, limits, str(path))
    return LoadedPackage(files=contents.files, source=str(path), archive_sha256=contents.sha256,
                         archive_size=contents.size)


def load_package(path: str | os.PathLike) -> LoadedPackage:
    """A folder holding agent.toml, or an .agent archive."""
    path = Path(path)
    if path.is_dir():
        return read_folder(path)
    if path.is_file() and path.name == MANIFEST_FILE:
        raise ManifestError(f"{path}: the manifest alone; a package is the agent folder that holds it",
                            hint=f"Give the folder: {path.parent}.")
    if path.is_file() and path.suffix == ".toml":  # a stack file, say: not a package until it is published
        raise ManifestError(f"{path}: a TOML file, not an agent folder or .agent archive",
                            hint=f"A stack file with a [package] table is published as a composite with `agentpkg "
                                 f"publish {path}` and checked with `runtime check {path}`.")
    if path.is_file():
        return read_archive_file(path)
    raise NotFound(f"{path}: no such agent folder or archive",
                   hint=f"Give a folder with an {MANIFEST_FILE} or a file made by `agentpkg pack`.")


def verify_path(path: str | os.PathLike) -> tuple[LoadedPackage, VerifiedPackage]:
    package = load_package(path)
    return package, verify_files(package.files, package.source)


def load_installed(folder: Path, sha256: str) -> tuple[LoadedPackage, VerifiedPackage]:
    """An installed agent (the store folder of archive `sha256`), verified as `verify_path` verifies it.

    The first load runs every check and writes the verification record beside the files
    (`client/verified_record.py`: the verify rules, the archive digest, the sha256 of the manifest
    and of the policy, verify's warnings and the runner's plan). A later load that finds the record
    matching the files checks everything again but the graph (`verify_files(graph_warnings=)`): the
    graph inspection is what imports `onnx` and runs the model in the sandbox; `client.agent.load`
    does not even get here then (`on_record`). A changed file, a reinstall (a new folder) or stricter
    rules verify in full again. A store that cannot be written is verified in full every time.
    Other files are read only when asked for.
    """
    folder = Path(folder)
    manifest = load_manifest(folder)
    files = _FolderFiles(_declared_paths(folder, manifest))
    digests = {name: sha256_hex(files[name]) for name in (MANIFEST_FILE, manifest.policy.file) if name in files}
    facts = record_facts(sha256, digests)
    record = read_record(folder / VERIFIED_RECORD)
    warnings = record_warnings(record) if record is not None else None
    on_record = (record is not None and {k: record.get(k) for k in facts} == facts and warnings is not None
                 and record.get("policy") == manifest.policy.file and plan_holds(record.get("plan")))
    source = str(folder)
    if on_record:
        verified = verify_files(files, source, graph_warnings=warnings)
    else:
        verified = verify_files(files, source)
        kept = {**facts, "policy": manifest.policy.file, "warnings": verified.warnings,
                "plan": RunnerPlan.of(verified.manifest).to_record()}
        try:
            write_atomic(folder / VERIFIED_RECORD, json.dumps(kept).encode())
        except OSError:  # a read-only store: verified in full each time
            pass
    return LoadedPackage(files=files, source=source, archive_sha256=sha256), verified


def archive_name(manifest: AgentManifest) -> str:
    return f"{manifest.name}-{manifest.version}{ARCHIVE_SUFFIX}"


@dataclass
class PackResult:
    path: Path
    manifest: AgentManifest
    sha256: str
    size: int


def pack_folder(folder: str | os.PathLike, output: str | os.PathLike | None = None) -> PackResult:
    """Verifies the folder, then writes its archive atomically (default: `<name>-<version>.agent`)."""
    if not Path(folder).is_dir():
        load_package(folder)  # a missing path says so; an archive is refused below
        raise ManifestError(f"{folder}: pack takes an agent folder, not an archive")
    verified, members = verify_folder(Path(folder))
    target = Path(output) if output else Path(folder).parent / archive_name(verified.manifest)
    if target.is_dir():
        target = target / archive_name(verified.manifest)
    sha256, size = _write_atomic_stream(target, lambda sink: write_archive(sink, members))
    return PackResult(path=target, manifest=verified.manifest, sha256=sha256, size=size)


class _HashingWriter:
    """Counts and hashes what is written through it to `handle` (None: hash only)."""

    def __init__(self, handle: BinaryIO | None):
        self.handle = handle
        self.digest = hashlib.sha256()
        self.size = 0

    def write(self, data: bytes) -> int:
        self.digest.update(data)
        self.size += len(data)
        if self.handle is not None:
            self.handle.write(data)
        return len(data)

    def flush(self) -> None:
        if self.handle is not None:
            self.handle.flush()


class _HashingReader:
    """Hashes what is read through it: an archive file's sha256 taken while it is checked."""

    def __init__(self, handle: BinaryIO):
        self.handle = handle
        self.digest = hashlib.sha256()
        self.size = 0

    def read(self, size: int = -1) -> bytes:
        data = self.handle.read(size)
        self.digest.update(data)
        self.size += len(data)
        return data


def _write_atomic_stream(target: Path, write: Callable[[ByteSink], None]) -> tuple[str, int]:
    """`write_atomic_stream` of `write(sink)` to `target`, hashed on the way; returns (sha256, size)."""
    sink = _HashingWriter(None)

    def hashed(handle: BinaryIO) -> None:
        sink.handle = handle
        write(sink)
    write_atomic_stream(target, hashed)
    return sink.digest.hexdigest(), sink.size


@dataclass
class PackedArchive:
    """An archive ready to upload: verified, its sha256 and size known, as bytes or as a file."""

    manifest: AgentManifest | CompositeManifest
    sha256: str
    size: int
    upload: bytes | Path  # the archive's bytes, or the file holding them


@contextmanager
def packed(source: str | os.PathLike | bytes, limits: Limits) -> Iterator[PackedArchive]:
    """`source` verified and as an archive: bytes as they are; an archive file read once as a stream
    (hashed on the way); a folder packed in chunks into a temp file, removed afterwards."""
    if isinstance(source, (bytes, bytearray)):
        data = bytes(source)
        verified = verify_package(read_archive(data, limits, source="archive").files, "archive")
        yield PackedArchive(verified.manifest, sha256_hex(data), len(data), upload=data)
        return
    path = Path(source)
    if path.is_file():
        size = path.stat().st_size
        if size > limits.max_archive_bytes:
            raise PayloadTooLarge(f"{path}: the archive is {size:,} bytes, over the limit of "
                                  f"{limits.max_archive_bytes:,}")
        with open(path, "rb") as handle:
            reader = _HashingReader(handle)
            streamed = read_stream(reader, limits, str(path), keep=keep_for_verify())
        verified = verify_package(VerifiableFiles(streamed, str(path)), str(path))
        yield PackedArchive(verified.manifest, reader.digest.hexdigest(), reader.size, upload=path)
        return
    if not path.is_dir():
        load_package(path)  # says what is missing
    verified, members = verify_folder(path)
    with tempfile.TemporaryDirectory(prefix="agentpkg-publish-") as folder:
        target = Path(folder) / archive_name(verified.manifest)
        sha256, size = _write_atomic_stream(target, lambda sink: write_archive(sink, members))
        yield PackedArchive(verified.manifest, sha256, size, upload=target)


def archive_digest(source: str | os.PathLike | bytes, limits: Limits) -> tuple[AgentManifest | CompositeManifest, str]:
    """The manifest and archive sha256 of a verified `source`, packing a folder only through a hash."""
    if isinstance(source, (bytes, bytearray)) or not Path(source).is_dir():
        with packed(source, limits) as archive:
            return archive.manifest, archive.sha256
    verified, members = verify_folder(Path(source))
    sink = _HashingWriter(None)
    write_archive(sink, members)
    return verified.manifest, sink.digest.hexdigest()


def extract_files(files: dict[str, bytes], target: Path,
                  replaceable: Callable[[Path], bool] | None = None) -> Path:
    """Writes checked files into `target` atomically: a temp folder beside it, then a rename.

    Names were already checked by `read_archive` (no absolute paths, no `..`); each path is checked
    again against the temp folder so nothing can land outside it. Something already at `target`
    is deleted only when it is a real folder (not a link) and `replaceable(target)` says it is
    ours to replace (the store passes "a complete install of this same name and version");
    otherwise it is left alone and the extraction is refused.
    """
    with _staging(target, replaceable) as place:
        for name, data in files.items():
            place(name).write_bytes(data)
    return Path(target)


def extract_archive(archive: Path, target: Path, replaceable: Callable[[Path], bool] | None, limits: Limits,
                    source: str, check: Callable[[dict[str, bytes]], None], extra: dict[str, bytes]) -> Path:
    """Unpacks a verified archive file into `target` atomically, member by member as it streams.

    Each member is checked as `read_archive` checks it, and against the archive's index, while it
    is written into the temp folder; `check(kept)` then sees the manifest (the only member held in
    memory) before `extra` files are added and the folder is renamed into place. Any refusal
    removes the temp folder: nothing is ever half-visible at `target`.
    """
    with _staging(target, replaceable) as place, open(archive, "rb") as handle:
        streamed = read_stream(handle, limits, source, sink_for=lambda name: open(place(name), "wb"),
                               keep=lambda name, size: name in ROOT_MANIFESTS and size <= MAX_MANIFEST_BYTES)
        check(streamed.kept)
        for name, data in extra.items():
            place(name).write_bytes(data)
    return Path(target)


@contextmanager
def _staging(target: Path, replaceable: Callable[[Path], bool] | None) -> Iterator[Callable[[str], Path]]:
    """A temp folder beside `target`, renamed to it when the block succeeds and removed otherwise;
    yields `place(name)`: the path for a member there, checked to stay inside, its folder made."""
    target = Path(target)
    if os.path.lexists(target) and not (target.is_dir() and not target.is_symlink()
                                        and replaceable is not None and replaceable(target)):
        raise ArchiveError(f"refusing to replace {target}: it exists and is not an install this could replace",
                           hint="Nothing was changed. Move or remove it yourself if it is not needed.")
    made = [folder for folder in reversed(target.parents) if not folder.exists()]  # removed again on failure
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}."))
    root = staging.resolve()

    def place(name: str) -> Path:
        path = (staging / name).resolve()
        if not path.is_relative_to(root):
            raise ArchiveError(f"refusing to write '{name}' outside {target}")
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    try:
        yield place
        if os.path.lexists(target):
            shutil.rmtree(target)
        os.replace(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in reversed(made):
            try:
                folder.rmdir()  # only while empty: something else may have arrived meanwhile
            except OSError:
                break
        raise
