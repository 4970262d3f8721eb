"""Search by interface: filters on level, robot, port facets (role + type) and text, in SQL.

Facets were stored at publish time (one `ports` row per port), so "low-level agents whose goal is
a position3d and whose action is joint_velocities for a ur5e" is one query. Each agent appears
once, at its highest non-yanked release that matches: chosen in SQL too, one index read per agent
(`best_versions`: each agent's versions newest first by the indexed version columns, up to the
first that matches), so an agent with 1,000 versions costs what one with 10 does
(`bench/bench_registry.py`).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from sqlalchemy import func, or_, select
from sqlalchemy.orm import Session

from manifests.errors import AgentpkgError
from manifests.ports import PORT_TYPES
from manifests.errors import did_you_mean
from manifests.identifiers import IDENTIFIER_RE, show
from manifests.manifest import TRAINING_METHODS
from registry_server.db import NEWEST_FIRST, PortRow, VersionRow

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
    tag: str | None = None  # the web pages' filter (`registry_server.web`)

    def check(self) -> "SearchQuery":
        if self.level not in (None, "high", "low"):
            raise AgentpkgError(f"search: level '{self.level}' is not high or low")
        for role in ("goal", "action", "observation"):
            value = getattr(self, role)
            if value is not None and value not in PORT_TYPES:
                raise AgentpkgError(f"search: --{role} '{value}' is not a port type{did_you_mean(value, PORT_TYPES)}",
                                    hint=f"Port types: {', '.join(PORT_TYPES)}.")
        if self.tag is not None and not IDENTIFIER_RE.match(self.tag):
            raise AgentpkgError(f"search: tag '{show(self.tag)}' is not a tag (letters, digits, _ . : / -)")
        return self


def search(session: Session, query: SearchQuery) -> list[dict]:
    query.check()
    best = best_versions(filtered(session, select(VersionRow.id), query))
    hits = session.execute(select(*SUMMARY_COLUMNS, VersionRow.manifest_toml).where(VersionRow.id.in_(best))
                           .order_by(VersionRow.name).limit(query.limit))
    return [{**{k: v for k, v in row._mapping.items() if k != "manifest_toml"},
             "training_method": training_method(row.manifest_toml)} for row in hits]


def training_method(manifest_toml: str) -> str | None:
    """`training.method` of a stored manifest (what the agent learned from), None where it has none.

    Read from the text like `manifest_tags`: the stored manifest is always `AgentManifest.to_toml()`,
    whose `[training]` table lists its plain keys before any sub-table, and the value was validated
    against `TRAINING_METHODS` at publish.
    """
    found = _METHOD_RE.search(manifest_toml)
    return found.group(1) if found and found.group(1) in TRAINING_METHODS else None


def filtered(session: Session, statement, query: SearchQuery):
    """`statement` (over `versions`) narrowed to the non-yanked versions that match `query`."""
    statement = statement.where(VersionRow.yanked.is_(False))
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
    if query.tag:
        statement = statement.where(VersionRow.id.in_(tagged(session, statement, query.tag)))
    return statement


def best_versions(matching):
    """The ids of each agent's highest release among the versions `matching` (a select of
    `VersionRow.id` with its filters, `filtered`), read through the `(name, major, minor, patch)` index.

    Per agent, not per version: the agents' names come from a loose scan of the index (a recursive
    query that jumps from one name to the next, one index seek per agent), and for each name the
    index is read newest first until the first version that passes the filters (`LIMIT 1`), usually
    the newest itself. So an agent with 1,000 versions costs what one with 10 does; a ranking window
    over the matching versions would read every one of them. Releases of one agent differ in their
    numbers, so the index's order is semver's order; pre-releases are never search hits.
    """
    others = VersionRow.__table__.alias("later")
    names = select(func.min(VersionRow.name).label("name")).cte("agent_names", recursive=True)
    names = names.union_all(select(select(func.min(others.c.name)).where(others.c.name > names.c.name)
                                   .scalar_subquery()).where(names.c.name.is_not(None)))
    newest = (matching.where(VersionRow.name == names.c.name, VersionRow.prerelease == "")
              .order_by(*NEWEST_FIRST).limit(1).correlate(names).scalar_subquery())
    return select(newest).where(names.c.name.is_not(None))


def tagged(session: Session, statement, tag: str) -> list[int]:
    """The ids of the versions `statement` finds whose manifest lists `tag` in `tags`.

    Tags have no table of their own: SQL narrows by the quoted tag anywhere in the stored manifest,
    then the top-level `tags = [...]` of each candidate is read exactly (the stored manifest is
    always `AgentManifest.to_toml()`, whose top-level keys come before its first table).
    """
    candidates = statement.with_only_columns(VersionRow.id, VersionRow.manifest_toml).where(
        VersionRow.manifest_toml.contains(f'"{tag}"', autoescape=True))
    return [row.id for row in session.execute(candidates) if tag in manifest_tags(row.manifest_toml)]


def manifest_tags(manifest_toml: str) -> list[str]:
    top = manifest_toml.split("\n[", 1)[0]
    found = _TAGS_RE.search(top)
    return _QUOTED_RE.findall(found.group(1)) if found else []


_METHOD_RE = re.compile(r'^\[training\]\n(?:(?!\[)[^\n]*\n)*?method = "([a-z-]+)"$', re.MULTILINE)
_TAGS_RE = re.compile(r"^tags = \[(.*?)\]", re.MULTILINE | re.DOTALL)
_QUOTED_RE = re.compile(r'"([^"\\]*)"')
