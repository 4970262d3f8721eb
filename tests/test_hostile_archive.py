"""Hostile archives: every class of unsafe or malformed `.agent` refused cleanly, nothing written.

Built by code (no binary blobs), reusing the builders of `tests/test_archive.py`. Each case goes
through `tests.hostile.refused` (a project error with the expected message, within a liveness
bound on time and memory); where a refusal could write files (verify, publish to the embedded
registry), the whole tmp folder is snapshotted and must be unchanged.
"""
from __future__ import annotations

import gzip
import io
import json
import tarfile
import zlib

import pytest

from agentpkg.client.package import verify_path
from agentpkg.manifests.errors import ArchiveError, IntegrityError, PayloadTooLarge
from agentpkg.manifests.package_io.archive import INDEX_FILE, Limits, build_index, parse_index, read_archive
from agentpkg.manifests.package_io.archive_stream import pack_files
from tests.factory import mlp_onnx, write_agent
from tests.hostile import assert_unchanged, refused, snapshot
from tests.test_archive import raw_tar, regular, with_index


def special(name: str, kind: bytes, linkname: str = "") -> tuple[tarfile.TarInfo, None]:
    info = tarfile.TarInfo(name)
    info.type, info.linkname = kind, linkname
    return info, None


def plain_tar(members: list[tuple[tarfile.TarInfo, bytes | None]]) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for info, data in members:
            tar.addfile(info, io.BytesIO(data) if data is not None else None)
    return buffer.getvalue()


def gz(data: bytes) -> bytes:
    return gzip.compress(data, mtime=0)


def good_files() -> dict[str, bytes]:
    return {"README.md": b"# hello\n", "agent.toml": b'name = "x"\n'}


def index_archive(index: bytes, files: dict[str, bytes] | None = None) -> bytes:
    files = good_files() if files is None else files
    return raw_tar([regular(INDEX_FILE, index)] + [regular(n, d) for n, d in files.items()])


# Paths -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, message", [
    ("../evil.md", r"member '\.\./evil\.md' escapes"),
    ("a/../../evil.md", r"member 'a/\.\./\.\./evil\.md' escapes"),
    ("./evil.md", r"escapes or is not a plain path"),
    ("a//evil.md", r"escapes or is not a plain path"),
    ("/etc/evil.md", r"member '/etc/evil\.md' has an absolute or non-POSIX path"),
    ("a\\..\\..\\evil.md", r"has an absolute or non-POSIX path"),
    ("C:evil.md", r"member 'C:evil\.md' has an absolute or non-POSIX path"),
    ("C:/evil.md", r"has an absolute or non-POSIX path"),
    ("README.md\n", r"'README\.md\\n' is not a valid member name"),
    ("\x1b[2Jx.md", r"'\\x1b\[2Jx\.md' is not a valid member name"),
    ("x\r.md", r"'x\\r\.md' is not a valid member name"),
    ("x\x7f.md", r"'x\\x7f\.md' is not a valid member name"),
    ("read me.md", r"'read me\.md' is not a valid member name"),
    ("rëadme.md", r"is not a valid member name"),
    ("x" * 300 + ".md", r"member name 'x{40}\.\.\. \(303 characters\)' is longer than 255 characters"),
    ("/".join(["d"] * 9) + ".md", r"is more than 8 folders deep"),
], ids=lambda v: ascii(v)[:30])
def test_unsafe_member_names_are_refused(name, message):
    error = refused(lambda: read_archive(with_index({}, regular(name, b"x"))), ArchiveError, message)
    assert "\n" not in error.message and "\x1b" not in error.message  # the name is shown escaped


# Kinds of member ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("member, message", [
    (special("README.md", tarfile.SYMTYPE, "/etc/passwd"), r"'README\.md' is a symbolic link \(to '/etc/passwd'\)"),
    (special("README.md", tarfile.LNKTYPE, "../../x"), r"'README\.md' is a hard link \(to '\.\./\.\./x'\)"),
    (special("dev.md", tarfile.CHRTYPE), r"'dev\.md' is not a regular file"),
    (special("disk.md", tarfile.BLKTYPE), r"'disk\.md' is not a regular file"),
    (special("pipe.md", tarfile.FIFOTYPE), r"'pipe\.md' is not a regular file"),
    (special("folder", tarfile.DIRTYPE), r"'folder' is not a regular file"),
    (special("cont.md", tarfile.CONTTYPE), r"'cont\.md' is not a regular file"),
], ids=["symlink", "hardlink", "chardev", "blockdev", "fifo", "directory", "contiguous"])
def test_non_regular_members_are_refused(member, message):
    refused(lambda: read_archive(with_index({}, member)), ArchiveError, message)


@pytest.mark.parametrize("name, message", [
    ("model.pkl", r"'model\.pkl' is a pickle-based"), ("policy.pt", r"pickle-based"), ("ppo.zip", r"pickle-based"),
    ("weights.npy", r"pickle-based"), ("hook.py", r"'hook\.py' is code"), ("lib.so", r"is code"),
    ("run.sh", r"is code"), ("data.exe", r"is code"), ("notes.docx", r"'notes\.docx' is not an allowed file kind"),
])
def test_pickles_code_and_unknown_kinds_are_refused(name, message):
    refused(lambda: read_archive(with_index({name: b"\x80\x04K\x00."})), ArchiveError, message)


def test_duplicate_members_are_refused():
    refused(lambda: read_archive(with_index({"README.md": b"a"}, regular("README.md", b"b"))), ArchiveError,
            r"'README\.md' appears twice")


# Sizes ----------------------------------------------------------------------------------------------------

def test_gzip_bomb_stops_at_the_unpacked_limit():
    bomb = gzip.compress(b"\0" * (64 * 1024 * 1024), compresslevel=9)  # ~64 KB that inflate to 64 MiB
    refused(lambda: read_archive(bomb, Limits(max_total_bytes=1024 * 1024)), PayloadTooLarge,
            r"unpacked size over the limit of 1048576 bytes", megabytes=16)


def test_oversize_member_and_too_many_members_are_refused():
    refused(lambda: read_archive(pack_files({"README.md": b"x" * 5000}), Limits(max_member_bytes=4096)),
            PayloadTooLarge, r"member 'README\.md' is 5000 bytes, over the per-file limit of 4096")
    many = {f"f{i}.md": b"" for i in range(20)}
    refused(lambda: read_archive(pack_files(many), Limits(max_members=10)), ArchiveError, r"more than 10 members")


def test_member_declaring_more_than_the_tar_holds_is_refused():
    data = bytearray(plain_tar([regular(INDEX_FILE, build_index({"README.md": b"x" * 600})),
                                regular("README.md", b"x" * 600)]))
    refused(lambda: read_archive(gz(bytes(data[:2048]))), ArchiveError, r"not a readable agent archive|truncated")


# Digests and the index --------------------------------------------------------------------------------------

def test_unindexed_missing_and_tampered_members_are_refused():
    refused(lambda: read_archive(with_index({"README.md": b"a"}, regular("notes.md", b"b"))), IntegrityError,
            r"'notes\.md' is in the archive but not in its index")
    refused(lambda: read_archive(index_archive(build_index({"README.md": b"a", "gone.md": b"b"}), {"README.md": b"a"})),
            IntegrityError, r"'gone\.md' is in the index but missing from the archive")
    refused(lambda: read_archive(index_archive(build_index({"README.md": b"original"}), {"README.md": b"tampered"})),
            IntegrityError, r"'README\.md': sha256 [0-9a-f]{12}\.\.\. does not match the index")


def _index(**changes) -> bytes:
    index = json.loads(build_index(good_files()))
    index.update(changes)
    return json.dumps(index).encode()


@pytest.mark.parametrize("index, message", [
    (_index(format=2), r"unknown archive format 2 \(this agentpkg reads format 1\)"),
    (_index(format="1"), r"unknown archive format 1 "),
    (_index(format=True), r"unknown archive format True"),
    (_index(format=1.0), r"unknown archive format 1\.0"),
    (_index(extra=1), r"agentpkg-index\.json is malformed: it holds extra, files, format"),
    (json.dumps({"format": 1}).encode(), r"malformed: it holds format, not exactly format and files"),
    (b"[1, 2]", r"malformed: it holds list"),
    (_index(files={"README.md": 1}), r"malformed: files is not a list"),
    (_index(files=[{"path": "README.md", "size": 1}]), r"files\[0\] is not \{path, size, sha256"),
    (_index(files=[{"path": "README.md", "size": -1, "sha256": "0" * 64}]), r"files\[0\] is not"),
    (_index(files=[{"path": "README.md", "size": 1, "sha256": "Z" * 64}]), r"files\[0\] is not"),
    (_index(files=[{"path": "../x.md", "size": 1, "sha256": "0" * 64}]), r"member '\.\./x\.md' escapes"),
    (_index(files=[{"path": "README.md", "size": 1, "sha256": "0" * 64}] * 2), r"lists 'README\.md' twice"),
    (b'{"format": 1, "files": ' + b"[" * 5000 + b"]" * 5000 + b"}", r"archive index nests more than 32 deep"),
    (b'{"format": 1, "files": [], "x": NaN}', r"NaN is not a finite number"),
    (b'{"format": 1, "files": [], "x": -Infinity}', r"-Infinity is not a finite number"),
    (b'{"format": 1e400, "files": []}', r"format: inf is not a finite number"),
    (b'{"format": 1' + b"0" * 5000 + b', "files": []}', r"archive index is not valid JSON"),
    (b'{"format": 1, "files": []' + b" " * (1024 * 1024) + b"}", r"archive index is over the size limit"),
    (b'{"format": 1, "files": ["\xff"]}', r"archive index is not UTF-8 text"),
    (b'{"format": 1, "files": [}', r"archive index is not valid JSON"),
], ids=lambda v: ascii(v)[:24])
def test_malformed_indexes_are_refused(index, message):
    refused(lambda: read_archive(index_archive(index)), ArchiveError, message)
    refused(lambda: parse_index(index), ArchiveError, message)


# Framing: bytes after the end -----------------------------------------------------------------------------------

def test_bytes_after_the_gzip_stream_are_refused():
    data = pack_files(good_files())
    refused(lambda: read_archive(data + b"PK\x03\x04 evil"), ArchiveError,
            r"9 bytes follow the end of the gzip stream; refused")
    refused(lambda: read_archive(data + gz(b"second stream")), ArchiveError, r"follow the end of the gzip stream")


def test_bytes_after_the_tar_end_are_refused():
    tar = plain_tar([regular(INDEX_FILE, build_index(good_files()))] + [regular(n, d) for n, d in good_files().items()])
    refused(lambda: read_archive(gz(tar + b"hidden payload")), ArchiveError,
            r"bytes follow the tar end-of-archive marker")
    hidden = plain_tar([regular("evil.md", b"unchecked")])
    refused(lambda: read_archive(gz(tar + hidden)), ArchiveError, r"bytes follow the tar end-of-archive marker")
    padded = gz(tar + b"\0" * 4096)  # more zero padding is still nothing
    assert sorted(read_archive(padded).files) == ["README.md", "agent.toml"]


def test_garbage_where_a_header_should_be_is_refused():
    tar = bytearray(plain_tar([regular(INDEX_FILE, build_index(good_files()))] +
                              [regular(n, d) for n, d in good_files().items()]))
    end = tar.rfind(b"# hello\n") + 512  # the block after the last member's data
    tar[end:end + 512] = b"\x01" * 512
    refused(lambda: read_archive(gz(bytes(tar))), ArchiveError, r"bytes follow the tar end-of-archive marker \(or "
                                                                r"an unreadable header\)")


@pytest.mark.parametrize("data, message", [
    (b"", r"not a readable agent archive"),
    (b"not gzip at all", r"not a readable agent archive"),
    (gz(b""), r"not a readable agent archive"),
    (gz(b"\0" * 10240), r"not a readable agent archive|no agentpkg-index\.json"),
    (gz(b"plain text, not a tar" * 100), r"not a readable agent archive"),
    (zlib.compress(b"raw zlib"), r"not a readable agent archive"),
], ids=["empty", "not-gzip", "empty-gzip", "zero-tar", "text-tar", "zlib"])
def test_bytes_that_are_not_an_archive_are_refused(data, message):
    refused(lambda: read_archive(data), ArchiveError, message)


# Through the client and the embedded registry: nothing is written ---------------------------------------------

def _hostile_archives() -> dict[str, bytes]:
    files = {"agent.toml": b"name = 'x'\n", "policy.onnx": mlp_onnx(5, 2)}
    return {
        "traversal": with_index(files, regular("../../outside.md", b"escaped")),
        "symlink": with_index(files, special("README.md", tarfile.SYMTYPE, "/etc/passwd")),
        "trailing": pack_files(files) + b"tail",
        "tampered": index_archive(build_index({**files, "README.md": b"a"}), {**files, "README.md": b"b"}),
    }


@pytest.mark.parametrize("kind", ["traversal", "symlink", "trailing", "tampered"])
def test_verify_of_a_hostile_archive_file_writes_nothing(tmp_path, kind):
    path = tmp_path / f"{kind}.agent"
    path.write_bytes(_hostile_archives()[kind])
    before = snapshot(tmp_path)
    refused(lambda: verify_path(path), ArchiveError if kind != "tampered" else IntegrityError)
    assert_unchanged(before, tmp_path)
    assert not (tmp_path.parent / "outside.md").exists()


def test_publishing_hostile_archives_changes_nothing_in_the_registry(registry_env, tmp_path):
    registry = registry_env.open()
    write_agent(tmp_path / "unused")  # make sure the tmp tree has content to compare
    before = snapshot(tmp_path)
    for kind, data in _hostile_archives().items():
        refused(lambda: registry.publish(data), ArchiveError if kind != "tampered" else IntegrityError)
    registry.close()
    assert_unchanged(before, tmp_path, ignore=lambda p: p.endswith(("-wal", "-shm", "-journal")))
