"""One agent's versions in order, from SQL: the newest first, requirements narrowed in SQL, the best match.

The order lives in the indexed `major`, `minor`, `patch` columns of `versions`
(`registry_server.db.NEWEST_FIRST`, the index's own order); among the versions that share the
numbers (a release above its pre-releases, then semver's pre-release order: `rc.2` < `rc.10`,
numbers before words, which is not any database collation's) the few rows are ordered here from
the `prerelease` column, without parsing.

A requirement (`^1.2`, `>=1,<2`) becomes a SQL condition on `(major, minor, patch)` that every
matching version meets: a superset, inclusive at both ends, because the exact rule (pre-releases,
`!=`, strict bounds) stays with `Requirement.matches`, which the rows SQL returns still go through
newest first, so the scan stops at the first (the best) match.
"""
from __future__ import annotations

from typing import Callable, Iterable

from semantic_version.base import AllOf, AnyOf, Never, Range
from sqlalchemy import and_, false, func, or_, select, tuple_

from agentpkg.manifests.semver import Requirement
from agentpkg.registry_server.db import NEWEST_FIRST, VersionRow

STREAM_BATCH = 16
NUMBERS = tuple_(VersionRow.major, VersionRow.minor, VersionRow.patch)
# what `summary` shows of a version, and the order columns: never the manifest text
SUMMARY_COLUMNS = (VersionRow.id, VersionRow.name, VersionRow.version, VersionRow.sha256, VersionRow.size,
                   VersionRow.level, VersionRow.robot, VersionRow.description, VersionRow.published_at,
                   VersionRow.yanked, VersionRow.yank_reason, VersionRow.kind, VersionRow.major, VersionRow.minor,
                   VersionRow.patch, VersionRow.prerelease)


def requirement_condition(requirement: Requirement):
    """A SQL condition on the version columns that every version matching `requirement` meets, or None."""
    condition = None if requirement.spec is None else _clause(requirement.spec.clause)  # None: "*", any version
    if not requirement.allows_prerelease():
        release = VersionRow.prerelease == ""
        condition = release if condition is None else and_(condition, release)
    return condition


def _clause(clause):
    """SQL for one of semantic_version's clauses; None where any version may match it."""
    if isinstance(clause, Range):
        target = (clause.target.major, clause.target.minor, clause.target.patch)
        if clause.operator == Range.OP_EQ:
            return NUMBERS == target
        if clause.operator in (Range.OP_GT, Range.OP_GTE):
            return NUMBERS >= target  # inclusive: 1.2.3 > 1.2.3-rc.1, and `matches` decides the rest
        if clause.operator in (Range.OP_LT, Range.OP_LTE):
            return NUMBERS <= target
        return None  # `!=`: nearly everything matches
    if isinstance(clause, AllOf):
        parts = [part for part in map(_clause, clause.clauses) if part is not None]
        return and_(*parts) if parts else None
    if isinstance(clause, AnyOf):
        parts = [_clause(part) for part in clause.clauses]
        return None if any(part is None for part in parts) else or_(*parts)
    if isinstance(clause, Never):
        return false()
    return None  # Always, or a clause this code does not know: no narrowing, `matches` still decides


def newest_first(rows: Iterable) -> list:
    """`rows` (with the version columns) sorted newest first, by the numbers then semver's pre-release order."""
    return sorted(rows, key=order_key, reverse=True)


def order_key(row) -> tuple:
    """Semver precedence from the columns: the numbers, a release above its pre-releases, then the
    pre-release's identifiers (numbers numerically and below words, words in ASCII order, a longer
    list above its own prefix), so nothing is parsed."""
    return (row.major, row.minor, row.patch, not row.prerelease, prerelease_key(row.prerelease))


def prerelease_key(prerelease: str) -> tuple:
    if not prerelease:
        return ()
    return tuple((0, int(part), "") if part.isdigit() else (1, 0, part) for part in prerelease.split("."))


def first_match(rows: Iterable, matches: Callable[[str], bool]):
    """The highest row of `rows` (in `NEWEST_FIRST` order) whose version `matches`, reading as few as it can:
    the rows of the first numbers with a match, compared by `order_key`."""
    found: list = []
    for row in rows:
        if found and (row.major, row.minor, row.patch) != (found[0].major, found[0].minor, found[0].patch):
            break
        if matches(row.version):
            found.append(row)
    return max(found, key=order_key) if found else None


def best(session, requirement: Requirement, columns=SUMMARY_COLUMNS):
    """The highest non-yanked version of `requirement`'s agent that it matches (a row of `columns`), or None."""
    statement = select(*columns).where(VersionRow.name == requirement.name, VersionRow.yanked.is_(False))
    condition = requirement_condition(requirement)
    if condition is not None:
        statement = statement.where(condition)
    # streamed in small batches (a server-side cursor on PostgreSQL): the scan stops at the first
    # match, usually within the first batch, so a deep agent's other rows are never fetched
    result = session.execute(statement.order_by(*NEWEST_FIRST).execution_options(yield_per=STREAM_BATCH))
    try:
        return first_match(result, requirement.matches)
    finally:
        result.close()


def newest(session, name: str, limit: int) -> tuple[list, object, int] | None:
    """(`name`'s newest `limit` versions newest first, its latest non-yanked release, how many it has),
    in three index-ordered queries that read at most `limit` + a few rows; None when it has none."""
    count = session.scalar(select(func.count()).where(VersionRow.name == name))
    if not count:
        return None
    # within one set of numbers the release first, so a cut at the limit keeps the highest
    release_first = (VersionRow.prerelease == "").desc()
    rows = session.execute(select(*SUMMARY_COLUMNS).where(VersionRow.name == name)
                           .order_by(*NEWEST_FIRST, release_first).limit(limit)).all()
    latest = best(session, Requirement(name))
    return newest_first(rows), latest, count


def latest_release(rows: Iterable):
    """The highest non-yanked release among `rows` (with the version columns), or None; no parsing."""
    releases = [row for row in rows if not row.yanked and not row.prerelease]
    return max(releases, key=lambda row: (row.major, row.minor, row.patch)) if releases else None
