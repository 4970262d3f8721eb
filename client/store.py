"""The local agent store: installed agents in `settings.store_dir/<name>/<version>/`.

Each installed folder holds the package's files and `.agentpkg-installed.json` (name, version,
archive sha256, yank state and reason known at install, the signatures the registry served, when),
written in the same atomic rename
as the files, so a folder with a marker is always a complete install. The runtime finds agents here:

    from agentpkg.client.store import installed_path, list_installed
    installed_path("low_reach_ur5e", "1.2.0")   # Path or None
    list_installed()                             # [InstalledAgent(name, version, sha256, path), ...]

Store paths are built only from names and versions that pass the project's rules, and checked
to resolve inside the store before anything is created or deleted there; only a complete install
of that same name and version is ever replaced.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

from agentpkg.client.settings import Settings, get_settings
from agentpkg.manifests.errors import AgentpkgError, ArchiveError
from agentpkg.manifests.identifiers import NAME_RE, SHA256_RE
from agentpkg.manifests.kinds import KIND_RE
from agentpkg.manifests.semver import Requirement, version_key, version_problem
from agentpkg.manifests.toml_safe import load_json

if TYPE_CHECKING:
    from agentpkg.manifests.api_schema import SignedVersion

# client.package and manifests.manifest (the manifest models, numpy) are imported where a file is
# written: `agentpkg list` reads markers only and should start fast (tests/test_cli_startup.py)

MARKER = ".agentpkg-installed.json"
MAX_MARKER_BYTES = 64 * 1024


@dataclass(frozen=True)
class InstalledAgent:
    name: str
    version: str
    sha256: str
    path: Path
    yanked: bool = False
    yank_reason: str | None = None
    signatures: tuple = ()  # manifests.api_schema.SignatureInfo, as served: re-verified on every use
    signer: str = "unsigned"  # set by Registry.install: the trusted key id that signed it (client.trust)
    kind: str = "agent"  # the package kind (manifests/kinds.py); markers written before kinds hold agents

    def to_dict(self) -> dict:
        return {"name": self.name, "version": self.version, "sha256": self.sha256, "path": str(self.path),
                "signer": self.signer, "kind": self.kind}




@functools.cache
def _marker_model() -> type[SignedVersion]:
    """The marker's model, for writing one: the registry's answer, tolerant of markers written before
    the size and the yank state were recorded. Made on first use: reading markers needs no pydantic."""
    from agentpkg.manifests.api_schema import SignedVersion

    class Marker(SignedVersion):
        size: int = 0
        yanked: bool = False

    return Marker


def _read(folder: Path) -> InstalledAgent | None:
    """The install in `folder` as its marker describes it, or None for no marker or one that does not hold.

    Read with the standard library (an installed agent's start-up path, `client.agent.load`); a
    marker with signatures has them validated by `SignatureInfo`, the model they were served as.
    """
    path = folder / MARKER
    try:
        if folder.is_symlink() or path.is_symlink() or path.stat().st_size > MAX_MARKER_BYTES:
            return None
        marker = load_json(path.read_bytes(), str(path), "install marker", max_bytes=MAX_MARKER_BYTES)
    except (OSError, AgentpkgError):
        return None
    if not isinstance(marker, dict):
        return None
    name, version, sha256 = marker.get("name"), marker.get("version"), marker.get("sha256")
    yanked, reason, signatures = marker.get("yanked", False), marker.get("yank_reason"), marker.get("signatures") or []
    kind = marker.get("kind", "agent")
    # a marker describes the folder it sits in, nothing else
    if ((folder.parent.name, folder.name) != (name, version) or not isinstance(name, str) or not NAME_RE.match(name)
            or version_problem(version) is not None or not isinstance(sha256, str) or not SHA256_RE.match(sha256)
            or not isinstance(yanked, bool) or not isinstance(signatures, list)
            # the wire's `Text` (at most 64 Ki characters) as served: the marker's own size bound holds it
            or not (reason is None or isinstance(reason, str))
            or not isinstance(kind, str) or not KIND_RE.match(kind)):
        return None
    checked: tuple = ()
    if signatures:
        from pydantic import TypeAdapter, ValidationError

        from agentpkg.manifests.api_schema import SignatureInfo

        try:
            checked = tuple(TypeAdapter(list[SignatureInfo]).validate_python(signatures))
        except ValidationError:
            return None
    return InstalledAgent(name, str(version), sha256, folder, yanked, reason, checked, kind=kind)


def target_dir(name: str, version: str, settings: Settings) -> Path:
    """`<store>/<name>/<version>` for a valid name and version, checked to lie inside the store."""
    from pydantic import ValidationError

    try:
        checked = _marker_model()(name=name, version=version, sha256="0" * 64, size=0, yanked=False)
    except ValidationError as error:
        raise ArchiveError(f"refusing to use '{name}' '{version}' as a store folder: "
                           f"{error.errors()[0]['msg']}") from None
    store = settings.store_dir.resolve()
    target = store / checked.name / checked.version
    # the store may sit behind a link; the agent's folders may not lead out of it
    if target.resolve() != target or target.parent.parent != store:
        raise ArchiveError(f"refusing to install into {target}: it resolves to {target.resolve()}, outside the "
                           f"store {store}", hint="Remove the link from the store folder.")
    return target


def installed(name: str, version: str, settings: Settings | None = None) -> InstalledAgent | None:
    settings = settings or get_settings()
    try:
        return _read(target_dir(name, version, settings))
    except AgentpkgError:
        return None


def installed_path(name: str, version: str, settings: Settings | None = None) -> Path | None:
    """The folder of an installed agent, or None when that version is not installed."""
    found = installed(name, version, settings)
    return found.path if found else None


def list_installed(settings: Settings | None = None) -> list[InstalledAgent]:
    """Every complete install, sorted by name then version."""
    settings = settings or get_settings()
    if not settings.store_dir.is_dir():
        return []
    found = [agent for folder in settings.store_dir.glob("*/*") if (agent := _read(folder))]
    return sorted(found, key=lambda a: (a.name, version_key(a.version)))


def best_installed(requirement: Requirement, settings: Settings | None = None) -> InstalledAgent | None:
    """The highest installed version matching `requirement`, for working offline.

    A range never picks a version that was yanked when it was installed; an exact pin may.
    """
    versions = {a.version: a for a in list_installed(settings) if a.name == requirement.name
                and (requirement.exact is not None or not a.yanked)}
    best = requirement.best(list(versions))
    return versions[best] if best else None


def _marker(found: SignedVersion) -> bytes:
    data = {**found.model_dump(include={"name", "version", "sha256", "size", "yanked", "yank_reason", "signatures",
                                        "kind"}),
            "installed_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    return json.dumps(data, indent=2).encode()


def note_yank_state(agent: InstalledAgent, found: SignedVersion) -> InstalledAgent:
    """Records a yank (or unyank), or new signatures, the registry reported for an installed version,
    for later offline use."""
    known = (agent.yanked, agent.yank_reason, tuple(agent.signatures))
    if known == (found.yanked, found.yank_reason, tuple(found.signatures)) or agent.sha256 != found.sha256:
        return agent
    from agentpkg.manifests.package_io.files import write_atomic

    write_atomic(agent.path / MARKER, _marker(found))
    return InstalledAgent(agent.name, agent.version, agent.sha256, agent.path, found.yanked, found.yank_reason,
                          tuple(found.signatures), kind=agent.kind)


def install_archive(found: SignedVersion, archive: Path, limits, check, settings: Settings | None = None,
                    source: str = "archive") -> InstalledAgent:
    """Installs the verified archive file `archive` (sha256 `found.sha256`) as `found` names it, streaming
    its members into the store atomically; `check(kept)` sees the manifest before anything is visible."""
    settings = settings or get_settings()
    target = target_dir(found.name, found.version, settings)
    from pydantic import ValidationError

    try:
        marker = _marker_model().model_validate(found.model_dump())
    except ValidationError as error:
        raise ArchiveError(f"refusing to install {found.name} {found.version}: {error.errors()[0]['msg']}") from None
    from agentpkg.client.package import extract_archive

    extract_archive(archive, target, lambda existing: _replaceable(existing, marker), limits, source, check,
                    {MARKER: _marker(marker)})
    return InstalledAgent(marker.name, marker.version, marker.sha256, target, marker.yanked, marker.yank_reason,
                          tuple(marker.signatures), kind=marker.kind)


def _replaceable(existing: Path, found: SignedVersion) -> bool:
    """Only a complete install of this same name and version is ever replaced."""
    present = _read(existing)
    return present is not None and (present.name, present.version) == (found.name, found.version)


def install_files(name: str, version: str, sha256: str, files: dict[str, bytes], settings: Settings | None = None,
                  *, size: int = 0, yanked: bool = False, yank_reason: str | None = None,
                  signatures: tuple = ()) -> InstalledAgent:
    """Installs a checked archive's files as `name` `version`, atomically (values validated first)."""
    settings = settings or get_settings()
    target = target_dir(name, version, settings)
    from pydantic import ValidationError

    try:
        found = _marker_model()(name=name, version=version, sha256=sha256, size=size, yanked=yanked, yank_reason=yank_reason,
                        signatures=list(signatures))
    except ValidationError as error:
        raise ArchiveError(f"refusing to install {name} {version}: {error.errors()[0]['msg']}") from None

    from agentpkg.client.package import extract_files

    extract_files({**files, MARKER: _marker(found)}, target, lambda existing: _replaceable(existing, found))
    return InstalledAgent(found.name, found.version, found.sha256, target, found.yanked, found.yank_reason,
                          tuple(found.signatures))
