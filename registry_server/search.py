"""Search by interface: filters on level, robot, port facets (role + type) and text, in SQL.

Facets were stored at publish time (one `ports` row per port), so "low-level agents whose goal is
a position3d and whose action is joint_velocities for a ur5e" is one query. Each agent appears
once, at its highest non-yanked version that matches.
"""
from __future__ import annotations

from dataclasses import dataclass

import semantic_version
from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from manifests.errors import AgentpkgError
from manifests.ports import PORT_TYPES
from manifests.errors import did_you_mean
from registry_server.db import PortRow, VersionRow

SUMMARY_COLUMNS = (VersionRow.name, VersionRow.version, VersionRow.level, VersionRow.robot,
                   VersionRow.description, VersionRow.sha256, VersionRow.size)


@dataclass(frozen=True)
class SearchQuery:
    text: str | None = None
    level: str | None = None
    robot: str | None = None
    goal: str | None = None
    action: str | None = None
    observation: str | None = None
    limit: int = 100

    def check(self) -> "SearchQuery":
        if self.level not in (None, "high", "low"):
            raise AgentpkgError(f"search: level '{self.level}' is not high or low")
        for role in ("goal", "action", "observation"):
            value = getattr(self, role)
            if value is not None and value not in PORT_TYPES:
                raise AgentpkgError(f"search: --{role} '{value}' is not a port type{did_you_mean(value, PORT_TYPES)}",
                                    hint=f"Port types: {', '.join(PORT_TYPES)}.")
        return self


def search(session: Session, query: SearchQuery) -> list[dict]:
    query.check()
    statement = select(*SUMMARY_COLUMNS).where(VersionRow.yanked.is_(False))
    if query.level:
        statement = statement.where(VersionRow.level == query.level)
    if query.robot:
        statement = statement.where(VersionRow.robot == query.robot)
    if query.text:
        pattern = f"%{query.text.lower()}%"
        statement = statement.where(or_(VersionRow.name.like(pattern), VersionRow.description.ilike(pattern)))
    for role in ("goal", "action", "observation"):
        port_type = getattr(query, role)
        if port_type:
            facet = select(PortRow.version_id).where(PortRow.role == role, PortRow.type == port_type)
            statement = statement.where(VersionRow.id.in_(facet))
    best: dict[str, tuple[semantic_version.Version, dict]] = {}
    for row in session.execute(statement):
        version = semantic_version.Version(row.version)
        if version.prerelease:
            continue
        if row.name not in best or version > best[row.name][0]:
            best[row.name] = (version, dict(row._mapping))
    return [best[name][1] for name in sorted(best)][: query.limit]
