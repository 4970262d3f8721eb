"""The package kind of each version: a `kind` column on `versions`, 'agent' for every existing row.

A manifest names its kind (`manifests.kinds`; absent means agent), and a registry row keeps it, so
search can filter by kind and resolution can say "that name is a stack, not an agent" once
registries hold more than agents. Every version published before this revision is an agent (no
other kind existed), which the column's server default gives them: a plain ADD COLUMN, no
backfill, no table copy (on SQLite a copied `versions` table would cascade-delete its ports and
signatures). As in 0002 to 0004, what is there already is left alone.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-28
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    if "kind" in {column["name"] for column in sa.inspect(op.get_bind()).get_columns("versions")}:
        return
    op.add_column("versions", sa.Column("kind", sa.String(32), nullable=False, server_default="agent"))


def downgrade() -> None:
    op.drop_column("versions", "kind")
