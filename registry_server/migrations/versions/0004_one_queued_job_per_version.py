"""At most one queued certification job per version: a partial unique index on `certify_jobs`.

Two requests at once for a version that has no queued job could both queue one (the request reads,
then inserts); with `ux_certify_jobs_queued` (name, version) WHERE state = 'queued' the second
insert fails and the request answers the job the first queued (`registry_server.certify.request`).
Duplicates queued before this revision are removed first, the oldest of each version kept (they
would measure the same bytes; no certificate is lost, since only queued jobs go). As in 0002 and
0003, what is there already is left alone (a database whose tables a newer `create_all` made, or
one stamped back to an older revision, has the index).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-24
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

INDEX = "ux_certify_jobs_queued"
QUEUED = sa.text("state = 'queued'")


def upgrade() -> None:
    if INDEX in {index["name"] for index in sa.inspect(op.get_bind()).get_indexes("certify_jobs")}:
        return
    op.execute("DELETE FROM certify_jobs WHERE state = 'queued' AND id NOT IN "
               "(SELECT min(id) FROM certify_jobs WHERE state = 'queued' GROUP BY name, version)")
    op.create_index(INDEX, "certify_jobs", ["name", "version"], unique=True,
                    sqlite_where=QUEUED, postgresql_where=QUEUED)


def downgrade() -> None:
    op.drop_index(INDEX, table_name="certify_jobs")
