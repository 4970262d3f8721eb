"""What the web pages read: a page of search hits, one agent's versions, one version's details.

Each query loads only the columns its page shows and pages in SQL, so a page costs about the same
with 10 versions in the registry as with 1,000 (`bench/bench_pages.py`): the index counts and
orders agents in SQL and reads full rows for one page of them only; an agent page reads the
summary columns of its versions and the manifest of one. Parsed manifests are cached by their
text (a version's manifest never changes), and so are small image files of archives, keyed by
the archive's sha256.
"""
from __future__ import annotations

import functools
import json
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select

from agentpkg.manifests.composite import parse_any_manifest
from agentpkg.manifests.errors import NotFound
from agentpkg.manifests.package_io.archive import read_archive
from agentpkg.manifests.semver import check_name
from agentpkg.registry_server.db import CertificateRow, CertifyJobRow, PublisherKeyRow, SignatureRow, VersionRow
from agentpkg.registry_server.search import SUMMARY_COLUMNS, SearchQuery, best_versions, filtered, training_method
from agentpkg.registry_server.versions import latest_release, newest_first

PAGE_SIZE = 20
MAX_PAGE = 10_000
VERSION_COLUMNS = (VersionRow.id, VersionRow.version, VersionRow.sha256, VersionRow.size, VersionRow.published_at,
                   VersionRow.yanked, VersionRow.yank_reason, VersionRow.major, VersionRow.minor, VersionRow.patch,
                   VersionRow.prerelease)
RELEASE = VersionRow.prerelease == ""  # releases only, as search shows them


@dataclass
class HitsPage:
    hits: list[dict]
    total: int
    page: int
    pages: int


def _hit(row) -> dict:
    """A hit's columns, and what the agent learned from (as `agentpkg search` shows it) instead of its manifest."""
    hit = {key: value for key, value in row.items() if key != "manifest_toml"}
    hit["training_method"] = training_method(row["manifest_toml"])
    return hit


def hits_page(session, query: SearchQuery, page: int) -> HitsPage:
    """One page of agents matching `query`, the most recently published first."""
    query.check()
    matching = filtered(session, select(VersionRow.id), query).where(RELEASE)
    newest = func.max(VersionRow.published_at).label("newest")
    agents = select(VersionRow.name, newest).where(VersionRow.id.in_(matching)).group_by(VersionRow.name)
    total = session.scalar(select(func.count()).select_from(agents.subquery())) or 0
    pages = max(1, -(-total // PAGE_SIZE))
    page = min(page, pages)
    names = [row.name for row in session.execute(agents.order_by(newest.desc(), VersionRow.name)
                                                 .limit(PAGE_SIZE).offset((page - 1) * PAGE_SIZE))]
    rows = session.execute(select(*(VersionRow.__table__.c[c] for c in SUMMARY_COLUMNS), VersionRow.published_at,
                                  VersionRow.manifest_toml)
                           .where(VersionRow.id.in_(best_versions(session, query, names))))
    best = {row.name: _hit(row._mapping) for row in rows}
    return HitsPage(hits=[best[n] for n in names if n in best], total=total, page=page, pages=pages)


def robots(session) -> list[str]:
    return sorted(r for r in session.scalars(select(VersionRow.robot).distinct()) if r)


def versions_of(service, session, name: str) -> list:
    """The versions of `name`, highest first (summary columns only); NotFound, with did-you-mean, if none."""
    check_name(name, "agent name")
    rows = session.execute(select(*VERSION_COLUMNS).where(VersionRow.name == name)).all()
    if not rows:
        service._rows(session, name)  # raises the registry's own NotFound, with its did-you-mean
    return newest_first(rows)  # by the version columns: nothing parsed


def shown_version(name: str, versions: list, wanted: str | None):
    """The version an agent page shows: `wanted`, or the latest release (the highest if all are yanked)."""
    if wanted is None:
        latest = latest_release(versions)
        wanted = latest.version if latest else versions[0].version
    for row in versions:
        if row.version == wanted:
            return row
    known = ", ".join(r.version for r in versions[:20])
    raise NotFound(f"{name} has no version {wanted} (published: {known}{', ...' if len(versions) > 20 else ''})")


def kind_of(session, name: str) -> str | None:
    """The package kind of `name` (a name keeps its kind for all its versions), None if unpublished."""
    return session.scalar(select(VersionRow.kind).where(VersionRow.name == name).limit(1))


def manifest_of(session, version_id: int) -> Any:
    """The stored manifest of a version: an `AgentManifest`, or a composite's `CompositeManifest`."""
    return _parsed(session.scalar(select(VersionRow.manifest_toml).where(VersionRow.id == version_id)))


@functools.lru_cache(maxsize=512)
def _parsed(manifest_toml: str) -> Any:
    return parse_any_manifest(manifest_toml, "stored manifest")


def signers(session, version_id: int) -> list[dict]:
    """The version's signatures with what the registry knows of each key (owner, description, revoked)."""
    rows = session.execute(
        select(SignatureRow.key_id, SignatureRow.signed_at, PublisherKeyRow.token_id, PublisherKeyRow.description,
               PublisherKeyRow.revoked_at)
        .outerjoin(PublisherKeyRow, PublisherKeyRow.key_id == SignatureRow.key_id)
        .where(SignatureRow.version_id == version_id).order_by(SignatureRow.id))
    return [{"key_id": r.key_id, "signed_at": _day(r.signed_at),
             "owner": "local" if r.token_id is None else f"token {r.token_id}",
             "description": r.description or "", "revoked": r.revoked_at is not None} for r in rows]


def certificate_of(session, name: str, version: str) -> tuple[dict | None, bool]:
    """(the newest certificate's fields or None, whether a certification is still pending)."""
    body = session.scalar(select(CertificateRow.body).where(CertificateRow.name == name, CertificateRow.version == version)
                          .order_by(CertificateRow.id.desc()).limit(1))
    pending = session.scalar(select(CertifyJobRow.id).where(
        CertifyJobRow.name == name, CertifyJobRow.version == version, CertifyJobRow.state != "done").limit(1))
    return (json.loads(body) if body else None), pending is not None


def _day(moment) -> str:
    return moment.strftime("%Y-%m-%d %H:%M UTC") if moment else ""


# ---- files from archives ---------------------------------------------------------------------

FILE_CACHE_BYTES = 16 * 1024 * 1024
FILE_CACHE_ITEM_MAX = 4 * 1024 * 1024
_files: OrderedDict[tuple[str, str], bytes] = OrderedDict()
_files_lock = threading.Lock()  # pages are served from a thread pool


def archive_file(service, sha256: str, path: str) -> bytes | None:
    """One file of a stored archive (None: it has none of that name), read from the verified archive
    (its digest and index checked). The archive's small files are cached together: a page reads
    its card and checks its images from one read of the archive."""
    with _files_lock:
        if (sha256, path) in _files:
            _files.move_to_end((sha256, path))
            return _files[(sha256, path)]
    contents = read_archive(service.blobs.read_verified(sha256), source=f"archive {sha256[:12]}...")
    with _files_lock:
        for name, data in contents.files.items():
            if len(data) <= FILE_CACHE_ITEM_MAX:
                _files[(sha256, name)] = data
        while sum(len(v) for v in _files.values()) > FILE_CACHE_BYTES:
            _files.popitem(last=False)
    return contents.files.get(path)
