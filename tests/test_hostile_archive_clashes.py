"""Names that are one file on some file systems: refused at pack, verify, publish and install.

`README.md` and `readme.md` are two files on Linux and one on macOS or Windows (case-insensitive),
as are the NFC and NFD forms of `café.md` (macOS normalises); a file that is also another's folder
(`a.md` and `A.md/b.md`) cannot be laid out at all. Installed there, one would silently replace
the other, so every path that lets a package through refuses them and names both files.
"""
from __future__ import annotations

import io

import pytest

from agentpkg.client.package import pack_folder, verify_path
from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import ArchiveError, VerificationError
from agentpkg.manifests.package_io.archive import (
    DEFAULT_LIMITS,
    NameSpace,
    build_index,
    parse_index,
    read_archive,
    sha256_hex,
)
from agentpkg.manifests.package_io.archive_stream import pack_files, read_stream
from tests.factory import manifest_dict, write_agent
from tests.hostile import assert_unchanged, refused, snapshot
from tests.test_archive import with_index
from tests.test_malicious_registry import LyingRegistry, send_bytes

CLASH = r"'README\.md' and 'readme\.md' are one file on a case-insensitive or Unicode-normalising file system"


def _in_order(folder) -> dict[str, bytes]:
    """The folder's files, README.md before readme.md (the archive's member order)."""
    return {name: (folder / name).read_bytes() for name in ("agent.toml", "policy.onnx", "README.md", "readme.md")}


@pytest.mark.parametrize("names, message", [
    (["README.md", "readme.md"], CLASH),
    (["docs/Notes.md", "DOCS/notes.MD"], r"'docs/Notes\.md' and 'DOCS/notes\.MD' are one file"),
    (["caf\u00e9.md", "cafe\u0301.md"], r"'caf\\xe9\.md' and 'cafe\\u0301\.md' are one file"),
    (["\u212bngstr\u00f6m.md", "\u00c5ngstr\u00f6m.md"],  # the Angstrom sign, and A with a ring: one NFD form
     r"'\\u212bngstr\\xf6m\.md' and '\\xc5ngstr\\xf6m\.md' are one file"),
    (["a.md", "A.md/b.md"], r"'a\.md' is a file, and a folder of 'A\.md/b\.md'"),
    (["A.md/b.md", "a.md"], r"'a\.md' is a file, and a folder of 'A\.md/b\.md'"),
])
def test_pack_refuses_names_one_file_system_would_merge_naming_both(names, message):
    files = {name: b"x" for name in names}
    refused(lambda: pack_files(files), ArchiveError, r"^pack: " + message)
    space = NameSpace("here")
    space.add(names[0])
    refused(lambda: space.add(names[1]), ArchiveError, message)


def test_names_that_differ_on_every_file_system_pass():
    pack_files({"README.md": b"a", "README.txt": b"b", "docs/a.md": b"c", "docs2/a.md": b"d", "readme2.md": b"e"})


def test_reading_an_archive_with_both_names_is_refused_in_memory_and_streamed():
    files = {"README.md": b"a", "readme.md": b"b"}
    data = with_index(files)
    refused(lambda: read_archive(data, source="x.agent"), ArchiveError, r"^x\.agent: " + CLASH)
    refused(lambda: read_stream(io.BytesIO(data), DEFAULT_LIMITS, "x.agent"), ArchiveError, r"^x\.agent: " + CLASH)
    refused(lambda: parse_index(build_index(files), "x.agent"), ArchiveError,
            r"^x\.agent: agentpkg-index\.json: " + CLASH)


def test_verify_and_pack_of_a_folder_declaring_both_names_are_refused(tmp_path):
    manifest = manifest_dict()
    manifest["files"] = ["README.md", "readme.md"]
    folder = write_agent(tmp_path / "agent", manifest, extra_files={"readme.md": b"# other\n"})
    before = snapshot(tmp_path)
    error = refused(lambda: verify_path(folder), VerificationError, CLASH)
    assert "failed verification" in error.message
    refused(lambda: pack_folder(folder, tmp_path / "out.agent"), VerificationError, CLASH)
    assert_unchanged(before, tmp_path)


def test_publish_refuses_an_archive_with_both_names(registry_env, tmp_path):
    manifest = manifest_dict()
    manifest["files"] = ["README.md", "readme.md"]
    folder = write_agent(tmp_path / "agent", manifest, extra_files={"readme.md": b"# other\n"})
    data = with_index(_in_order(folder))
    registry = registry_env.open()
    before = snapshot(tmp_path)
    refused(lambda: registry.publish(data), ArchiveError, CLASH)
    registry.close()
    assert_unchanged(before, tmp_path, ignore=lambda p: p.endswith(("-wal", "-shm", "-journal")))


def test_install_refuses_an_archive_with_both_names_and_writes_nothing(tmp_path, monkeypatch, isolated_home):
    manifest = manifest_dict(name="reach_test", version="1.0.0")
    manifest["files"] = ["README.md", "readme.md"]
    folder = write_agent(tmp_path / "src", manifest, extra_files={"readme.md": b"# other\n"})
    data = with_index(_in_order(folder))
    with LyingRegistry() as server:
        monkeypatch.setenv("AGENTPKG_REGISTRY", server.url)
        server.answer(name="reach_test", version="1.0.0", sha256=sha256_hex(data), size=len(data), yanked=False)
        server.archive = send_bytes(data)
        (isolated_home / "cache").mkdir(parents=True)  # made by any install: not what is checked here
        before = snapshot(tmp_path)
        with open_registry() as registry:
            refused(lambda: registry.install("reach_test@1.0.0"), ArchiveError, CLASH)
        assert_unchanged(before, tmp_path)
