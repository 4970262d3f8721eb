"""The embedded registry's read-only path: its SQLite database read with the standard library.

`agentpkg search` on the embedded registry should start in a few hundred milliseconds, and
SQLAlchemy with the declarative models costs about that to import alone. So a folder's database
that is already at the head revision (the common case: checked with one query) is opened here with
`sqlite3` and read by the same SQL text the service runs (`registry_server.search`, written once
for both). Anything else (no database yet, an older or a newer revision, a PostgreSQL URL) gets
`None`, and the caller uses `RegistryService`, which migrates the database or refuses it.
Nothing here writes: the connection is `query_only`.
"""
from __future__ import annotations

import sqlite3

from agentpkg.registry_server.config import DB_FILE, RegistryConfig

HEAD_REVISION = "0005"  # the newest file in migrations/versions/ (checked by tests/test_registry_depth.py)
SQLITE_BUSY_S = 30.0  # how long an SQLite connection waits for another one's lock


def open_reader(config: RegistryConfig) -> sqlite3.Connection | None:
    """A read-only connection to the folder's database if it exists at `HEAD_REVISION`, else None."""
    path = config.data_dir / DB_FILE
    if config.database_url is not None or not path.is_file():
        return None
    connection = sqlite3.connect(path, timeout=SQLITE_BUSY_S, check_same_thread=False)
    try:
        connection.row_factory = sqlite3.Row
        connection.execute("PRAGMA query_only=ON")
        found = [row[0] for row in connection.execute("SELECT version_num FROM alembic_version")]
    except sqlite3.DatabaseError:  # no alembic_version (made before migrations), or not a database
        found = []
    if found != [HEAD_REVISION]:
        connection.close()
        return None
    return connection


def runner(connection: sqlite3.Connection):
    """`registry_server.search.Execute` for a connection from `open_reader`."""
    return lambda statement, params: connection.execute(statement, params).fetchall()
