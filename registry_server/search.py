"""Search by interface: filters on kind, level, robot, port facets (role + type) and text, in SQL.

Facets were stored at publish time (one `ports` row per port), so "low-level agents whose goal is
a position3d and whose action is joint_velocities for a ur5e" is one query. Each agent appears
once, at its highest non-yanked release that matches: chosen in SQL too, one index read per agent
(`BEST_PER_AGENT`: each agent's versions newest first by the indexed version columns, up to the
first that matches), so an agent with 1,000 versions costs what one with 10 does
(`bench/bench_registry.py`).

The queries are SQL text with named parameters that SQLite and PostgreSQL both run, written once
here: the service runs them through SQLAlchemy (`text`), the embedded registry's read-only path
(`registry_server.reading`) through the standard library's sqlite3, so `agentpkg search` starts
without importing SQLAlchemy. `search` takes the function that runs a statement; `filtered` and
`best_versions` wrap the same text for the web pages' SQLAlchemy queries.

Text is matched literally: the search text and the tag are LIKE patterns only around their
escaped selves (`like_literal`, with `/` as the escape character, which both databases take the
same way; PostgreSQL's default escape, the backslash, is then an ordinary character). A query is
bounded the same way on every path in (`SearchQuery.check`: the API's parameter limits, the
embedded registry's read, the web form), so no way in searches for more than another.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping

from agentpkg.manifests.api_schema import SearchHit
from agentpkg.manifests.errors import AgentpkgError, did_you_mean
from agentpkg.manifests.identifiers import IDENTIFIER_MAX, IDENTIFIER_RE, show
from agentpkg.manifests.kinds import KINDS
from agentpkg.manifests.manifest import TRAINING_METHODS
from agentpkg.manifests.ports import PORT_TYPES

# a search hit's columns (`versions`), never the manifest text
SUMMARY_COLUMNS = ("name", "version", "level", "robot", "description", "sha256", "size", "kind")
# the bounds of a query (`registry_server.schemas` declares the API's parameters with them)
TEXT_MAX = 200
LIMIT_MAX = 1000
LIKE_ESCAPE = "/"
_CONTROL_RE = re.compile(r"[\x00-\x1f\x7f]")
# runs one statement (SQL text, named parameters) and gives its rows as mappings
Execute = Callable[[str, dict], Iterable[Mapping]]

# the ids of each agent's highest release among the versions `{where}` matches, read through the
# `(name, major, minor, patch)` index: the agents' names come from a loose scan of the index (a
# recursive query that jumps from one name to the next, one index seek per agent), and for each
# name the index is read newest first up to the first version that passes the filters (`LIMIT 1`),
# usually the newest itself; a ranking window over the matching versions would read every one.
# Releases of one agent differ in their numbers, so the index's order is semver's order;
# pre-releases are never search hits.
BEST_PER_AGENT = """WITH RECURSIVE agent_names(name) AS (
    SELECT min(name) FROM versions
    UNION ALL
    SELECT (SELECT min(later.name) FROM versions AS later WHERE later.name > agent_names.name)
    FROM agent_names WHERE agent_names.name IS NOT NULL)
SELECT (SELECT versions.id FROM versions
        WHERE versions.name = agent_names.name AND versions.prerelease = '' AND {where}
        ORDER BY versions.major DESC, versions.minor DESC, versions.patch DESC LIMIT 1) AS id
FROM agent_names WHERE agent_names.name IS NOT NULL"""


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
    kind: str | None = None  # a package kind (manifests.kinds)

    def check(self) -> "SearchQuery":
        if self.text is not None:
            if len(self.text) > TEXT_MAX:
                raise AgentpkgError(f"search: the text is {len(self.text):,} characters, over the limit of {TEXT_MAX}",
                                    hint="Search for a word or two of the name or description.")
            control = _CONTROL_RE.search(self.text)
            if control:
                raise AgentpkgError(f"search: the text holds a control character (U+{ord(control.group()):04X}); "
                                    "search for printable text")
        if isinstance(self.limit, bool) or not isinstance(self.limit, int) or not 1 <= self.limit <= LIMIT_MAX:
            raise AgentpkgError(f"search: limit {show(str(self.limit))} is not from 1 to {LIMIT_MAX}")
        if self.robot is not None and (len(self.robot) > IDENTIFIER_MAX or not IDENTIFIER_RE.match(self.robot)):
            raise AgentpkgError(f"search: robot '{show(self.robot)}' is not a robot name (letters, digits and "
                                f"_ . : / -, at most {IDENTIFIER_MAX} characters), e.g. ur5e")
        if self.level not in (None, "high", "low"):
            raise AgentpkgError(f"search: level '{self.level}' is not high or low")
        for role in ("goal", "action", "observation"):
            value = getattr(self, role)
            if value is not None and value not in PORT_TYPES:
                raise AgentpkgError(f"search: --{role} '{value}' is not a port type{did_you_mean(value, PORT_TYPES)}",
                                    hint=f"Port types: {', '.join(PORT_TYPES)}.")
        if self.kind is not None and self.kind not in KINDS:
            raise AgentpkgError(f"search: kind '{show(str(self.kind))}' is not a package kind"
                                f"{did_you_mean(str(self.kind)[:64], KINDS)}", hint=f"Kinds: {', '.join(KINDS)}.")
        if self.tag is not None and not IDENTIFIER_RE.match(self.tag):
            raise AgentpkgError(f"search: tag '{show(self.tag)}' is not a tag (letters, digits, _ . : / -)")
        return self


def search(execute: Execute, query: SearchQuery) -> list[SearchHit]:
    """The hits for `query`, one per agent, by name; `execute` runs a statement (SQLAlchemy or sqlite3).

    Each hit is built as the wire's model, so a row that breaks its rules (a database from
    elsewhere) fails here, on every way in, as a lying registry's answer would in the client."""
    query.check()
    where, params = conditions(execute, query)
    columns = ", ".join(f"versions.{column}" for column in SUMMARY_COLUMNS)
    statement = (f"SELECT {columns}, versions.manifest_toml FROM versions WHERE versions.id IN "
                 f"({BEST_PER_AGENT.format(where=where)}) ORDER BY versions.name LIMIT :limit")
    hits = execute(statement, {**params, "limit": query.limit})
    return [SearchHit(**{column: row[column] for column in SUMMARY_COLUMNS},
                      training_method=training_method(row["manifest_toml"])) for row in hits]


def training_method(manifest_toml: str) -> str | None:
    """`training.method` of a stored manifest (what the agent learned from), None where it has none.

    Read from the text like `manifest_tags`: the stored manifest is always `AgentManifest.to_toml()`,
    whose `[training]` table lists its plain keys before any sub-table, and the value was validated
    against `TRAINING_METHODS` at publish.
    """
    found = _METHOD_RE.search(manifest_toml)
    return found.group(1) if found and found.group(1) in TRAINING_METHODS else None


def conditions(execute: Execute, query: SearchQuery) -> tuple[str, dict]:
    """SQL (over `versions`) for the non-yanked versions that match `query`, and its parameters."""
    where, params = ["versions.yanked = :unyanked"], {"unyanked": False}
    if query.level:
        where.append("versions.level = :level")
        params["level"] = query.level
    if query.robot:
        where.append("versions.robot = :robot")
        params["robot"] = query.robot
    if query.kind:
        where.append("versions.kind = :kind")
        params["kind"] = query.kind
    if query.text:
        # names are lower case; descriptions are compared lower-cased (what ILIKE does, in both databases)
        where.append(f"(versions.name LIKE :pattern ESCAPE '{LIKE_ESCAPE}' "
                     f"OR lower(versions.description) LIKE :pattern ESCAPE '{LIKE_ESCAPE}')")
        params["pattern"] = f"%{like_literal(query.text.lower())}%"
    for role in ("goal", "action", "observation"):
        port_type = getattr(query, role)
        if port_type:
            where.append(f"versions.id IN (SELECT ports.version_id FROM ports WHERE ports.role = '{role}' "
                         f"AND ports.type = :{role}_type)")
            params[f"{role}_type"] = port_type
    if query.tag:
        ids = tagged(execute, " AND ".join(where), params, query.tag)
        where.append(f"versions.id IN ({', '.join(map(str, ids)) or 'NULL'})")  # ids from the database: integers
    return " AND ".join(where), params


def filtered(session, statement, query: SearchQuery):
    """`statement` (a SQLAlchemy select over `versions`) narrowed by `conditions`: the web pages' form."""
    from sqlalchemy import text

    where, params = conditions(session_runner(session), query)
    return statement.where(text(where).bindparams(**params))


def best_versions(session, query: SearchQuery, names: list[str] | None = None):
    """`BEST_PER_AGENT` for `query` (and only `names`, if given) as a SQLAlchemy select of ids."""
    from sqlalchemy import bindparam, column, text

    where, params = conditions(session_runner(session), query)
    if names is not None:
        where += " AND versions.name IN :names"
        return text(BEST_PER_AGENT.format(where=where)).bindparams(
            bindparam("names", names, expanding=True), **params).columns(column("id"))
    return text(BEST_PER_AGENT.format(where=where)).bindparams(**params).columns(column("id"))


def session_runner(session) -> Execute:
    from sqlalchemy import text

    return lambda statement, params: [row._mapping for row in session.execute(text(statement), params)]


def tagged(execute: Execute, where: str, params: dict, tag: str) -> list[int]:
    """The ids of the versions `where` finds whose manifest lists `tag` in `tags`.

    Tags have no table of their own: SQL narrows by the quoted tag anywhere in the stored manifest,
    then the top-level `tags = [...]` of each candidate is read exactly (the stored manifest is
    always `AgentManifest.to_toml()`, whose top-level keys come before its first table).
    """
    escaped = like_literal('"' + tag + '"')
    candidates = execute(f"SELECT versions.id, versions.manifest_toml FROM versions WHERE {where} "
                         f"AND versions.manifest_toml LIKE :tag_pattern ESCAPE '{LIKE_ESCAPE}'",
                         {**params, "tag_pattern": f"%{escaped}%"})
    return [row["id"] for row in candidates if tag in manifest_tags(row["manifest_toml"])]


def like_literal(text: str) -> str:
    """`text` as a LIKE pattern that matches only itself (with `ESCAPE '/'`): `%`, `_` and `/` escaped."""
    return text.replace(LIKE_ESCAPE, LIKE_ESCAPE * 2).replace("%", LIKE_ESCAPE + "%").replace("_", LIKE_ESCAPE + "_")


def manifest_tags(manifest_toml: str) -> list[str]:
    top = manifest_toml.split("\n[", 1)[0]
    found = _TAGS_RE.search(top)
    return _QUOTED_RE.findall(found.group(1)) if found else []


_METHOD_RE = re.compile(r'^\[training\]\n(?:(?!\[)[^\n]*\n)*?method = "([a-z-]+)"$', re.MULTILINE)
_TAGS_RE = re.compile(r"^tags = \[(.*?)\]", re.MULTILINE | re.DOTALL)
_QUOTED_RE = re.compile(r'"([^"\\]*)"')
