"""Archives: reproducible bytes, and every unsafe or tampered archive refused with a clear message."""
from __future__ import annotations

import gzip
import io
import tarfile

import pytest

from agentpkg.client.package import extract_files, pack_folder, read_archive_file
from agentpkg.manifests.errors import ArchiveError, IntegrityError, PayloadTooLarge
from agentpkg.manifests.package_io.archive import INDEX_FILE, Limits, build_index, read_archive
from agentpkg.manifests.package_io.archive_stream import pack_files


def raw_tar(members: list[tuple[tarfile.TarInfo, bytes | None]]) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        for info, data in members:
            tar.addfile(info, io.BytesIO(data) if data is not None else None)
    return buffer.getvalue()


def regular(name: str, data: bytes) -> tuple[tarfile.TarInfo, bytes]:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    return info, data


def with_index(files: dict[str, bytes], *extra) -> bytes:
    return raw_tar([regular(INDEX_FILE, build_index(files))] + [regular(n, d) for n, d in files.items()] + list(extra))


def test_packing_the_same_folder_twice_gives_identical_bytes(agent_dir, tmp_path):
    first = pack_folder(agent_dir, tmp_path / "a.agent")
    (agent_dir / "agent.toml").touch()  # a new mtime must not change the archive
    second = pack_folder(agent_dir, tmp_path / "b.agent")
    assert first.path.read_bytes() == second.path.read_bytes()
    assert first.sha256 == second.sha256


def test_pack_only_includes_declared_files(agent_dir, tmp_path):
    (agent_dir / "train.py").write_text("print('not packed')")
    result = pack_folder(agent_dir, tmp_path)
    assert sorted(read_archive_file(result.path).files) == ["README.md", "agent.toml", "policy.onnx"]


def test_round_trip_extracts_the_same_files(agent_dir, tmp_path):
    result = pack_folder(agent_dir, tmp_path)
    contents = read_archive_file(result.path)
    target = extract_files(contents.files, tmp_path / "installed")
    assert (target / "policy.onnx").read_bytes() == (agent_dir / "policy.onnx").read_bytes()


def test_path_traversal_is_refused():
    data = with_index({}, regular("../evil.md", b"x"))
    with pytest.raises(ArchiveError) as caught:
        read_archive(data)
    assert "member '../evil.md' escapes" in str(caught.value) and "path traversal" in str(caught.value)


def test_absolute_path_is_refused():
    data = with_index({}, regular("/etc/evil.md", b"x"))
    with pytest.raises(ArchiveError, match=r"member '/etc/evil.md' has an absolute"):
        read_archive(data)


def test_symlink_is_refused():
    info = tarfile.TarInfo("README.md")
    info.type, info.linkname = tarfile.SYMTYPE, "/etc/passwd"
    with pytest.raises(ArchiveError, match=r"'README.md' is a symbolic link \(to '/etc/passwd'\); links are refused"):
        read_archive(with_index({}, (info, None)))


def test_hardlink_is_refused():
    info = tarfile.TarInfo("README.md")
    info.type, info.linkname = tarfile.LNKTYPE, "agent.toml"
    with pytest.raises(ArchiveError, match=r"is a hard link"):
        read_archive(with_index({}, (info, None)))


def test_device_is_refused():
    info = tarfile.TarInfo("dev.md")
    info.type = tarfile.CHRTYPE
    with pytest.raises(ArchiveError, match=r"'dev.md' is not a regular file"):
        read_archive(with_index({}, (info, None)))


def test_duplicate_member_is_refused():
    files = {"README.md": b"a"}
    data = with_index(files, regular("README.md", b"b"))
    with pytest.raises(ArchiveError, match=r"'README.md' appears twice"):
        read_archive(data)


def test_member_missing_from_index_is_refused():
    data = with_index({"README.md": b"a"}, regular("notes.md", b"b"))
    with pytest.raises(IntegrityError, match=r"'notes.md' is in the archive but not in its index"):
        read_archive(data)


def test_tampered_file_is_detected_by_digest():
    index = build_index({"README.md": b"original"})
    data = raw_tar([regular(INDEX_FILE, index), regular("README.md", b"tampered")])
    with pytest.raises(IntegrityError) as caught:
        read_archive(data)
    assert "'README.md': sha256" in str(caught.value) and "changed after packing" in str(caught.value)


def test_pickle_file_is_refused_with_a_pointer_to_onnx():
    with pytest.raises(ArchiveError) as caught:
        read_archive(with_index({"model.pkl": b"\x80\x04"}))
    assert "pickle-based" in str(caught.value) and "Export the policy to ONNX" in str(caught.value)


def test_sb3_zip_is_refused_at_pack_time():
    with pytest.raises(ArchiveError, match=r"'ppo.zip' is a pickle-based"):
        pack_files({"ppo.zip": b"PK"})


def test_code_file_is_refused():
    with pytest.raises(ArchiveError, match=r"'hook.py' is code"):
        read_archive(with_index({"hook.py": b"import os"}))


def test_oversize_member_is_refused():
    data = pack_files({"README.md": b"x" * 2000})
    with pytest.raises(PayloadTooLarge, match=r"member 'README.md' is 2000 bytes, over the per-file limit of 1000"):
        read_archive(data, Limits(max_member_bytes=1000))


def test_oversize_archive_is_refused():
    data = pack_files({"README.md": b"x" * 2000})
    with pytest.raises(PayloadTooLarge, match=r"over the limit of 10"):
        read_archive(data, Limits(max_archive_bytes=10))


def test_truncated_archive_is_refused():
    data = pack_files({"README.md": b"hello" * 1000})
    with pytest.raises(ArchiveError, match=r"not a readable agent archive"):
        read_archive(data[: len(data) // 2])


def test_gzip_header_has_no_timestamp():
    data = pack_files({"README.md": b"x"})
    assert data[4:8] == b"\x00\x00\x00\x00"
    assert gzip.decompress(data)  # still a valid gzip stream


def test_packed_archive_is_readable_by_others_like_any_file(agent_dir, tmp_path):
    result = pack_folder(agent_dir, tmp_path)
    assert result.path.stat().st_mode & 0o044 == 0o044  # mkstemp's 0600 must not leak into outputs


def test_secrets_are_written_owner_only(tmp_path):
    from agentpkg.manifests.package_io.files import write_atomic

    write_atomic(tmp_path / "token", b"secret", mode=0o600)
    assert (tmp_path / "token").stat().st_mode & 0o777 == 0o600
