"""Schema migrations (Alembic, `registry_server/migrations/`) on SQLite and on a real PostgreSQL.

A fresh database migrates to exactly the models' schema; a registry made at revision 0001 (the
schema before signatures and certificates) upgrades in place with its versions, archives and
tokens kept; a registry from before migrations is taken as 0001 and upgraded; a database of a
revision this code does not know is refused, naming it and how to upgrade; several processes
opening one fresh database at once migrate it once.
"""
from __future__ import annotations

import threading
from pathlib import Path

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from sqlalchemy import create_engine, inspect, text

from agentpkg.client.package import load_package
from agentpkg.client.registry import open_registry
from agentpkg.client.settings import Settings
from agentpkg.manifests import signatures as sig
from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.manifest import MANIFEST_FILE, parse_manifest
from agentpkg.manifests.package_io.archive import sha256_hex
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.auth import LOCAL, hash_token
from agentpkg.registry_server.blobs import BlobStore
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.db import (
    BASELINE,
    MIGRATIONS,
    Base,
    PortRow,
    TokenRow,
    VersionRow,
    engine_url,
    head_revision,
    open_database,
    schema_revision,
)
from agentpkg.registry_server.service import RegistryService
from tests.factory import write_agent
from tests.hostile import refused
from tests.registry_fixtures import RUNNER, cli_app

OLD_TABLES = {"versions", "ports", "tokens"}
NEW_TABLES = {"publisher_keys", "signatures", "certify_jobs", "certificates"}
OLD_TOKEN = "apk_" + "o" * 40


@pytest.fixture(params=["sqlite", "postgres"])
def database(request, tmp_path) -> str:
    """An empty database's URL (SQLite in the registry folder `tmp_path/registry`, or PostgreSQL)."""
    if request.param == "sqlite":
        (tmp_path / "registry").mkdir(mode=0o700)
        yield f"sqlite:///{tmp_path / 'registry' / 'registry.db'}"
        return
    cluster = request.getfixturevalue("postgres_cluster")
    url = cluster.new_database(template=None)
    yield url
    cluster.drop_database(url)


def _folder(tmp_path: Path, url: str) -> Path:
    """The registry folder of `url`, its registry.toml naming the database (so the embedded client uses it)."""
    folder = tmp_path / "registry"
    folder.mkdir(mode=0o700, exist_ok=True)
    (folder / "registry.toml").write_text(f"database_url = '{url}'\n")
    return folder


def _migrate(url: str, revision: str) -> None:
    engine = create_engine(engine_url(url))
    with engine.begin() as connection:
        config = Config()
        config.set_main_option("script_location", str(MIGRATIONS))
        config.attributes["connection"] = connection
        command.upgrade(config, revision)
    engine.dispose()


def _revision(url: str) -> str | None:
    engine = create_engine(engine_url(url))
    with engine.connect() as connection:
        found = schema_revision(connection)
    engine.dispose()
    return found


def _fill_as_an_old_registry(tmp_path: Path, url: str, folder: Path) -> str:
    """A version (its row, port facets and archive) and a token, written into the 0001 tables only."""
    package = load_package(write_agent(tmp_path / "old_agent"))
    data = pack_files(package.files)
    sha256 = sha256_hex(data)
    BlobStore(folder / "blobs").put(data, sha256)
    engine = create_engine(engine_url(url))
    manifest = parse_manifest(package.files[MANIFEST_FILE].decode(), "agent.toml")
    row = RegistryService._new_row(None, manifest, sha256, len(data), LOCAL)
    with engine.begin() as connection:  # into the old tables' columns only (later revisions added some)
        old = {column["name"] for column in inspect(connection).get_columns("versions")} - {"id"}
        version_id = connection.execute(VersionRow.__table__.insert().values(
            {name: getattr(row, name) for name in old if getattr(row, name) is not None})).inserted_primary_key[0]
        connection.execute(PortRow.__table__.insert(), [{"version_id": version_id, "name": p.name, "role": p.role,
                                                         "type": p.type} for p in row.ports])
        connection.execute(TokenRow.__table__.insert().values(hash=hash_token(OLD_TOKEN), scopes="admin",
                                                              description="from the old registry"))
    engine.dispose()
    return sha256


def test_a_fresh_database_migrates_to_exactly_the_models_schema(database):
    engine, _sessions = open_database(database)
    try:
        with engine.connect() as connection:
            assert schema_revision(connection) == head_revision()
            # what autogenerate would write for the models against the migrated database: nothing
            assert compare_metadata(MigrationContext.configure(connection), Base.metadata) == []
        assert set(inspect(engine).get_table_names()) == OLD_TABLES | NEW_TABLES | {"alembic_version"}
    finally:
        engine.dispose()


def test_a_registry_at_revision_0001_upgrades_in_place_keeping_its_data(database, tmp_path):
    folder = _folder(tmp_path, database)
    _migrate(database, BASELINE)  # the schema as it was before signatures and certificates
    engine = create_engine(engine_url(database))
    assert set(inspect(engine).get_table_names()) == OLD_TABLES | {"alembic_version"}
    engine.dispose()
    sha256 = _fill_as_an_old_registry(tmp_path, database, folder)

    service = RegistryService(RegistryConfig.for_folder(folder))  # opening it upgrades it
    try:
        assert _revision(database) == head_revision() != BASELINE
        assert NEW_TABLES <= set(inspect(service.engine).get_table_names())
        found = service.resolve("reach_test")
        assert (found.version, found.sha256, found.signatures) == ("1.0.0", sha256, [])
        assert found.kind == "agent" and service.search(kind="agent")[0].name == "reach_test"  # 0005's default
        assert service.authenticate(OLD_TOKEN).scopes == ("admin",)
        assert service.search(observation="joint_positions")[0].name == "reach_test"  # the port facets
        service.register_key(sig.public_key_text(sig.generate_keypair()[0]), "after the upgrade")  # a new table
    finally:
        service.close()
    with open_registry(Settings(home=tmp_path / "home", registry=str(folder))) as registry:
        assert registry.install("reach_test@1.0.0").sha256 == sha256


def test_a_registry_from_before_migrations_is_taken_as_0001_and_upgraded(tmp_path):
    folder = tmp_path / "registry"
    folder.mkdir(mode=0o700)
    url = f"sqlite:///{folder / 'registry.db'}"
    # what `create_all` made before migrations: the tables of then (revision 0001's), no alembic_version
    _migrate(url, BASELINE)
    engine = create_engine(url)
    with engine.begin() as connection:
        connection.execute(text("DROP TABLE alembic_version"))
    engine.dispose()
    sha256 = _fill_as_an_old_registry(tmp_path, url, folder)
    service = RegistryService(RegistryConfig.for_folder(folder))
    try:
        assert _revision(url) == head_revision()
        assert service.resolve("reach_test").sha256 == sha256
        with service.engine.connect() as connection:
            assert compare_metadata(MigrationContext.configure(connection), Base.metadata) == []
    finally:
        service.close()


def test_a_database_of_a_newer_schema_is_refused_naming_the_revision(database, tmp_path):
    folder = _folder(tmp_path, database)
    engine, _sessions = open_database(database)
    with engine.begin() as connection:  # as a newer agentpkg would leave it
        connection.execute(text("UPDATE alembic_version SET version_num = '0099_from_the_future'"))
    engine.dispose()
    error = refused(lambda: RegistryService(RegistryConfig.for_folder(folder)), ConfigError,
                    r"schema revision '0099_from_the_future', which this agentpkg \(.*newest revision "
                    rf"'{head_revision()}'\) does not know(.|\n)*pip install -U agentpkg")
    assert "password" not in str(error).lower()
    result = RUNNER.invoke(cli_app.app, ["serve", "--data", str(folder)])  # `agentpkg serve` refuses it too
    assert isinstance(result.exception, ConfigError)
    assert "schema revision '0099_from_the_future'" in str(result.exception)
    assert _revision(database) == "0099_from_the_future"  # left as it was
    assert not (folder / "admin-token").exists()


def test_six_openers_of_a_fresh_database_at_once_migrate_it_once(database):
    # threads with a connection each: the lock is the database's, so processes are kept apart the same way
    barrier, errors, engines = threading.Barrier(6), [], []

    def open_it():
        barrier.wait()
        try:
            engines.append(open_database(database)[0])
        except Exception as error:  # collected: the test fails naming it
            errors.append(error)

    threads = [threading.Thread(target=open_it) for _ in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()  # a hang is pytest's timeout; a busy machine only takes longer
    for engine in engines:
        engine.dispose()
    assert errors == [] and len(engines) == 6
    assert _revision(database) == head_revision()
