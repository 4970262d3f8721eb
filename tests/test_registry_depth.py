"""Registry depth: versions ordered in SQL by indexed columns give semver's answers, at any depth.

Resolve, an agent's latest version and search's best version per agent are chosen from the
`major`/`minor`/`patch`/`prerelease` columns (`registry_server.versions`), so these tests hold them
to `manifests.semver.Requirement` (semantic_version), the rule they replace, over pre-releases,
yanked versions and awkward requirements, through the real client on all four backends. The
queries are also checked structurally: at 1,000 versions they run the same statements as at 10
and never read the manifests, and search's plan reads each agent through the version index (no
timings here: `bench/bench_registry.py` has those). The embedded registry's sqlite3 read path
(`registry_server.reading`) gives the service's hits and opens only a database at the head
revision. Migration 0003 adds and backfills the columns in an existing registry, on SQLite and
PostgreSQL.
"""
from __future__ import annotations

import random
import re
import sqlite3

import pytest
import sqlalchemy as sa
from sqlalchemy import create_engine, event, inspect

from agentpkg.client.package import load_package
from agentpkg.manifests.errors import NotFound
from agentpkg.manifests.manifest import MANIFEST_FILE, parse_manifest
from agentpkg.manifests.semver import Requirement
from agentpkg.registry_server import db
from agentpkg.registry_server.auth import LOCAL
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService
from tests.factory import write_agent
from tests.hostile import refused
from tests.test_migrations import _migrate, database  # noqa: F401 (a fixture)

TRICKY = ["0.9.0", "1.0.0-alpha", "1.0.0-alpha.1", "1.0.0-alpha.beta", "1.0.0-beta.2", "1.0.0-beta.11",
          "1.0.0-rc.1", "1.0.0", "1.2.0", "1.2.10", "1.2.9", "1.10.0", "1.9.3", "2.0.0-rc.2", "2.0.0-rc.10",
          "2.0.0-1", "2.0.0-0a", "10.0.0", "2.0.0", "2.1.0"]
YANKED = {"2.1.0", "1.10.0", "2.0.0-rc.10"}
REQUIREMENTS = ["*", "^1", "^1.2", "~1.2", ">=1,<2", "1.2.9", "1.10.0", ">=2.0.0-rc.1", "^2.0.0-rc.1", ">=2.0.0-0,<2.0.0",
                "<1.0.0", "!=10.0.0", ">=1.2.10", ">1.2.10,<1.9.4", "^0.9", "^3", "==1.0.0-beta.11", ">=11"]


def _manifest(tmp_path):
    package = load_package(write_agent(tmp_path / "template"))
    return parse_manifest(package.files[MANIFEST_FILE].decode(), "agent.toml")


def _add_versions(service: RegistryService, manifest, name: str, versions, yanked=frozenset()) -> None:
    """Rows as publish writes them (`_new_row`), without an archive each: these tests never download."""
    with service.sessions() as session:
        for version in versions:
            row = service._new_row(manifest.model_copy(update={"name": name, "version": version}), "0" * 64, 1, LOCAL)
            row.yanked, row.yank_reason = (True, "test") if version in yanked else (False, None)
            session.add(row)
        session.commit()


def _expected(requirement: str, versions, yanked) -> str | None:
    """What the registry answered before the columns existed: exact pin (even yanked), else the best unyanked."""
    wanted = Requirement.parse(f"deep@{requirement}")
    if wanted.exact is not None and wanted.exact in versions:
        return wanted.exact
    return wanted.best([v for v in versions if v not in yanked])


def test_head_revision_is_the_migration_scripts_head():
    assert db.HEAD_REVISION == db.head_revision()


def test_resolve_gives_semvers_answer_over_prereleases_yanked_versions_and_ranges(registry_env, tmp_path):
    versions = TRICKY[:]
    random.Random(3).shuffle(versions)  # publish order is not version order
    _add_versions(registry_env.service, _manifest(tmp_path), "deep", versions, YANKED)
    with registry_env.open() as registry:
        for requirement in REQUIREMENTS:
            expected = _expected(requirement, TRICKY, YANKED)
            if expected is None:
                refused(lambda: registry.resolve(f"deep@{requirement}"), NotFound,
                        rf"no version of deep matches '{re.escape(requirement)}' \(published: 0\.9\.0, 1\.0\.0-alpha, ")
            else:
                assert registry.resolve(f"deep@{requirement}").version == expected, requirement


def test_the_latest_version_and_the_version_list_keep_their_meaning(registry_env, tmp_path):
    versions = TRICKY[:]
    random.Random(5).shuffle(versions)
    _add_versions(registry_env.service, _manifest(tmp_path), "deep", versions, YANKED)
    agent = registry_env.service.agent("deep").model_dump()
    assert agent["latest"] == Requirement("deep").best([v for v in TRICKY if v not in YANKED]) == "10.0.0"
    assert [v["version"] for v in agent["versions"]] == versions  # publish order, as before
    with registry_env.open() as registry:
        manifest, _sha, extra = registry.info("deep")
        assert manifest.version == "10.0.0"
        assert "2.1.0 (yanked)" in extra["versions"]


def test_info_lists_the_newest_versions_in_semver_order_and_how_many_there_are(registry_env, tmp_path):
    versions = [f"{major}.{minor}.0" for major in range(1, 4) for minor in range(10)] + ["3.9.0-rc.1", "3.9.0-rc.10"]
    random.Random(7).shuffle(versions)
    _add_versions(registry_env.service, _manifest(tmp_path), "deep", versions, {"3.9.0"})
    newest = registry_env.service.agent("deep", newest=5).model_dump()
    assert [v["version"] for v in newest["versions"]] == ["3.9.0", "3.9.0-rc.10", "3.9.0-rc.1", "3.8.0", "3.7.0"]
    assert (newest["count"], newest["latest"]) == (32, "3.8.0")  # 3.9.0 is yanked
    with registry_env.open() as registry:
        _manifest_found, _sha, extra = registry.info("deep")
    # oldest to newest, as info always showed them
    assert extra["versions"].startswith("2.2.0, 2.3.0, ")
    assert extra["versions"].endswith(", 3.8.0, 3.9.0-rc.1, 3.9.0-rc.10, 3.9.0 (yanked) (the newest 20 of 32)")
    refused(lambda: registry_env.service.agent("deeep", newest=5), NotFound, r"no agent named 'deeep'.*'deep'")


def test_search_shows_each_agents_highest_release_that_matches(registry_env, tmp_path):
    manifest = _manifest(tmp_path)
    _add_versions(registry_env.service, manifest, "deep", TRICKY, YANKED)
    _add_versions(registry_env.service, manifest, "only_pre", ["1.0.0-rc.1", "1.0.0-rc.2"])
    _add_versions(registry_env.service, manifest, "all_yanked", ["1.0.0"], {"1.0.0"})
    with registry_env.open() as registry:
        hits = {hit["name"]: hit["version"] for hit in registry.search()}
        assert hits == {"deep": "10.0.0"}  # pre-releases and yanked versions are never hits
        _add_versions(registry_env.service, manifest.model_copy(update={"description": "special"}), "deep",
                      ["1.11.0"])
        # the best version among those matching the filter, not the agent's best overall
        assert [(h["name"], h["version"]) for h in registry.search("special")] == [("deep", "1.11.0")]


def _statements(engine, action) -> list[str]:
    seen: list[str] = []

    def record(_conn, _cursor, statement, *_args):
        seen.append(statement)

    event.listen(engine, "before_cursor_execute", record)
    try:
        action()
    finally:
        event.remove(engine, "before_cursor_execute", record)
    return seen


def test_resolve_info_and_search_run_the_same_statements_at_1000_versions_as_at_10(tmp_path):
    service = RegistryService(RegistryConfig.for_folder(tmp_path / "registry"))
    try:
        manifest = _manifest(tmp_path)
        _add_versions(service, manifest, "shallow", [f"1.{minor}.0" for minor in range(10)])
        _add_versions(service, manifest, "deep", [f"{major}.{minor}.0" for major in range(1, 11) for minor in range(100)])
        shapes, lookups = {}, {}
        for name in ("shallow", "deep"):
            lookups[name] = _statements(service.engine, lambda: (service.resolve(name), service.resolve(f"{name}@^1"),
                                                                service.agent(name), service.agent(name, 20)))
            shapes[name] = lookups[name] + _statements(service.engine, lambda: service.search(text=name))
        assert shapes["deep"] == shapes["shallow"]
        # no manifest is read to resolve or list versions (search reads its hits' only, one per agent)
        assert not any("manifest_toml" in statement for statement in lookups["deep"])
        assert service.resolve("deep").version == "10.99.0" and service.resolve("deep@^1").version == "1.99.0"
    finally:
        service.close()


def test_search_reads_each_agent_through_the_version_index_not_every_version(tmp_path):
    """Search's best version per agent is one index read per agent (a loose scan of the names, then
    each agent's versions newest first up to the first match): SQLite's plan never scans the
    versions table nor sorts its rows, whatever the filters."""
    from agentpkg.registry_server.search import BEST_PER_AGENT, SearchQuery, conditions, session_runner

    service = RegistryService(RegistryConfig.for_folder(tmp_path / "registry"))
    try:
        manifest = _manifest(tmp_path)
        _add_versions(service, manifest, "deep", [f"{major}.{minor}.0" for major in range(1, 4) for minor in range(50)])
        for query in (SearchQuery(), SearchQuery(text="deep", level="low", robot="toy", goal="position3d")):
            with service.sessions() as session:
                where, params = conditions(session_runner(session), query)
                plan = [row[-1] for row in session.execute(sa.text("EXPLAIN QUERY PLAN " + BEST_PER_AGENT.format(
                    where=where)), params)]
            assert not any(re.match(r"SCAN (versions|later)\b", step) or "TEMP B-TREE" in step for step in plan), plan
            assert any("USING INDEX ix_versions_name_order (name=?)" in step for step in plan), plan
        assert [(hit.name, hit.version) for hit in service.search()] == [("deep", "3.49.0")]
    finally:
        service.close()


def test_embedded_search_reads_a_head_database_without_the_service_and_migrates_an_older_one_first(tmp_path):
    """At the head revision search needs no `RegistryService` (nor SQLAlchemy); a registry at an older
    revision is searched through the service, which upgrades it, and both give the service's hits."""
    from agentpkg.client.embedded import EmbeddedBackend

    folder = tmp_path / "registry"
    service = RegistryService(RegistryConfig.for_folder(folder))
    _add_versions(service, _manifest(tmp_path), "deep", ["1.0.0", "1.2.0", "2.0.0-rc.1"])
    expected = service.search(text="dee")
    service.close()
    backend = EmbeddedBackend(folder)
    try:
        assert backend.search(text="dee") == expected and [h.version for h in expected] == ["1.2.0"]
        assert "service" not in backend.__dict__  # read with sqlite3, nothing opened through SQLAlchemy
    finally:
        backend.close()
    engine = create_engine(db.engine_url(f"sqlite:///{folder / 'registry.db'}"))
    with engine.begin() as connection:
        connection.execute(sa.text("UPDATE alembic_version SET version_num = '0002'"))
    engine.dispose()
    backend = EmbeddedBackend(folder)
    try:
        assert backend.search(text="dee") == expected
        assert "service" in backend.__dict__  # not at the head: the service opened it (and migrated it)
        with backend.service.engine.connect() as connection:
            assert db.schema_revision(connection) == db.HEAD_REVISION
    finally:
        backend.close()


def test_the_sqlite3_reader_opens_only_a_database_at_the_head_revision(tmp_path):
    """Anything it cannot read as-is goes to the service (which migrates, refuses or reports it)."""
    from agentpkg.registry_server.reading import open_reader

    folder = tmp_path / "registry"
    config = RegistryConfig.for_folder(folder)
    assert open_reader(config) is None  # no database yet: the service creates it
    RegistryService(config).close()
    reader = open_reader(config)
    assert reader is not None
    with pytest.raises(sqlite3.OperationalError, match="readonly"):  # `query_only`: it never writes
        reader.execute("DELETE FROM versions")
    reader.close()
    engine = create_engine(db.engine_url(config.url))
    with engine.begin() as connection:
        connection.execute(sa.text("INSERT INTO alembic_version VALUES ('0003b')"))  # two revisions: the service refuses
    engine.dispose()
    assert open_reader(config) is None
    (folder / "registry.db").write_bytes(b"not a database at all" * 100)
    assert open_reader(config) is None
    assert open_reader(RegistryConfig.for_folder(folder, database_url="postgresql://u@localhost/x")) is None


def test_migration_0003_backfills_the_version_columns_of_an_existing_registry(database):
    _migrate(database, "0002")
    engine = create_engine(db.engine_url(database))
    versions = ["1.0.0", "1.0.0-rc.1", "1.2.10", "0.1.0", "2.0.0-beta.2.x", "1.10.3"]
    with engine.begin() as connection:
        assert "major" not in {c["name"] for c in inspect(connection).get_columns("versions")}
        old = sa.table("versions", *(sa.column(c) for c in ("name", "version", "sha256", "size", "level", "description",
                                                            "manifest_toml", "published_at", "yanked")))
        connection.execute(old.insert(), [
            {"name": "old_agent", "version": v, "sha256": "0" * 64, "size": 1, "level": "low", "description": "",
             "manifest_toml": "", "published_at": db.utcnow(), "yanked": False} for v in versions])
    engine.dispose()
    engine, sessions = db.open_database(database)  # upgrades it to the head
    try:
        with engine.connect() as connection:
            assert db.schema_revision(connection) == db.HEAD_REVISION
            rows = connection.execute(sa.select(db.VersionRow.version, db.VersionRow.major, db.VersionRow.minor,
                                                db.VersionRow.patch, db.VersionRow.prerelease)).all()
            indexes = {index["name"] for index in inspect(connection).get_indexes("versions")}
        assert {tuple(row) for row in rows} == {(v, *db.version_parts(v)) for v in versions}
        assert ("2.0.0-beta.2.x", 2, 0, 0, "beta.2.x") in {tuple(row) for row in rows}
        assert "ix_versions_name_order" in indexes
    finally:
        engine.dispose()
