"""Alembic's environment: migrates the connection `open_database` hands over, or `sqlalchemy.url`.

`open_database` runs every upgrade inside its own transaction on a connection it already holds
(with the lock that keeps two processes from migrating at once), passed as
`config.attributes["connection"]`. Run by hand (`alembic -x url=... upgrade head` with a config
naming this folder) it opens the URL itself.
"""
from __future__ import annotations

from alembic import context
from sqlalchemy import create_engine

from agentpkg.registry_server.db import Base, engine_url

config = context.config


def _migrate(connection) -> None:
    context.configure(connection=connection, target_metadata=Base.metadata,
                      render_as_batch=connection.dialect.name == "sqlite",  # SQLite alters tables by copying
                      compare_type=True)
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is not None:
    _migrate(connection)
else:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.get_main_option("sqlalchemy.url")
    engine = create_engine(engine_url(url))
    with engine.begin() as opened:
        _migrate(opened)
    engine.dispose()
