"""Package kinds (`manifests.kinds`): every manifest has one, `agent` when it says none; an unknown
kind is refused naming the kinds there are; the registry of kinds is open (a new kind is a
`register_kind` call) and refuses a second, different kind of one name."""
from __future__ import annotations

import pytest
import tomli_w

from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.kinds import DEFAULT_KIND, KINDS, PackageKind, get_kind, register_kind, unregister_kind
from agentpkg.manifests.manifest import AgentManifest, parse_manifest
from tests.factory import manifest_dict
from tests.hostile import refused


def test_a_manifest_without_kind_is_an_agent_and_every_writer_writes_it():
    manifest = parse_manifest(tomli_w.dumps(manifest_dict()))
    assert manifest.kind == DEFAULT_KIND == "agent"
    assert manifest.to_toml().startswith('kind = "agent"\nname = "reach_test"\n')
    assert parse_manifest(manifest.to_toml()) == manifest


def test_an_unknown_kind_is_refused_with_a_suggestion_and_the_kinds_there_are():
    refused(lambda: parse_manifest(tomli_w.dumps(manifest_dict(kind="agnet"))), ManifestError,
            r"kind: 'agnet' is not a package kind agentpkg knows \(did you mean 'agent'\?\); known kinds: agent, stack")
    refused(lambda: parse_manifest(tomli_w.dumps(manifest_dict(kind="x" * 10_000))), ManifestError,
            r"kind: 'x{40}\.\.\. \(10000 characters\)' is not a package kind agentpkg knows; known kinds: agent, stack")
    refused(lambda: parse_manifest(tomli_w.dumps(manifest_dict(kind=["agent"]))), ManifestError,
            r"kind: Input should be a valid string")
    refused(lambda: get_kind("stak", "stack.toml: kind"), ManifestError,
            r"stack.toml: kind: 'stak' is not a package kind agentpkg knows \(did you mean 'stack'\?\); "
            r"known kinds: agent, stack")


@pytest.fixture
def plugin_kind():
    kind = register_kind(PackageKind("dataset", "recorded episodes", "dataset.toml", runs_policy=False))
    yield kind
    unregister_kind("dataset")


def test_a_registered_kind_is_known_and_an_agent_manifest_cannot_claim_another_kinds_file(plugin_kind):
    assert get_kind("dataset") is plugin_kind and list(KINDS) == ["agent", "stack", "dataset"]
    refused(lambda: parse_manifest(tomli_w.dumps(manifest_dict(kind="stack"))), ManifestError,
            r"kind: a stack package's manifest is composite.toml, not agent.toml")
    register_kind(PackageKind("dataset", "recorded episodes", "dataset.toml", runs_policy=False))  # the same again
    with pytest.raises(ValueError, match="package kind 'dataset' is registered already"):
        register_kind(PackageKind("dataset", "other", "dataset.toml", runs_policy=False))
    with pytest.raises(ValueError, match="is not lowercase letters, digits and _"):
        register_kind(PackageKind("Not A Kind", "", "x.toml", runs_policy=False))


def test_the_default_kind_cannot_be_unregistered():
    unregister_kind(DEFAULT_KIND)
    assert AgentManifest.model_validate(manifest_dict()).kind == "agent"
