"""Sortable version columns: `major`, `minor`, `patch` and `prerelease` on `versions`, indexed with the name.

They let the registry order one agent's versions (resolve, the latest, search's best version per
agent) in SQL through the `(name, major, minor, patch)` index instead of loading every row and
parsing every version in Python (a 1,000-version agent cost 7-11x a 10-version one). Existing rows
are backfilled here from their `version` text, in batches, by the rule the model applies to new
rows (`registry_server.db.version_parts`), written out here so the migration stays as it was run.
Plain ADD COLUMN with a default, no table copy: on SQLite a copied `versions` table would
cascade-delete its ports and signatures. As in 0002, what is there already is left alone (a
database stamped 0001 whose tables a newer `create_all` made has the columns); the backfill then
writes the values they hold.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15
"""
from __future__ import annotations

import re

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

BATCH = 1000
# stored versions passed `manifests.semver.parse_version` when they were published
_VERSION = re.compile(r"(\d+)\.(\d+)\.(\d+)(?:-([0-9A-Za-z.-]+))?\Z")


def version_parts(version: str) -> tuple[int, int, int, str]:
    found = _VERSION.match(version)
    if found is None:
        raise ValueError(f"versions: {version!r} is not a semantic version; fix or remove that row, then upgrade")
    return int(found.group(1)), int(found.group(2)), int(found.group(3)), found.group(4) or ""


def upgrade() -> None:
    inspector = sa.inspect(op.get_bind())
    present = {column["name"] for column in inspector.get_columns("versions")}
    for column in ("major", "minor", "patch"):
        if column not in present:
            op.add_column("versions", sa.Column(column, sa.Integer(), nullable=False, server_default="0"))
    if "prerelease" not in present:
        op.add_column("versions", sa.Column("prerelease", sa.String(64), nullable=False, server_default=""))
    versions = sa.table("versions", sa.column("id", sa.Integer()), sa.column("version", sa.String()),
                        sa.column("major", sa.Integer()), sa.column("minor", sa.Integer()),
                        sa.column("patch", sa.Integer()), sa.column("prerelease", sa.String()))
    connection = op.get_bind()
    last = 0
    while True:
        rows = connection.execute(sa.select(versions.c.id, versions.c.version).where(versions.c.id > last)
                                  .order_by(versions.c.id).limit(BATCH)).all()
        if not rows:
            break
        for row in rows:
            major, minor, patch, prerelease = version_parts(row.version)
            connection.execute(versions.update().where(versions.c.id == row.id).values(
                major=major, minor=minor, patch=patch, prerelease=prerelease))
        last = rows[-1].id
    if "ix_versions_name_order" not in {index["name"] for index in inspector.get_indexes("versions")}:
        op.create_index("ix_versions_name_order", "versions", ["name", "major", "minor", "patch"])


def downgrade() -> None:
    op.drop_index("ix_versions_name_order", table_name="versions")
    for column in ("prerelease", "patch", "minor", "major"):
        op.drop_column("versions", column)
