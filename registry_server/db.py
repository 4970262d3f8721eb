"""The registry's metadata tables (SQLAlchemy 2), and opening a database by URL.

One row per published version (with its package kind, `manifests.kinds`), pointing at its archive
by sha256; the port facets of each version (role + type) in their own table so search can filter
by interface in SQL; tokens by hash only;
publishers' public keys and the signatures of versions, the certification queue and certificates.
`(name, version)` is unique: that constraint, not a lock, decides which of two concurrent
publishes of one version wins.

The schema is versioned with Alembic (`registry_server/migrations/`): `open_database` upgrades a
database to the newest revision this code knows, under a lock (PostgreSQL: an advisory lock;
SQLite: `BEGIN IMMEDIATE`) so several workers starting at once migrate it once; a database at a
revision this code does not know (made by a newer agentpkg) is refused with a `ConfigError`.
A database from before migrations (tables, no `alembic_version`) is taken as revision 0001 and
upgraded from there. A change to the models here needs a new file in `migrations/versions/`
and a new `HEAD_REVISION` (`registry_server.reading`; `tests/test_migrations.py` checks that the migrated schema is the
models' schema; `tests/test_registry_depth.py` that `HEAD_REVISION` is the scripts' head). Alembic
is imported only to migrate: a database already at `HEAD_REVISION` opens without it (start-up);
such an embedded database is read without SQLAlchemy at all by `registry_server.reading`.

A database that cannot be opened (PostgreSQL refusing the connection or the password, an unknown
host, a database that does not exist, a URL that does not parse, a damaged SQLite file) is
`RegistryUnavailable` with `UNAVAILABLE` (the API's 503 says the same), the URL with its password
hidden (`hide_password`) and what to check. A PostgreSQL connection attempt gives up after
`CONNECT_TIMEOUT_S` unless the URL sets its own `connect_timeout`.

Each version row carries its version's numbers in indexed integer columns (`major`, `minor`,
`patch`) and its pre-release text (`prerelease`, "" for a release), set from `version` whenever it
is assigned, so "newest first" is an index-ordered query (`NEWEST_FIRST`) rather than parsing
every version in Python. SQL orders by the numbers; among the versions that share them (a release
and its pre-releases) semver's order, not any database collation's, is applied in Python
(`registry_server.versions`).
"""
from __future__ import annotations

import functools
import os
import re
import sqlite3
import time
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as dist_version
from pathlib import Path
from urllib.parse import unquote

from sqlalchemy import (
    Boolean,
    DateTime,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    create_engine,
    event,
    inspect,
    text,
)
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship, sessionmaker, validates

from agentpkg.manifests.errors import ConfigError, RegistryUnavailable
from agentpkg.manifests.kinds import DEFAULT_KIND
from agentpkg.manifests.semver import VERSION_RE
from agentpkg.registry_server.reading import HEAD_REVISION, SQLITE_BUSY_S  # noqa: F401 (HEAD_REVISION: read here too)

MIGRATIONS = Path(__file__).with_name("migrations")
BASELINE = "0001"  # the schema of registries made before migrations existed, at the least
MIGRATION_LOCK = 0x61676E74706B67  # PostgreSQL advisory lock key ("agntpkg") held while migrating
UNAVAILABLE = "the registry's database is busy or unreachable"  # at start, and in the API's 503 answers
CONNECT_TIMEOUT_S = 10  # an unanswered PostgreSQL connection attempt (a dropped SYN) gives up after this


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    pass


class VersionRow(Base):
    __tablename__ = "versions"
    __table_args__ = (UniqueConstraint("name", "version", name="uq_name_version"),
                      Index("ix_versions_name_order", "name", "major", "minor", "patch"))

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(128), index=True)
    version: Mapped[str] = mapped_column(String(64))
    # the package kind (manifests.kinds); a name keeps its kind for all its versions (migration 0005)
    kind: Mapped[str] = mapped_column(String(32), server_default=DEFAULT_KIND)
    # the version's parts, for ordering and range filters in SQL (set by `_split_version`)
    major: Mapped[int] = mapped_column(Integer, server_default="0")
    minor: Mapped[int] = mapped_column(Integer, server_default="0")
    patch: Mapped[int] = mapped_column(Integer, server_default="0")
    prerelease: Mapped[str] = mapped_column(String(64), server_default="")  # "" for a release
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    size: Mapped[int] = mapped_column(Integer)
    level: Mapped[str] = mapped_column(String(8), index=True)
    robot: Mapped[str | None] = mapped_column(String(64), index=True, nullable=True)
    description: Mapped[str] = mapped_column(Text, default="")
    manifest_toml: Mapped[str] = mapped_column(Text)
    published_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    published_by: Mapped[str | None] = mapped_column(String(64), nullable=True)
    yanked: Mapped[bool] = mapped_column(Boolean, default=False)
    yank_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    ports: Mapped[list["PortRow"]] = relationship(back_populates="version", cascade="all, delete-orphan")

    @validates("version")
    def _split_version(self, _key: str, value: str) -> str:
        self.major, self.minor, self.patch, self.prerelease = version_parts(value)
        return value


def version_parts(version: str) -> tuple[int, int, int, str]:
    """(major, minor, patch, pre-release text or "") of a version that passed `parse_version`."""
    found = VERSION_RE.match(version)
    if found is None:  # never stored: publish validates versions first
        raise ValueError(f"not a semantic version: {version!r}")
    return int(found.group(1)), int(found.group(2)), int(found.group(3)), found.group(4) or ""


# newest first by the numbers: exactly the `(name, major, minor, patch)` index's order, read backwards,
# so a query for one agent's best version reads a few index entries, never sorts its rows; a release
# and its own pre-releases share the numbers and are ordered in Python (`registry_server.versions`)
NEWEST_FIRST = (VersionRow.major.desc(), VersionRow.minor.desc(), VersionRow.patch.desc())


class PortRow(Base):
    __tablename__ = "ports"
    __table_args__ = (Index("ix_ports_role_type", "role", "type"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    version_id: Mapped[int] = mapped_column(ForeignKey("versions.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(128))
    role: Mapped[str] = mapped_column(String(16))
    type: Mapped[str] = mapped_column(String(64))
    version: Mapped[VersionRow] = relationship(back_populates="ports")


class TokenRow(Base):
    __tablename__ = "tokens"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    hash: Mapped[str] = mapped_column(String(64), unique=True)
    scopes: Mapped[str] = mapped_column(Text)  # space-separated, e.g. "publish:low_reach_* yank:low_reach_*"
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class PublisherKeyRow(Base):
    """A publisher's public key, registered by (and belonging to) one token; `token_id` None: local."""

    __tablename__ = "publisher_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    key_id: Mapped[str] = mapped_column(String(16), unique=True)
    public_key: Mapped[str] = mapped_column(String(64))
    token_id: Mapped[int | None] = mapped_column(Integer, nullable=True, index=True)
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class SignatureRow(Base):
    """A detached signature of one version (name, version, archive sha256), verified when stored."""

    __tablename__ = "signatures"
    __table_args__ = (UniqueConstraint("version_id", "key_id", name="uq_signature_version_key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    version_id: Mapped[int] = mapped_column(ForeignKey("versions.id", ondelete="CASCADE"), index=True)
    key_id: Mapped[str] = mapped_column(String(16))
    public_key: Mapped[str] = mapped_column(String(64))
    signature: Mapped[str] = mapped_column(String(128))
    signed_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class CertifyJobRow(Base):
    """A queued certification (`registry_server.certify`): survives restarts; one worker claims it.

    At most one job of a version is queued at a time (a partial unique index, migration 0004): of
    two requests at once for a version, one queues it and the other gets that job."""

    __tablename__ = "certify_jobs"
    __table_args__ = (Index("ux_certify_jobs_queued", "name", "version", unique=True,
                            sqlite_where=text("state = 'queued'"), postgresql_where=text("state = 'queued'")),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    version: Mapped[str] = mapped_column(String(64))
    sha256: Mapped[str] = mapped_column(String(64))
    state: Mapped[str] = mapped_column(String(16), index=True, default="queued")  # queued, running, done
    requested_by: Mapped[str] = mapped_column(String(64), default="publish")
    queued_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class CertificateRow(Base):
    """A signed behaviour certificate: `body` is the signed fields as JSON, `signature` over them."""

    __tablename__ = "certificates"
    __table_args__ = (Index("ix_certificates_name_version", "name", "version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    version: Mapped[str] = mapped_column(String(64))
    sha256: Mapped[str] = mapped_column(String(64))
    status: Mapped[str] = mapped_column(String(16))
    body: Mapped[str] = mapped_column(Text)
    signature: Mapped[str] = mapped_column(String(128))
    key_id: Mapped[str] = mapped_column(String(16))
    issued_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


def engine_url(url: str) -> str:
    """`url` as SQLAlchemy opens it: `postgresql://` means the psycopg (3) driver."""
    return "postgresql+psycopg://" + url[len("postgresql://"):] if url.startswith("postgresql://") else url


def open_database(url: str) -> tuple[Engine, sessionmaker]:
    """An engine and session factory for `url`, its schema upgraded to the newest revision.

    A new SQLite file is created 0600 before SQLAlchemy opens it; SQLite gives the WAL and
    shared-memory files the database file's mode, so no file of the database is readable by others.
    (No umask change: the umask is process-wide, and other threads create files meanwhile.)
    """
    given, url = url, engine_url(url)
    is_sqlite = url.startswith("sqlite")
    try:
        connect_args = {"check_same_thread": False, "timeout": SQLITE_BUSY_S} if is_sqlite else \
            ({} if "connect_timeout" in url.partition("?")[2] else {"connect_timeout": CONNECT_TIMEOUT_S})
        # pre-ping: a pooled PostgreSQL connection may have been closed by a server restart
        engine = create_engine(url, connect_args=connect_args, pool_pre_ping=not is_sqlite)
    except (ArgumentError, NoSuchModuleError, ImportError, ValueError, TypeError) as error:
        raise unavailable(given, error, "the URL does not parse or names no installed driver") from None
    if is_sqlite:
        event.listen(engine, "connect", _sqlite_pragmas)
        try:
            _create_private(engine.url.database)
        except OSError as error:
            raise unavailable(given, error, "its file cannot be created") from None
    try:
        upgrade(engine)
    except (DBAPIError, ValueError, TypeError) as error:  # ValueError, TypeError: the driver refused the URL's parts
        engine.dispose()
        raise unavailable(given, error.orig if isinstance(error, DBAPIError) else error) from None
    except BaseException:
        engine.dispose()
        raise
    return engine, sessionmaker(engine, expire_on_commit=False)


def hide_password(url: str) -> str:
    """`url` as given, its password (between `USER:` and the last `@`) shown as `***`."""
    return _password_split(url)[0]


def _password_split(url: str) -> tuple[str, str]:
    """(`url` with its password hidden, the password as written, "" for none)."""
    scheme, sep, rest = url.partition("://")
    at = rest.rfind("@")  # the last: an unencoded @ in a password must not show the rest of it
    user, colon, password = rest[:max(at, 0)].partition(":")
    if not sep or at < 0 or not colon:
        return url, ""
    return f"{scheme}://{user}:***{rest[at:]}", password


def unavailable(url: str, error: BaseException, what: str | None = None) -> RegistryUnavailable:
    """The start-up error of a database that cannot be opened: where, the driver's reason, what to check.

    `what` says what failed before any connection was tried (the URL, the SQLite file)."""
    shown, secret = _password_split(url)
    reason = " ".join(str(error).split())  # the driver's lines on one line
    # drivers do not echo passwords, but a reason quoting the URL must not either (a password of a
    # character or two would blank out the reason's letters instead, and is no secret anyway)
    for hidden in {secret, unquote(secret)}:
        if len(hidden) >= 3:
            reason = reason.replace(hidden, "***")
    reason = re.sub(r"\s*\(Background on this error at: \S+\)", "", reason)[:400]
    if what:
        reason = f"{what} ({reason})" if reason else what
    where = "The URL is `agentpkg serve --database` or database_url in the registry folder's registry.toml (docs/deploy.md)."
    if url.startswith("sqlite"):
        check = ("Check that the database file's folder exists, that this user may read and write it, and that the "
                 "file is a registry database (restore a backup if it was damaged; docs/deploy.md).")
    elif what:
        check = ("Write it postgresql://USER:PASSWORD@HOST[:PORT]/DB (the psycopg driver; percent-encode @ : / in "
                 f"the password). {where}")
    else:
        check = ("Check that PostgreSQL runs there and accepts connections from this machine (listen_addresses, "
                 "pg_hba.conf, a firewall), that the host name resolves, that the user name and password are right "
                 f"(percent-encode @ : / in a password), and that the database exists (createdb -O USER DB). {where}")
    return RegistryUnavailable(f"{UNAVAILABLE}: {shown}: {reason}", hint=check)


@functools.cache
def _scripts():
    from alembic.script import ScriptDirectory  # only to migrate or to name revisions

    return ScriptDirectory(str(MIGRATIONS))


def head_revision() -> str:
    return _scripts().get_current_head()


def schema_revision(connection: Connection) -> str | None:
    """The revision the database is at (None: no `alembic_version` table).

    Read with plain SQL, as Alembic stores it (one row), so that opening an up-to-date database
    needs no Alembic import.
    """
    if not inspect(connection).has_table("alembic_version"):
        return None
    found = connection.execute(text("SELECT version_num FROM alembic_version")).scalars().all()
    if len(found) > 1:
        raise ConfigError(f"the registry database has {len(found)} schema revisions ({', '.join(found)}), not one",
                          hint="Restore a backup (docs/deploy.md): its alembic_version table was edited.")
    return found[0] if found else None


def upgrade(engine: Engine) -> str:
    """Brings the database to the head revision (once, under a lock); returns the revision it was at."""
    with engine.connect() as connection:  # the common case, unlocked: already at the head
        current = schema_revision(connection)
    if current == HEAD_REVISION:
        return current
    from alembic import command  # migrating: Alembic is needed from here on
    from alembic.config import Config

    head = head_revision()
    with engine.begin() as connection:  # one transaction: the lock, the check and every migration
        _lock(connection)
        current = schema_revision(connection)  # again: another process may have migrated meanwhile
        _check_known(current, engine)
        if current != head:
            config = Config()
            config.set_main_option("script_location", str(MIGRATIONS))
            config.attributes["connection"] = connection
            if current is None and inspect(connection).has_table("versions"):
                command.stamp(config, BASELINE)  # made before migrations: at least the baseline's tables
            command.upgrade(config, "head")
    return current


def _lock(connection: Connection) -> None:
    if connection.dialect.name == "sqlite":
        connection.exec_driver_sql("BEGIN IMMEDIATE")  # the database's write lock, to the commit
    elif connection.dialect.name == "postgresql":
        connection.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": MIGRATION_LOCK})


def _check_known(current: str | None, engine: Engine) -> None:
    scripts = _scripts()
    if current is None or current in {s.revision for s in scripts.walk_revisions()}:
        return
    where = engine.url.render_as_string(hide_password=True)
    raise ConfigError(
        f"the registry database {where} is at schema revision '{current}', which this agentpkg "
        f"({_agentpkg_version()}, newest revision '{head_revision()}') does not know: a newer agentpkg "
        "has upgraded it",
        hint="Upgrade agentpkg to the version that upgraded the database (pip install -U agentpkg) and start "
             "it again. Databases are never downgraded: to go back, restore a backup taken before the upgrade "
             "(docs/deploy.md).")


def _agentpkg_version() -> str:
    try:
        return dist_version("agentpkg")
    except PackageNotFoundError:
        return "version unknown"


def _create_private(database: str | None) -> None:
    if not database or database == ":memory:" or database.startswith("file:"):
        return
    try:
        os.close(os.open(database, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    except FileExistsError:
        pass  # an existing registry keeps the mode its owner gave it


def _sqlite_pragmas(connection, _record) -> None:
    cursor = connection.cursor()
    cursor.execute(f"PRAGMA busy_timeout={int(SQLITE_BUSY_S * 1000)}")
    _use_wal(cursor)
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.close()


def _use_wal(cursor) -> None:
    """WAL lets readers run beside one writer (several processes on one embedded folder).

    The mode is a property of the file, so only a fresh database switches. Switching needs an
    exclusive lock that SQLite does not wait for through the busy handler: several processes opening
    a fresh registry at once got "database is locked" here. So the switch is retried while another
    connection holds the file, for as long as the busy timeout would have waited.
    """
    deadline = time.monotonic() + SQLITE_BUSY_S
    while True:
        try:
            if cursor.execute("PRAGMA journal_mode").fetchone()[0] != "wal":
                cursor.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as error:
            if "locked" not in str(error) or time.monotonic() > deadline:
                raise
            time.sleep(0.01)
