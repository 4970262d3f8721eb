"""Both ways to a registry are one interface (`client.backend.RegistryBackend`) with the same typed answers.

The embedded backend (the service on a folder, in-process) and the HTTP backend (the same folder
behind a real uvicorn server) are asked the same questions about the same registry content and
must give equal models of the wire (`manifests.api_schema`), equal archive bytes, and the same
errors. The package kind (`manifests.kinds`) is checked through both: search filters by it, a name
keeps its kind, and resolution asked for a kind finds only that kind (install takes agents).
"""
from __future__ import annotations

import inspect
import io
import json

import pytest

from agentpkg.client.backend import RegistryBackend, Served
from agentpkg.client.embedded import EmbeddedBackend
from agentpkg.client.keys import sign_package
from agentpkg.client.package import load_package
from agentpkg.client.registry import Registry
from agentpkg.client.remote import RemoteBackend
from agentpkg.client.settings import Settings
from agentpkg.manifests import api_schema as api
from agentpkg.manifests import signatures as sig
from agentpkg.manifests.errors import AgentpkgError, Conflict, NotFound
from agentpkg.manifests.kinds import PackageKind, register_kind, unregister_kind
from agentpkg.manifests.package_io.archive import sha256_hex
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.serve import ThreadedServer
from agentpkg.registry_server.service import RegistryService
from tests.factory import manifest_dict, write_agent
from tests.hostile import refused

CALLS = [name for name, value in vars(RegistryBackend).items() if callable(value) and not name.startswith("_")]


@pytest.mark.parametrize("backend", [EmbeddedBackend, RemoteBackend], ids=["embedded", "http"])
def test_each_backend_makes_every_call_of_the_protocol_with_its_parameters(backend):
    assert {"search", "resolve", "resolve_archive", "download", "publish", "yank", "create_token", "register_key",
            "add_signature", "certify", "certificate"} <= set(CALLS)
    for name in CALLS:
        wanted = inspect.signature(getattr(RegistryBackend, name)).parameters
        given = inspect.signature(getattr(backend, name)).parameters
        assert [(p.name, p.kind, p.default) for p in given.values()] == \
            [(p.name, p.kind, p.default) for p in wanted.values()], name


def _archive(tmp_path, name: str = "reach_test", version: str = "1.0.0", **fields) -> bytes:
    folder = write_agent(tmp_path / "src" / f"{name}-{version}", manifest_dict(name=name, version=version, **fields))
    return pack_files(load_package(folder).files)


@pytest.fixture
def both(tmp_path):
    """(embedded, http) backends on one registry folder: two published versions (one signed), a key, a token."""
    folder = tmp_path / "registry"
    service = RegistryService(RegistryConfig.for_folder(folder))
    first, second = _archive(tmp_path), _archive(tmp_path, version="1.1.0")
    private, public = sig.generate_keypair()
    service.register_key(public, "release key")
    service.publish(first)
    service.publish(second, signature=sign_package(private, "reach_test", "1.1.0", sha256_hex(second)))
    admin = service.create_token(["admin"], "admin").token
    service.create_token(["publish:reach_*"], "ci")
    server = ThreadedServer(service).__enter__()
    embedded, http = EmbeddedBackend(folder), RemoteBackend(server.url, admin)
    try:
        yield embedded, http, {"first": first, "second": second}
    finally:
        embedded.close()
        http.close()
        server.__exit__(None, None, None)
        service.close()


def test_both_backends_implement_the_protocol_and_answer_reads_with_equal_models(both):
    embedded, http, _ = both
    assert isinstance(embedded, RegistryBackend) and isinstance(http, RegistryBackend)
    questions = [
        (lambda b: b.health(), api.Health),
        (lambda b: b.limits(), api.RegistryLimits),
        (lambda b: b.search(), list),
        (lambda b: b.search(text="reach", level="low", robot="toy", goal="position3d", kind="agent", limit=5), list),
        (lambda b: b.agent("reach_test"), api.AgentInfo),
        (lambda b: b.agent("reach_test", newest=1), api.AgentInfo),
        (lambda b: b.version("reach_test", "1.1.0"), api.VersionDetail),
        (lambda b: b.resolve("reach_test@^1"), api.SignedVersion),
        (lambda b: b.resolve("reach_test@1.0.0", kind="agent"), api.SignedVersion),
        (lambda b: b.list_tokens(), list),
        (lambda b: b.list_keys(), list),
        (lambda b: b.registry_key(), api.RegistryKeyAnswer),
        (lambda b: b.gc(), api.GcResult),
    ]
    for ask, model in questions:
        answers = ask(embedded), ask(http)
        assert answers[0] == answers[1] and isinstance(answers[0], model), answers
    hits = embedded.search()
    assert [(h.name, h.version, h.kind) for h in hits] == [("reach_test", "1.1.0", "agent")]
    assert all(isinstance(item, api.TokenInfo) for item in embedded.list_tokens())
    assert [s.key_id for s in embedded.resolve("reach_test@^1").signatures] == [k.key_id for k in embedded.list_keys()]
    assert embedded.whoami() == api.WhoAmI(token_id=None, scopes=["admin"])  # the folder's own user
    assert http.whoami() == api.WhoAmI(token_id=1, scopes=["admin"])


def test_both_backends_stream_the_same_archive_bytes(both):
    embedded, http, archives = both
    for backend in (embedded, http):
        with backend.resolve_archive("reach_test@^1") as served:
            # the header of install's answer holds the resolution without its description (api.RESOLVED_FIELDS)
            shown = set(api.RESOLVED_FIELDS)
            assert isinstance(served, Served) and isinstance(served.answer, api.SignedVersion)
            assert served.answer.model_dump(include=shown) == embedded.resolve("reach_test@^1").model_dump(include=shown)
            assert served.limit == api.RegistryLimits(max_package_bytes=64 * 1024 * 1024)
            sink = io.BytesIO()
            assert served.copy(sink, served.answer.size) == len(archives["second"])
            assert sink.getvalue() == archives["second"]
        sink = io.BytesIO()
        assert backend.download("reach_test", "1.0.0", sink, len(archives["first"])) == len(archives["first"])
        assert sink.getvalue() == archives["first"]


def test_both_backends_answer_writes_with_equal_models_and_refuse_with_the_same_errors(both):
    embedded, http, archives = both
    again = [backend.publish(archives["first"]) for backend in (embedded, http)]  # the same bytes: a no-op
    assert again[0] == again[1] and isinstance(again[0], api.PublishResult) and not again[0].created
    yanked = [backend.yank("reach_test", "1.0.0", "wrong limits") for backend in (embedded, http)]
    assert yanked[0] == yanked[1] and (yanked[0].yanked, yanked[0].yank_reason) == (True, "wrong limits")
    unyanked = [backend.yank("reach_test", "1.0.0", None, undo=True) for backend in (embedded, http)]
    assert unyanked[0] == unyanked[1] == yanked[0].model_copy(update={"yanked": False, "yank_reason": None})
    made = [backend.create_token(["yank:reach_*"], "both") for backend in (embedded, http)]
    assert all(isinstance(token, api.NewToken) and token.token.startswith("apk_") for token in made)
    revoked = [backend.revoke_token(token.id) for backend, token in zip((embedded, http), made)]
    assert [token.revoked for token in revoked] == [True, True] and isinstance(revoked[0], api.TokenInfo)
    for ask, error in [(lambda b: b.certificate("reach_test", "1.0.0"), NotFound),
                       (lambda b: b.certify("reach_test", "1.0.0"), Conflict),  # it claims no evaluation
                       (lambda b: b.agent("reach_tst"), NotFound),
                       (lambda b: b.resolve("reach_test@^3"), NotFound),
                       (lambda b: b.search(kind="agnet"), AgentpkgError)]:
        first, second = refused(lambda: ask(embedded), error), refused(lambda: ask(http), error)
        assert (type(first), first.message, first.hint) == (type(second), second.message, second.hint)
    assert "search: kind 'agnet' is not a package kind (did you mean 'agent'?)" in str(first)


@pytest.fixture
def bundle_kind():
    """A second kind whose manifests are agent.toml (the only manifest model there is yet)."""
    kind = register_kind(PackageKind("bundle_test", "a kind for these tests", "agent.toml", runs_policy=True))
    yield kind
    unregister_kind(kind.name)


def test_a_name_keeps_its_kind_and_resolution_finds_only_the_kind_asked_for(both, bundle_kind, tmp_path):
    embedded, http, _ = both
    refused(lambda: embedded.publish(_archive(tmp_path, version="2.0.0", kind="bundle_test")), Conflict,
            r"reach_test is published as a package of kind 'agent'; version 2.0.0 says kind 'bundle_test', and a "
            r"name keeps its kind for all its versions")
    embedded.publish(_archive(tmp_path, "bundle_x", kind="bundle_test"))  # verified in this process, which knows it
    for backend in (embedded, http):
        assert [hit.name for hit in backend.search(kind="bundle_test")] == ["bundle_x"]
        assert [hit.name for hit in backend.search(kind="agent")] == ["reach_test"]
        assert backend.resolve("bundle_x", kind="bundle_test").kind == "bundle_test"
        assert backend.resolve("bundle_x").kind == "bundle_test"  # no kind asked: as registries were asked before
        refused(lambda: backend.resolve("bundle_x", kind="agent"), NotFound,
                r"bundle_x is a package of kind 'bundle_test', not 'agent'")
        assert backend.version("bundle_x", "1.0.0").kind == "bundle_test"
    with Registry(http, Settings(home=tmp_path / "home", registry=http.url)) as registry:
        assert registry.resolve("bundle_x", kind="bundle_test").kind == "bundle_test"
        refused(lambda: registry.install("bundle_x"), NotFound,
                r"bundle_x on the registry at http://\S+ is a package of kind 'bundle_test', not 'agent'; nothing was "
                r"installed")
        assert not (tmp_path / "home" / "agents" / "bundle_x").exists()
        assert registry.install("reach_test").version == "1.1.0"


def test_an_embedded_folder_whose_rows_break_the_wire_rules_is_refused_as_a_lying_server_is(both):
    embedded, _http, _ = both
    with embedded.service.sessions() as session:
        from sqlalchemy import text

        session.execute(text("UPDATE versions SET sha256 = 'NOT-A-DIGEST', kind = 'Not A Kind' WHERE version = '1.0.0'"))
        session.commit()
    error = refused(lambda: embedded.resolve("reach_test@1.0.0"), AgentpkgError,
                    r"the registry at \S+ answered /resolve reach_test@1.0.0 with something agentpkg does not accept")
    assert error.code == "invalid_answer"
    assert any(p.startswith("sha256: ") for p in error.problems) and any(p.startswith("kind: ") for p in error.problems)


def test_agentpkg_search_filters_by_kind_and_suggests_a_kind_it_knows(both):
    from tests.registry_fixtures import RUNNER, cli_app

    embedded, http, _ = both
    for where in (embedded.url, http.url):
        result = RUNNER.invoke(cli_app.app, ["search", "--kind", "agent", "--json", "--registry", where])
        assert result.exit_code == 0, result.output
        assert [(hit["name"], hit["kind"]) for hit in json.loads(result.stdout)] == [("reach_test", "agent")]
        result = RUNNER.invoke(cli_app.app, ["search", "--kind", "agnet", "--registry", where])
        assert result.exit_code == 1
        assert "search: kind 'agnet' is not a package kind (did you mean 'agent'?)" in str(result.exception)
