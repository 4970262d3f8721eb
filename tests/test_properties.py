"""Property-based tests: no input makes the archive reader, the manifest parser or requirement
parsing raise anything but the project's own errors (`AgentpkgError` subclasses).

Hypothesis draws random bytes, mutations of a valid archive, random tar members, TOML-ish text,
random dicts shaped like manifests, and arbitrary requirement text. Example counts are set so the
whole file stays well under a minute on a shared 2-core machine; `deadline=None` because timing
on such a machine is noise, not a property.
"""
from __future__ import annotations

import copy
import io
import tarfile

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agentpkg.manifests.base import validate_or_raise
from agentpkg.manifests.errors import AgentpkgError
from agentpkg.manifests.manifest import AgentManifest, parse_manifest
from agentpkg.manifests.package_io.archive import INDEX_FILE, Limits, build_index, read_archive
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.manifests.semver import Requirement, parse_version
from agentpkg.manifests.stack import StackFile
from agentpkg.manifests.toml_safe import load_json, load_toml
from tests.factory import manifest_dict

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SMALL = Limits(max_archive_bytes=256 * 1024, max_member_bytes=64 * 1024, max_total_bytes=256 * 1024, max_members=32)
VALID = pack_files({"README.md": b"# hello\n", "agent.toml": tomli_w.dumps(manifest_dict()).encode()})


def only_project_errors(call) -> None:
    """Runs `call`; returning normally or raising an AgentpkgError are both fine, nothing else is."""
    try:
        call()
    except AgentpkgError as error:
        assert str(error)  # a message to show


# The archive reader ------------------------------------------------------------------------------------

@SETTINGS
@given(st.binary(max_size=4096))
def test_random_bytes_never_crash_the_archive_reader(data):
    only_project_errors(lambda: read_archive(data, SMALL))


@st.composite
def mutated_archives(draw) -> bytes:
    data = bytearray(VALID)
    for _ in range(draw(st.integers(1, 8))):
        kind = draw(st.sampled_from(["flip", "cut", "insert", "append"]))
        position = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == "flip" and data:
            data[position] ^= draw(st.integers(1, 255))
        elif kind == "cut":
            del data[position:position + draw(st.integers(1, 64))]
        elif kind == "insert":
            data[position:position] = draw(st.binary(min_size=1, max_size=32))
        else:
            data += draw(st.binary(min_size=1, max_size=64))
    return bytes(data)


@SETTINGS
@given(mutated_archives())
def test_mutated_archives_never_crash_the_archive_reader(data):
    only_project_errors(lambda: read_archive(data, SMALL))


@st.composite
def mutated_tars(draw) -> bytes:
    """A valid uncompressed tar with bytes changed (headers included), then gzipped."""
    import gzip
    raw = bytearray(gzip.decompress(VALID))
    for _ in range(draw(st.integers(1, 6))):
        position = draw(st.integers(0, len(raw) - 1))
        raw[position] = draw(st.integers(0, 255))
    return gzip.compress(bytes(raw), mtime=0)


@SETTINGS
@given(mutated_tars())
def test_mutated_tar_headers_never_crash_the_archive_reader(data):
    only_project_errors(lambda: read_archive(data, SMALL))


NAMES = st.one_of(
    st.sampled_from(["README.md", "agent.toml", INDEX_FILE, "../x.md", "/abs.md", "a/b.md", "a\\b.md", "x.py",
                     "m.pkl", "C:x.md", "./x.md", "a//b.md", "dir"]),
    st.text(min_size=0, max_size=120),
)
KINDS = st.sampled_from([tarfile.REGTYPE, tarfile.AREGTYPE, tarfile.SYMTYPE, tarfile.LNKTYPE, tarfile.DIRTYPE,
                         tarfile.CHRTYPE, tarfile.FIFOTYPE, tarfile.CONTTYPE, b"Z"])


@st.composite
def random_tars(draw) -> bytes:
    files: dict[str, bytes] = {}
    members = []
    for _ in range(draw(st.integers(0, 6))):
        name, data = draw(NAMES), draw(st.binary(max_size=256))
        info = tarfile.TarInfo(name)
        info.type = draw(KINDS)
        info.linkname = draw(st.sampled_from(["", "/etc/passwd", "../x", "README.md"]))
        info.size = len(data)
        info.mode = draw(st.sampled_from([0o644, 0o4755, 0o777]))
        members.append((info, data))
        files[name] = data
    if draw(st.booleans()):
        index = build_index({n: d for n, d in files.items() if draw(st.booleans())}) if files else build_index({})
        info = tarfile.TarInfo(INDEX_FILE)
        info.size = len(index)
        members.insert(draw(st.integers(0, len(members))), (info, index))
    buffer = io.BytesIO()
    fmt = draw(st.sampled_from([tarfile.PAX_FORMAT, tarfile.GNU_FORMAT]))
    try:
        with tarfile.open(fileobj=buffer, mode="w:gz", format=fmt) as tar:
            for info, data in members:
                tar.addfile(info, io.BytesIO(data) if info.isreg() else None)
    except (ValueError, UnicodeError, tarfile.TarError):
        return VALID  # names tarfile itself cannot write
    return buffer.getvalue()


@SETTINGS
@given(random_tars())
def test_random_tar_members_never_crash_the_archive_reader(data):
    only_project_errors(lambda: read_archive(data, SMALL))


# TOML, JSON and the manifest parser -----------------------------------------------------------------------

TOML_PIECES = st.sampled_from([
    "[", "]", "{", "}", "[[", "]]", "=", ".", ",", '"', "'", '"""', "'''", "#", "\n", " ", "\\", "nan", "inf",
    "-inf", "1e400", "9" * 30, "0x7f", "1979-05-27T07:32:00Z", "true", "name", "ports", "range", "a.b.c",
    'name = "low_reach"', "version = ", "[rate]\nhz = ", "[[ports]]\n", "\x00", "\x1b", "é", "\ud800"[:0],
])


@SETTINGS
@given(st.lists(st.one_of(TOML_PIECES, st.text(max_size=8)), max_size=60).map("".join))
def test_toml_ish_text_never_crashes_the_manifest_parser(text):
    only_project_errors(lambda: parse_manifest(text, "fuzz/agent.toml"))
    only_project_errors(lambda: load_toml(text, "fuzz.toml"))


@SETTINGS
@given(st.binary(max_size=512))
def test_random_bytes_never_crash_the_toml_and_json_loaders(data):
    only_project_errors(lambda: load_toml(data, "fuzz.toml"))
    only_project_errors(lambda: load_json(data, "fuzz.json"))


SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(allow_nan=True),
                    st.text(max_size=20), st.binary(max_size=8))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                         st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                      max_leaves=20)


@st.composite
def manifest_like(draw) -> dict:
    """The factory's valid manifest with a few fields replaced, removed or added at random."""
    data = copy.deepcopy(manifest_dict())
    for _ in range(draw(st.integers(1, 5))):
        node = data
        # walk down a random path of existing keys / indices, then change what is there
        for _ in range(draw(st.integers(0, 3))):
            if isinstance(node, dict) and node:
                child = node[draw(st.sampled_from(sorted(node)))]
            elif isinstance(node, list) and node:
                child = node[draw(st.integers(0, len(node) - 1))]
            else:
                break
            if not isinstance(child, (dict, list)):
                break
            node = child
        action = draw(st.sampled_from(["set", "delete", "add"]))
        if isinstance(node, dict) and node:
            key = draw(st.sampled_from(sorted(node)))
            if action == "delete":
                del node[key]
            else:
                node[key if action == "set" else draw(st.text(max_size=10))] = draw(VALUES)
        elif isinstance(node, list) and node:
            node[draw(st.integers(0, len(node) - 1))] = draw(VALUES)
    return data


@SETTINGS
@given(manifest_like())
def test_manifest_shaped_dicts_never_crash_the_model(data):
    only_project_errors(lambda: validate_or_raise(AgentManifest, data, "fuzz", "agent manifest"))
    try:
        text = tomli_w.dumps(data)
    except (TypeError, ValueError):
        return  # not representable as TOML (None, bytes...): the dict path above covered it
    only_project_errors(lambda: parse_manifest(text, "fuzz/agent.toml"))


@SETTINGS
@given(st.dictionaries(st.sampled_from(["name", "world", "nodes", "wires", "workspace", "episode", "x"]), VALUES,
                       max_size=6))
def test_stack_shaped_dicts_never_crash_the_model(data):
    only_project_errors(lambda: validate_or_raise(StackFile, data, "fuzz", "stack file"))


# Requirements and versions --------------------------------------------------------------------------------

REQUIREMENT_PIECES = st.sampled_from(["@", "^", "~", ">=", "<", "==", "!=", ",", "*", ".", "-", "+", " ", "1",
                                      "0", "99999999999", "rc", "x", "low_reach", "\n", "||", "=", "~=", "a.b"])


@SETTINGS
@given(st.one_of(st.text(max_size=60), st.lists(REQUIREMENT_PIECES, max_size=20).map("".join)))
def test_requirement_and_version_parsing_only_raise_project_errors(text):
    only_project_errors(lambda: Requirement.parse(text))
    only_project_errors(lambda: Requirement.parse("low_reach@" + text))
    only_project_errors(lambda: parse_version(text))


@SETTINGS
@given(st.lists(REQUIREMENT_PIECES, max_size=12).map("".join),
       st.lists(st.from_regex(r"(0|[1-9][0-9]{0,3})\.(0|[1-9][0-9]?)\.(0|[1-9])(-rc\.[1-9])?", fullmatch=True),
                max_size=5))
def test_a_parsed_requirement_matches_any_valid_version_without_crashing(spec, versions):
    try:
        requirement = Requirement.parse("x@" + spec)
    except AgentpkgError:
        return
    best = requirement.best(versions)
    assert best is None or requirement.matches(best)


# every pre-release shape semver allows: numbers, words with digits and hyphens, several identifiers
VERSIONS = st.from_regex(r"(0|[1-9][0-9]{0,2})\.(0|[1-9][0-9]?)\.(0|[1-9])(-(0|[1-9][0-9]?|[0-9]*[a-zA-Z-][0-9a-zA-Z-]{0,3})"
                         r"(\.(0|[1-9][0-9]?|[0-9]*[a-zA-Z-][0-9a-zA-Z-]{0,3})){0,3})?", fullmatch=True)


@SETTINGS
@given(st.lists(VERSIONS, min_size=1, max_size=12))
def test_version_key_orders_versions_as_semantic_version_does(versions):
    """`version_key` (an installed agent's start-up, without semantic_version) is semantic_version's order."""
    import semantic_version

    from agentpkg.manifests.semver import version_key

    assert sorted(versions, key=version_key) == sorted(versions, key=semantic_version.Version)
    releases = [v for v in versions if "-" not in v]
    expected = str(max(semantic_version.Version(v) for v in releases)) if releases else None
    assert Requirement.parse("x").best(versions) == expected  # "*": the highest release
